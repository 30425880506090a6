"""T9, the stride boundary per model, phase encoding and case (docs/study.md 14), from every continuity.csv."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study
from gaitlib.common.runs import ERRORS_SEEDS, PROPOSED, study_for

from .e_statistic import E_by_run
from .row_order import model_order, rank_in
from .runs_found import ENCODINGS, collect_errors, find_runs
from .statistics import MIN_SEEDS, Interval, seed_mean

CONTINUITY_KEYS = ["model", "encoding", "case"]
DATA_MEAN = "data (mean curve)"
T9_COLUMNS = [*CONTINUITY_KEYS, "E", "ci_low", "ci_high", "n_seeds", "joint", "wrap_mean_deg", "wrap_max_deg",
              "slope_mean_deg_per_cycle", "slope_max_deg_per_cycle"]


def collect_continuity(output_dir: Path | str) -> pd.DataFrame:
    """Every continuity.csv present (docs/study.md 14): learned runs per seed (both encodings), baselines, and
    the data's own mean curves (model DATA_MEAN, case 0); columns model, encoding, case, seed, then the file's."""
    output_dir = Path(output_dir)
    frames = []
    for encoding in ENCODINGS:
        runs = find_runs(output_dir, encoding)
        for run in runs.itertuples():
            if run.kind == "baseline" and encoding == "periodic":
                continue
            if run.kind == "baseline":
                path = Path(run.path) / "continuity.csv"
                if path.is_file():
                    frames.append(pd.read_csv(path).assign(model=run.model, encoding="-", case=run.case, seed=np.nan))
                continue
            if run.loss != PROPOSED or not (Path(run.path) / ERRORS_SEEDS).is_file():
                continue
            for seed in sorted(set(pd.read_csv(Path(run.path) / ERRORS_SEEDS, usecols=["seed"])["seed"])):
                path = Path(run.path) / f"seed{int(seed)}" / "continuity.csv"
                if path.is_file():
                    frames.append(pd.read_csv(path).assign(model=run.model, encoding=encoding, case=run.case,
                                                           seed=int(seed)))
    data = output_dir / "data" / "continuity.csv"
    if data.is_file():
        frames.append(pd.read_csv(data).assign(model=DATA_MEAN, encoding="-", case=0, seed=np.nan))
    if not frames:
        return pd.DataFrame(columns=[*CONTINUITY_KEYS, "seed", "speed", "incline", "split", "joint",
                                     "wrap_jump_deg", "slope_jump_deg_per_cycle"])
    return pd.concat(frames, ignore_index=True)


def _ci_from_enough_seeds(interval: Interval) -> Interval:
    """The interval without its bounds when it rests on fewer than MIN_SEEDS seeds: 'n seeds: no CI'."""
    if interval.n_seeds >= MIN_SEEDS:
        return interval
    return Interval(interval.value, np.nan, np.nan, interval.n_seeds)


def continuity_table(output_dir: Path | str, study: Study | None = None,
                     errors: dict[str, pd.DataFrame] | None = None) -> pd.DataFrame:
    """T9: per model, phase encoding and case: E (section 12, with its CI over seeds) and, per joint,
    the mean and largest wrap jump and slope jump over all tasks (and seeds) (docs/study.md 14). ``errors``:
    ``collect_errors``' frame per encoding, when the caller has them."""
    study = study or study_for(output_dir)
    jumps = collect_continuity(output_dir)
    if jumps.empty:
        return pd.DataFrame(columns=T9_COLUMNS)
    errors = errors or {encoding: collect_errors(output_dir, study, encoding) for encoding in ENCODINGS}
    E = {}
    for encoding in ENCODINGS:
        for key, series in E_by_run(errors[encoding]).items():
            case, model, loss = key
            if loss in (PROPOSED, ""):
                E[(model, "-" if loss == "" else encoding, case)] = series
    stats = jumps.groupby([*CONTINUITY_KEYS, "joint"], sort=False).agg(
        wrap_mean_deg=("wrap_jump_deg", "mean"), wrap_max_deg=("wrap_jump_deg", "max"),
        slope_mean_deg_per_cycle=("slope_jump_deg_per_cycle", "mean"),
        slope_max_deg_per_cycle=("slope_jump_deg_per_cycle", "max")).reset_index()
    intervals = {key: _ci_from_enough_seeds(seed_mean(series.to_numpy())) for key, series in E.items()}
    for column, attribute in (("E", "value"), ("ci_low", "ci_low"), ("ci_high", "ci_high"), ("n_seeds", "n_seeds")):
        stats[column] = [getattr(intervals[k], attribute) if k in intervals else np.nan
                         for k in zip(stats["model"], stats["encoding"], stats["case"])]
    order = [*model_order(study), DATA_MEAN]
    stats = stats.assign(rank=rank_in(stats["model"], order), joint_rank=rank_in(stats["joint"], list(study.joints)))
    return stats.sort_values(["case", "rank", "encoding", "joint_rank"]).drop(columns=["rank", "joint_rank"])[
        T9_COLUMNS].reset_index(drop=True)
