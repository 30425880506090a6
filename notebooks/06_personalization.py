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
# # 06 Personalization: a new person from a few strides
#
# Inside each leave-one-subject-out fold (docs/study.md section 15): the fold's population models, trained on Case 1's training tasks of the other subjects (its learned models at their first seed, basis and interpolation, from the fold's `curves.npz`: nothing is retrained), are personalized from k strides of the held-out subject at the calibration task (params/study.yaml `personalization`), k in 1, 2, 5 and all, R seeded draws per k, by every method of `gaitlib.personalization`, and scored against the subject's own mean curve at each of the other tasks. Writes `<output_dir>/personal/<model>/<subject>/errors.csv` per fold and `personal/<model>/errors.csv` over the folds present. Needs `05_generalization` for the same subjects.

# %% tags=["parameters"]
data_path = ""              # only recorded: the strides come from the file 01_preprocess read
output_dir = "outputs"
model = "all"               # "all": the seven models, basis and interp; or one of them, or a list
subject = ""                # "": every fold; a subject id (e.g. "AB03"): that fold only (the batch runs one per job)

# %%
from gaitlib.common import runs
from gaitlib.evaluation import personal_tables
from gaitlib.study.personalization import run_personal

output_dir = runs.resolve_path(output_dir)  # relative paths start at the repository root, as in the batch
run = run_personal(data_path, output_dir, model, subject)
print(f"{len(run.chosen)} fold(s); wrote {len(run.files)} combined errors.csv")
run.chosen

# %% [markdown]
# ## T10: RMSE per method and k, and its ratio to the population model
#
# Per scope of tasks (`all`; `trained`: the tasks the population model trained on; `not trained`: the others), mean over subjects (each subject: its mean over tasks, joints and draws), Student's t 95 % CI over subjects; the ratio to `population` with Fieller's paired CI over subjects; the share of (subject, task, joint) cells where the method is worse than `population`.

# %%
personal_tables.t10_table(output_dir).round(3)
