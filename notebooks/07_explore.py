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
# # 07 Explore: any model's joint angles at any speed and incline, live
#
# Pick a run, a trained model (each seed, or the seeds' mean) or a baseline (its one fit), a case and the phase input; move the speed and incline sliders (they stop at the run's trained range; the data's grid is marked in the task plane) and hip, knee and ankle are redrawn from the run's `controller.npz`, beside the data's mean ± SE at the nearest grid task (its distance from the query in the title) and the basis and interpolation baselines (from theirs). The *walk* tab drives the controller through F7's speed and incline ramps (or, when the data file has them, shows a subject's recorded walk) and beside the truth draws the phase, speed and incline an EKF estimates online from the measured angles with the controller as its measurement model (docs/explore.md); the *personalization* tab personalizes it from a subject's strides or a CSV of strides (docs/personalization.md). *Export* saves the curves on screen as CSV and the personalized controller as `controller.npz` under `<output_dir>/explore/`; opening the page writes nothing. Serve it as an app with `make explore` (Voilà, on localhost).

# %% tags=["parameters"]
output_dir = "outputs"      # a study's output folder (make study); $GAITLIB_EXPLORE_OUTPUT, when set, wins (make explore)
model = ""                  # "": the first trained run; else e.g. "bilstm_bigru" or "dnn-mse"
case = 1
encoding = "linear"         # or "periodic" (the ablation's runs)
seed = "mean"               # "mean": the seeds' mean; or a seed number
speed_mps = 1.0
incline_deg = 0.0
export_dir = ""             # "": <output_dir>/explore (the exports, and the figures save_view writes)
save_view = False           # True for a headless run (papermill -p save_view True): the view as it opened, as PNGs

# %%
import os

from IPython.display import display

from gaitlib.common import runs
from gaitlib.explore import explorer_widget

output_dir = runs.resolve_path(os.environ.get("GAITLIB_EXPLORE_OUTPUT") or output_dir)

choice = dict(model=model, case=case, encoding=encoding, seed=seed, speed_mps=speed_mps, incline_deg=incline_deg)
# Served by Voilà: built before the page is asked for, then for the page address's ?model=... if it asks for another
app = explorer_widget(output_dir, page=True, **choice, export_dir=export_dir or None)
display(app.box)

# %%
# A headless run (save_view) saves the view as it opened beside the exports; an open page writes nothing.
if save_view:
    print("saved", *app.explorer.save_figures(), sep="\n  ")
