"""The paper's error statistics: per-task g (eq. 13) and its summaries."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gaitlib.common.config import Task
from gaitlib.data.preprocess import Targets, split_of

ERROR_COLUMNS = ["speed", "incline", "split", "joint", "g"]
PREDICTION_COLUMNS = ["speed", "incline", "phase", "joint", "pred"]


def g_per_task(targets: Targets, predictions: np.ndarray) -> np.ndarray:
    """g_j = max_i |mean - pred| / SE, for (tasks, phase, joints) predictions -> (tasks, joints)."""
    return np.max(np.abs(targets.mean - predictions) / targets.se, axis=1)


def errors_frame(targets: Targets, predictions: np.ndarray, train_tasks: list[Task]) -> pd.DataFrame:
    """errors.csv: one row per task and joint, with its split in this case."""
    g = g_per_task(targets, predictions)
    rows = [{"speed": s, "incline": i, "split": split_of((s, i), train_tasks), "joint": joint, "g": g[t, j]}
            for t, (s, i) in enumerate(targets.tasks) for j, joint in enumerate(targets.joints)]
    return pd.DataFrame(rows, columns=ERROR_COLUMNS)


def predictions_frame(targets: Targets, predictions: np.ndarray) -> pd.DataFrame:
    """predictions.csv in the targets' row order: speed, incline, phase, joint, pred."""
    frame = targets.to_frame()[["speed", "incline", "phase", "joint"]]
    return frame.assign(pred=np.asarray(predictions, dtype=float).ravel())


def predictions_array(frame: pd.DataFrame, targets: Targets) -> np.ndarray:
    """predictions.csv back to a (tasks, phase, joints) array aligned with the targets."""
    n_phase = targets.mean.shape[1]
    keyed = frame.assign(phase=np.rint(frame["phase"] * (n_phase - 1)).astype(int)).set_index(
        ["speed", "incline", "phase", "joint"])["pred"]
    wanted = targets.to_frame()
    index = pd.MultiIndex.from_arrays([wanted["speed"], wanted["incline"],
                                       np.rint(wanted["phase"] * (n_phase - 1)).astype(int), wanted["joint"]])
    values = keyed.reindex(index)
    if values.isna().any():
        raise ValueError(f"predictions lack {int(values.isna().sum())} of the targets' {len(index)} rows")
    return values.to_numpy().reshape(targets.mean.shape)


def summary(errors: pd.DataFrame) -> pd.DataFrame:
    """Mean and max of g over train and over test tasks, per joint (the paper's T5/T6 rows)."""
    stats = errors.groupby(["joint", "split"], sort=False)["g"].agg(["mean", "max"]).unstack("split")
    stats.columns = [f"{stat}_{split}" for stat, split in stats.columns]
    return stats.reset_index()


CONTINUITY_COLUMNS = ["speed", "incline", "split", "joint", "wrap_jump_deg", "slope_jump_deg_per_cycle"]


def boundary_jumps(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wrap jump |q(1) - q(0)| (deg) and slope jump |q'(1) - q'(0)| (deg per cycle) of (tasks, phase,
    joints) curves sampled at phase i / (n - 1), q' by one-sided differences over one sample (docs/study.md 14)."""
    curves = np.asarray(curves, dtype=float)
    per_cycle = curves.shape[1] - 1  # samples per cycle: 1 / step
    wrap = np.abs(curves[:, -1] - curves[:, 0])
    slope_end = (curves[:, -1] - curves[:, -2]) * per_cycle
    slope_start = (curves[:, 1] - curves[:, 0]) * per_cycle
    return wrap, np.abs(slope_end - slope_start)


def continuity_frame(targets: Targets, curves: np.ndarray, train_tasks: list[Task] | None = None) -> pd.DataFrame:
    """continuity.csv: the stride-boundary jumps per task and joint; split '' when there is no case."""
    wrap, slope = boundary_jumps(curves)
    rows = [{"speed": s, "incline": i, "split": split_of((s, i), train_tasks) if train_tasks is not None else "",
             "joint": joint, "wrap_jump_deg": wrap[t, j], "slope_jump_deg_per_cycle": slope[t, j]}
            for t, (s, i) in enumerate(targets.tasks) for j, joint in enumerate(targets.joints)]
    return pd.DataFrame(rows, columns=CONTINUITY_COLUMNS)
