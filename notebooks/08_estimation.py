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
# # 08 Online estimation: every model as the measurement model of an EKF
#
# An extended Kalman filter over [phase, phase rate, speed, incline] (`gaitlib.deploy.estimator`) uses each trained model's controller as its measurement model and estimates the state from the hip angle and its velocity (set `hip`) or from all three joints (set `all`) along continuous walks (docs/estimation.md). `part = "loso"`: each leave-one-subject-out fold's models (trained without the held-out subject, notebook 05) on that subject's walks; `part = "main"`: each main run's seeds and the baselines on every subject's constant walks at the case's test tasks. R comes from each model's residuals on its own training strides, Q from the rule in params/estimation.yaml; every walk also runs the anchor's kidnap test. Writes `<output_dir>/estimation/loso/<model>/<subject>/` or `estimation/case<c>/<model>/`. Needs `05_generalization` (loso) or `02_train` and `03_baselines` (main) first; nothing is trained here and TensorFlow is never imported.

# %% tags=["parameters"]
data_path = ""              # only recorded: the walks come from the file 01_preprocess read
output_dir = "outputs"
part = "loso"               # "loso": the folds' models on held-out people; "main": the main runs on the test tasks
subject = ""                # loso: "" every fold (the profile's first subjects); a subject id: that fold only
case = None                 # main: the case (1, 2)
model = "all"               # "all": the seven models, basis and interp; or one of them, or a list
profile = "quick"           # how much of it runs: params/estimation.yaml `profiles`

# %%
from gaitlib.common import runs
from gaitlib.evaluation import estimation_tables
from gaitlib.study.estimation import run_estimation

output_dir = runs.resolve_path(output_dir)  # relative paths start at the repository root, as in the batch
run = run_estimation(data_path, output_dir, part, subject, case, model, profile)
print(f"{run.part}: wrote {len(run.files)} file(s)")
run.results

# %% [markdown]
# ## T11 so far: per part, model and measurement set, over subjects
#
# Phase RMSE (% of the gait cycle), speed RMSE (m/s) and incline RMSE (deg), each the mean over subjects of the subject's mean over seeds, with Student's t 95 % CI over subjects; the phase RMSE's ratio to the basis model (Fieller's paired CI over subjects); kidnap recovery within k strides with Wilson's 95 % CI over the trials. Only the folds and cases that have run so far; the report gathers all of them.

# %%
estimation_tables.t11_table(output_dir).round(3)
