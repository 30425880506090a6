# ---
# jupyter:
#   jupytext:
#     notebook_metadata_filter: kernelspec,language_info.name
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python (gaitlib)
#     language: python
#     name: gaitlib
#   language_info:
#     name: python
# ---

# %% [markdown]
# # 05 New people: leave one subject out
#
# Each subject is held out in turn: the targets (mean, SE) come from the other N-1 subjects, every model is trained on them once, as usual, on Case 1's training tasks, and is scored against the held-out subject's own mean curve per task (RMSE over the 150 phase points and the largest absolute error, in degrees). The floor is the N-1 subjects' own mean, scored the same way: what a perfect population model would get (docs/study.md section 13). The one training serves both settings, which differ by the condition alone: `new person` (tested on Case 1's training tasks of the held-out subject) and `new person, new condition` (tested on Case 1's test tasks). Writes `<output_dir>/loso/<setting>/<model>/<subject>/` per fold and `loso/<setting>/<model>/errors.csv` over the folds present. Needs `01_preprocess`. The profile's `loso` block sets the seeds (one is enough: the CI is over subjects) and any training values of its own.

# %% tags=["parameters"]
data_path = ""              # only recorded: the strides come from the file 01_preprocess read
output_dir = "outputs"
setting = "all"             # "all": both settings; or "new person", "new person, new condition"
model = "all"               # "all": the seven models, basis and interp; or one of them
profile = "quick"
seeds = None                # a list; None: the profile's loso seeds
subject = ""                # "": every fold; a subject id (e.g. "AB03"): that fold only (the batch runs one per job)

# %%
from gaitlib.common import runs
from gaitlib.evaluation.loso_tables import loso_table
from gaitlib.evaluation.labels import synthetic_label
from gaitlib.evaluation.runs_found import is_synthetic
from gaitlib.report import figures
from gaitlib.study.generalization import run_loso

output_dir = runs.resolve_path(output_dir)  # relative paths start at the repository root, as in the batch
run = run_loso(data_path, output_dir, setting, model, profile, seeds, subject)
print(f"{', '.join(run.settings)}: {len(run.subjects)} subjects; wrote {len(run.files)} combined errors.csv")

# %% [markdown]
# ## RMSE against the held-out subject, and its ratio to the floor
#
# Mean over the held-out subjects present (each subject: its mean over tasks and seeds), Student's t 95 % CI over subjects; `ratio` = model RMSE / floor RMSE, with Fieller's paired CI over subjects. `all` is the mean over joints.

# %%
table = loso_table(output_dir)
table = table[table["setting"].isin([runs.LOSO_SETTINGS[s] for s in run.settings])]
table.round(2)

# %%
synthetic = is_synthetic(output_dir)
figures.loso_figure(table, synthetic_label("Leave one subject out: RMSE vs the held-out subject; dashed: the floor",
                                           synthetic));
