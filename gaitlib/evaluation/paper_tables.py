"""The paper's tables T3-T8 (docs/study.md section 7), over seeds (section 12), from ``collect_errors``' frame.

Every table is a tidy DataFrame (one row per observation); T3/T4 also come wide
(rows: tasks with their split; columns: model x joint), as the paper prints them.
A learned model's numbers are means over its seeds (``errors_seeds.csv``) with the seed
SD, and the summaries carry a 95 % Student's t CI over seeds and ``n_seeds``; a baseline is
deterministic, one run, so its CI is empty and ``n_seeds`` is 1. Models appear with the
proposed loss; the baselines (basis, fsm, interp) appear as rows of T3-T7 with loss ''.
Whatever runs are missing are simply absent, and ``runs_found.missing_runs`` names them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, load_study, task_key
from gaitlib.common.runs import PROPOSED

from .e_statistic import CI_COLUMNS
from .labels import synthetic_label
from .row_order import KEYS, model_order, sort_rows
from .statistics import seed_mean

LEVEL_TASK = (1.0, 0.0)  # the paper's T7 and F3/F4 task: 1.0 m/s, 0 deg
STAT_COLUMNS = ["mean_train", "max_train", "mean_test", "max_test"]
SEEDS_NOTE = ("Learned models: means over seeds; 95 % CIs by Student's t over seeds (training randomness on "
              "fixed data); baselines are deterministic (one run, no CI)")
# Paper numbering: (per-task g table, summary table) per case.
TABLE_IDS = {1: ("T3", "T5"), 2: ("T4", "T6")}


def _paper_rows(errors: pd.DataFrame, case: int | None = None) -> pd.DataFrame:
    """The rows T3-T7 show: models with the proposed loss, and the baselines."""
    rows = errors[(errors["kind"] == "baseline") | (errors["loss"] == PROPOSED)]
    return rows if case is None else rows[rows["case"] == case]


def _over_seeds(rows: pd.DataFrame, by: list[str], value: str) -> pd.DataFrame:
    """Mean, SD (ddof=1; NaN for one seed) and count over seeds of ``value`` per ``by``."""
    grouped = rows.groupby(by, sort=False, dropna=False)[value]
    stats = grouped.agg(["mean", "std", "size"]).reset_index()
    return stats.rename(columns={"mean": value, "std": f"{value}_sd", "size": "n_seeds"})


def g_table(errors: pd.DataFrame, case: int, study: Study | None = None) -> pd.DataFrame:
    """T3/T4 tidy: per-task g, mean over seeds with its SD, for every model (proposed loss) and
    baseline and joint, in one case."""
    study = study or load_study()
    rows = _paper_rows(errors, case)
    by = ["case", "speed", "incline", "split", "model", "kind", "joint"]
    if rows.empty:
        return pd.DataFrame(columns=[*by, "g", "g_sd", "n_seeds"])
    return sort_rows(_over_seeds(rows, by, "g"), study)


def g_table_wide(tidy: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T3/T4 as the paper prints them: index (speed, incline, split), columns (model, joint); g is the
    mean over seeds."""
    study = study or load_study()
    if tidy.empty:
        return pd.DataFrame(index=pd.MultiIndex.from_tuples([], names=["speed", "incline", "split"]),
                            columns=pd.MultiIndex.from_tuples([], names=["model", "joint"]))
    wide = tidy.pivot_table(index=["speed", "incline", "split"], columns=["model", "joint"], values="g",
                            aggfunc="first")
    models = [m for m in model_order(study) if m in set(tidy["model"])]
    models += sorted(set(tidy["model"]) - set(models))
    joints = [j for j in study.joints if j in set(tidy["joint"])]
    return wide.reindex(columns=pd.MultiIndex.from_product([models, joints], names=["model", "joint"]))


def flat_columns(wide: pd.DataFrame) -> pd.DataFrame:
    """A wide table with 'model/joint' column names and its index as columns, for CSV and Markdown."""
    flat = wide.copy()
    flat.columns = [f"{model}/{joint}" for model, joint in flat.columns]
    return flat.reset_index()


def _per_seed_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean and max of g over train and over test tasks per run, seed and joint."""
    keys = [*KEYS, "seed", "joint"]
    stats = rows.groupby([*keys, "split"], sort=False, dropna=False)["g"].agg(["mean", "max"]).unstack("split")
    stats.columns = [f"{stat}_{split}" for stat, split in stats.columns]
    return stats.reindex(columns=STAT_COLUMNS).reset_index()


def _interval_columns(values: pd.Series) -> pd.Series:
    interval = seed_mean(values.dropna().to_numpy())
    return pd.Series({"ci_low": interval.ci_low, "ci_high": interval.ci_high, "n_seeds": interval.n_seeds})


def _summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per run and joint: the seed means of mean/max g over train and test tasks, the seed SD of
    mean_test, and the 95 % CI over seeds of mean_test (the column the claims use)."""
    keys = [*KEYS, "joint"]
    per_seed = _per_seed_summary(rows)
    grouped = per_seed.groupby(keys, sort=False, dropna=False)
    means = grouped[STAT_COLUMNS].mean()
    means["sd_test"] = grouped["mean_test"].std()
    intervals = grouped["mean_test"].apply(_interval_columns).unstack()
    out = means.join(intervals).reset_index()
    out["n_seeds"] = out["n_seeds"].astype(int)
    return out


def summary_table(errors: pd.DataFrame, case: int, study: Study | None = None) -> pd.DataFrame:
    """T5/T6: mean and max of g over train and over test tasks (means over seeds), with the seed SD and
    95 % CI of mean_test, per model (proposed loss) / baseline and joint."""
    study = study or load_study()
    rows = _paper_rows(errors, case)
    if rows.empty:
        return pd.DataFrame(columns=["case", "model", "kind", "joint", *STAT_COLUMNS, "sd_test", *CI_COLUMNS])
    return sort_rows(_summary(rows), study).drop(columns="loss")


def level_walking_table(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T7: g at 1.0 m/s, 0 deg per model (proposed loss) / baseline and joint (mean over seeds), one
    g (and split) column per case."""
    study = study or load_study()
    rows = _paper_rows(errors)
    at_task = [task_key(s, i) == task_key(*LEVEL_TASK) for s, i in zip(rows["speed"], rows["incline"])]
    rows = rows[np.asarray(at_task, dtype=bool)]
    if rows.empty:
        return pd.DataFrame(columns=["model", "kind", "joint"])
    rows = _over_seeds(rows, ["case", "model", "kind", "joint", "split"], "g")
    wide = rows.pivot_table(index=["model", "kind", "joint"], columns="case", values=["g", "split"],
                            aggfunc="first")
    wide.columns = [f"{value}_case{case}" for value, case in wide.columns]
    cases = sorted(set(rows["case"]))
    wide = wide.reindex(columns=[f"{v}_case{c}" for c in cases for v in ("split", "g")]).reset_index()
    return sort_rows(wide, study)


def loss_ablation_table(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T8: DNN with each loss (proposed, mae, mse): mean and max of g over train and test tasks (means over
    seeds), with the 95 % CI of mean_test, per case and joint."""
    study = study or load_study()
    rows = errors[(errors["kind"] == "model") & (errors["model"] == "dnn")]
    if rows.empty:
        return pd.DataFrame(columns=["case", "model", "loss", "joint", *STAT_COLUMNS, "sd_test", *CI_COLUMNS])
    return sort_rows(_summary(rows), study).drop(columns="kind")


def caption(title: str, synthetic: bool, note: str = "") -> str:
    return synthetic_label(title, synthetic) + (f". {note}" if note else "")


def styled_g_table(wide: pd.DataFrame, text: str) -> "pd.io.formats.style.Styler":
    """T3/T4 as a Styler: test-task rows in bold, as the paper marks them."""
    def bold_test(row: pd.Series) -> list[str]:
        return ["font-weight: bold" if row.name[2] == "test" else ""] * len(row)

    return (wide.style.apply(bold_test, axis=1).format(precision=2, na_rep="-")
            .set_caption(text + " (bold: test tasks)")
            .set_table_styles([{"selector": "td, th", "props": "padding: 2px 6px; border: 1px solid #ccc;"},
                               {"selector": "", "props": "border-collapse: collapse;"}]))
