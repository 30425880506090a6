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
# # 03 Baselines: basis model, FSM and linear interpolation
#
# Fits the paper's three baselines (docs/study.md section 8) on the case's training tasks only and writes `baselines/case<k>/<basis|fsm|interp>/` with the files of a learned run's seed: `controller.npz` (the baseline as a NumPy controller, called like a learned model's), and `predictions.csv`, `errors.csv`, `continuity.csv`, `surface.csv`, computed through that controller. Needs `data/targets.csv` from `01_preprocess.ipynb`. The basis model's orders are chosen here, every run, by leave-one-task-out cross-validation over this case's training tasks within the grid in `params/baselines.yaml` (docs/study.md section 8); the table goes to `baselines/case<k>/basis/cv.csv` and the choice to `orders.yaml`.

# %% tags=["parameters"]
data_path = ""          # accepted for a uniform interface; the targets come from 01_preprocess
output_dir = "outputs"  # run folder holding data/targets.csv
case = 1                # train/test split, params/cases/case<k>.yaml

# %%
import pandas as pd

from gaitlib.common import runs
from gaitlib.common.config import load_case
from gaitlib.data.preprocess import load_targets
from gaitlib.evaluation import metrics
from gaitlib.evaluation.labels import synthetic_label
from gaitlib.report import figures
from gaitlib.study.baseline_runs import run_baselines

output_dir = runs.resolve_path(output_dir)  # relative paths start at the repository root, as in the batch
study = runs.study_for(output_dir)  # on the data's task grid (data/grid.json), its cases by params/cases' rule
targets = load_targets(output_dir, study)  # raises, naming 01_preprocess, if absent
train_tasks = load_case(case, study)
print(f"{len(targets.tasks)} tasks, {len(train_tasks)} training tasks (case {case}); "
      f"synthetic data: {targets.synthetic}")

# %% [markdown]
# ## Fit, predict and score

# %%
errors = run_baselines(output_dir, case, study)
for name, frame in errors.items():
    print(synthetic_label(f"{name}: g summary, case {case}", targets.synthetic))
    display(metrics.summary(frame))

# %% [markdown]
# ## Basis model: the orders the cross-validation chose
#
# Score: mean over held-out training tasks and joints of g; rule: the smallest model within the tolerance of the best, never a rank-deficient one.

# %%
if errors.orders is not None:
    display({k: v for k, v in errors.orders.items() if k != "cv_tasks"})
    display(errors.cv.sort_values("g_mean").head(10).round(3))

# %% [markdown]
# ## Baselines against the data at 1.0 m/s, 0 deg

# %%
predictions = {name: pd.read_csv(runs.baseline_dir(output_dir, case, name) / "predictions.csv") for name in errors}
split = "training" if (1.0, 0.0) in train_tasks else "test"
if (1.0, 0.0) in targets.tasks:  # on the data's grid
    figures.predictions_figure(targets, predictions, synthetic_label(
        f"Baselines vs data at 1.0 m/s, 0 deg ({split} task, case {case})", targets.synthetic),
        baselines=tuple(predictions));
