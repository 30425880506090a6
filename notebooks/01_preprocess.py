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
# # 01 Preprocessing: strides to targets
#
# Reads `InclineExperiment.mat` (or, with `data_path` empty, writes the synthetic stand-in in the same layout and reads it back through the same loader), drops `stepsout` strides and outliers, and writes the inter-subject mean and standard error per task, phase point and joint to `<output_dir>/data/targets.csv` (docs/study.md section 2), with figure F2 and an overview of all tasks. Relative paths start at the repository root, so the defaults work from Jupyter (whose kernel starts in `notebooks/`) as from the batch.

# %% tags=["parameters"]
data_path = ""  # empty: the synthetic stand-in
output_dir = "outputs"
data_seed = 42  # of the synthetic data (not a training seed)

# %%
from pathlib import Path

from IPython.display import Image, Markdown, display

from gaitlib.common.runs import resolve_path
from gaitlib.study.preprocessing import preprocess

output_dir = resolve_path(output_dir)  # relative paths start at the repository root, as in the batch
result = preprocess(data_path, output_dir, data_seed)
gait, targets = result.gait, result.targets

# %%
label = "SYNTHETIC stand-in, not the real data" if gait.synthetic else "real data"
n_strides = sum(len(a["knee"]) for a in gait.strides.values())
display(Markdown(f"**Source:** `{gait.source}` ({label}); {len(gait.subjects)} subjects, "
                 f"{len(gait.tasks)} tasks, {n_strides} {gait.side} strides after `stepsout`."))
frame = targets.to_frame()
frame.groupby("joint")[["mean", "se", "n_subjects"]].describe().T.round(2)

# %% [markdown]
# ## F2: mean trajectory and standard error at 1.0 m/s, 0 deg

# %%
f2 = Path(output_dir) / "figures" / "F2_mean_se.png"  # drawn when the data's grid has 1.0 m/s, 0 deg
if f2.is_file():
    display(Image(str(f2)))

# %% [markdown]
# ## All tasks

# %%
display(Image(f"{output_dir}/figures/tasks_overview.png"))
