"""The rows every table shares: a run's keys, and their order (the study's models then the baselines, the study's
losses and joints)."""

from __future__ import annotations

import pandas as pd

from gaitlib.common.config import Study
from gaitlib.common.runs import BASELINE_NAMES

BASELINES = BASELINE_NAMES
KEYS = ["case", "model", "loss", "kind"]


def model_order(study: Study) -> list[str]:
    """Models in the study's order, then the baselines: the row order of every table."""
    return [*study.model_names, *BASELINES]


def rank_in(values: pd.Series, order: list[str]) -> pd.Series:
    """Position in ``order``; unknown names go last, alphabetically among themselves."""
    positions = {name: k for k, name in enumerate(order)}
    return values.map(lambda v: (positions.get(v, len(order)), str(v)))


def sort_rows(frame: pd.DataFrame, study: Study) -> pd.DataFrame:
    keys = {"model": model_order(study), "loss": list(study.losses), "joint": list(study.joints)}
    by = [c for c in ["case", "model", "loss", "seed", "speed", "incline", "split", "joint"] if c in frame.columns]

    def key(column: pd.Series) -> pd.Series:
        return rank_in(column, keys[column.name]) if column.name in keys else column

    return frame.sort_values(by, key=key, kind="stable").reset_index(drop=True)
