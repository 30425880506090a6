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
# # 02 Training one gait model on one case, over seeds
#
# Trains `model` with `loss` on the case's training tasks once per seed (an ensemble averages its trained members' models of the same seed, training any member that is missing or was made with other settings), predicts every task of the data's grid (`data/grid.json`; 27 on the Embry grid) and scores each with g, eq. 13 (docs/study.md sections 4-7 and 12). Writes `<output_dir>/runs/case<k>/<model>-<loss>/seed<s>/` per seed (`<model>-<loss>-periodic/` with `phase_encoding = "periodic"`) and `errors_seeds.csv` over them; each seed folder also holds `continuity.csv`, the jumps at the stride boundary (section 14). A seed whose folder was made with the very same settings, targets, code and library versions is reused (`resume = False` retrains it). Relative paths start at the repository root.

# %% tags=["parameters"]
data_path = ""  # only recorded: the targets come from 01_preprocess
output_dir = "outputs"
case = 1
model = "dnn"
loss = "proposed"
profile = "quick"
seeds = None  # a list, e.g. [1, 2, 3]; None: the profile's seeds
seed = None   # one seed, when seeds is None
resume = True
phase_encoding = "linear"  # "periodic": sin 2 pi phase, cos 2 pi phase in place of phase (docs/study.md 14)
# Any profile value can be overridden; None keeps the profile's
epochs = None
learning_rate = None
batch_size = None
tune = None
fast = None

# %%
import pandas as pd

from gaitlib.evaluation import e_statistic, metrics
from gaitlib.evaluation.labels import synthetic_label
from gaitlib.report import figures
from gaitlib.study.training import train_run

overrides = dict(epochs=epochs, learning_rate=learning_rate, batch_size=batch_size, tune=tune, fast=fast)
run = train_run(data_path, output_dir, case, model, loss, profile, seed, overrides, seeds=seeds, resume=resume,
                phase_encoding=phase_encoding)
print(f"wrote {run.folder}: seeds {[s.seed for s in run.seeds]} "
      f"({sum(s.reused for s in run.seeds)} reused)")
{k: v for k, v in run.params.items() if k not in ("versions", "git")}

# %% [markdown]
# ## E per seed
#
# E = the mean over test tasks of g, averaged over hip, knee and ankle; the mean over seeds comes with its Student's t 95 % CI (training randomness on fixed data).

# %%
frame = run.errors_seeds.assign(case=run.params["case"], model=model, loss=loss, kind="model")
per_seed = e_statistic.seed_errors(frame)[["seed", "E"]]
display(per_seed.round(3))
e_statistic.error_table(frame).drop(columns=["kind"]).round(3)

# %% [markdown]
# ## Learning curves

# %%
if run.history is not None:
    histories = pd.concat([s.history.assign(seed=s.seed) for s in run.seeds if s.history is not None])
    figures.learning_curves_figure(histories[histories["seed"] == run.seeds[0].seed].drop(columns="seed"),
                                   synthetic_label(f"{run.folder.name}, case {case}, seed {run.seeds[0].seed}: "
                                                   "training loss", run.targets.synthetic))
else:
    print(f"{model} is an ensemble: it is not trained itself; see its members' runs")

# %% [markdown]
# ## Error per task: g = max |mean - prediction| / SE, mean over seeds

# %%
mean_g = run.errors_seeds.groupby(["speed", "incline", "split", "joint"], as_index=False, sort=False)["g"].mean()
figures.g_heatmap_figure(mean_g, synthetic_label(f"{run.folder.name}, case {case}: g per task, mean over "
                                                 f"{len(run.seeds)} seed(s)", run.targets.synthetic));

# %%
metrics.summary(mean_g).round(2)
