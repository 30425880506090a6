"""E, the study's number per run and seed (docs/study.md 12): the mean over test tasks of g, averaged over the
joints; per seed, per run, and as the E table with its Student's t 95 % CI over seeds."""

from __future__ import annotations

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, load_study, task_key

from .row_order import KEYS, sort_rows
from .statistics import seed_mean, seed_sd

CI_COLUMNS = ["ci_low", "ci_high", "n_seeds"]
E_COLUMNS = [*KEYS, "E", "sd", *CI_COLUMNS, "n_failed"]


def seed_errors(errors: pd.DataFrame, tasks: list | None = None) -> pd.DataFrame:
    """E per run and seed (docs/study.md section 12): the mean over test tasks of g, averaged over the joints.
    ``tasks`` restricts the test tasks (claim 5 uses the tasks both cases test)."""
    rows = errors[errors["split"] == "test"]
    if tasks is not None:
        wanted = {task_key(*t) for t in tasks}
        keep = [task_key(s, i) in wanted for s, i in zip(rows["speed"], rows["incline"])]
        rows = rows[np.asarray(keep, dtype=bool)]
    if rows.empty:
        return pd.DataFrame(columns=[*KEYS, "seed", "E"])
    per_joint = rows.groupby([*KEYS, "seed", "joint"], sort=False, dropna=False)["g"].mean()
    return per_joint.groupby([*KEYS, "seed"], sort=False, dropna=False).mean().rename("E").reset_index()


def E_by_run(errors: pd.DataFrame, tasks: list | None = None) -> dict[tuple, pd.Series]:
    """{(case, model, loss): E per seed, indexed by seed}; a baseline's Series has one value."""
    per_seed = seed_errors(errors, tasks)
    return {key: group.set_index("seed")["E"].sort_index()
            for key, group in per_seed.groupby(["case", "model", "loss"], sort=False)}


def error_table(errors: pd.DataFrame, study: Study | None = None, failed: dict[tuple, list[int]] | None = None,
                suffix: str = "") -> pd.DataFrame:
    """Per run: E (the mean over seeds), the seed SD and the Student's t 95 % CI of the mean, n_seeds, and how
    many of those seeds failed (``failed``: ``failed_by_run``'s; ``suffix``: its loss suffix, '-periodic')."""
    study = study or load_study()
    failed = failed or {}
    per_seed = seed_errors(errors)
    rows = []
    for key, group in per_seed.groupby(KEYS, sort=False, dropna=False):
        interval = seed_mean(group["E"].to_numpy())
        bad = set(failed.get((key[0], key[1], f"{key[2]}{suffix}"), [])) & set(group["seed"].dropna().astype(int))
        rows.append((*key, interval.value, seed_sd(group["E"].to_numpy()), interval.ci_low, interval.ci_high,
                     interval.n_seeds, len(bad)))
    return sort_rows(pd.DataFrame(rows, columns=E_COLUMNS), study)
