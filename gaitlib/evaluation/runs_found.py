"""The runs an output folder holds: found (stale ones left out), their errors read, how each was made (like with
like), its data source, and which of the runs the full study makes are missing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, list_cases, load_study
from gaitlib.common.runs import (
    ERRORS_SEEDS,
    DataSource,
    baseline_dir,
    data_source,
    parse_run_folder,
    read_params,
    run_dir,
    study_for,
    study_runs,
)
from gaitlib.common.validation import PARALLELISM_SETTINGS

from .metrics import ERROR_COLUMNS
from .row_order import BASELINES, sort_rows

RUN_COLUMNS = ["case", "model", "loss", "kind", "path"]
COLLECTED_COLUMNS = ["case", "model", "loss", "kind", "seed", *ERROR_COLUMNS]
ENCODINGS = ("linear", "periodic")  # the phase encodings of docs/study.md 14


def _visible_dirs(folder: Path) -> list[Path]:
    """Sub-folders, skipping hidden ones: Staging writes '.<name>.tmp-*' scratch folders beside the real ones."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def _case_dirs(folder: Path) -> list[tuple[int, Path]]:
    found = []
    for path in _visible_dirs(folder):
        number = path.name.removeprefix("case")
        if path.name.startswith("case") and number.isdigit():
            found.append((int(number), path))
    return sorted(found)


def find_runs(output_dir: Path | str, encoding: str = "linear", fresh: bool = True) -> pd.DataFrame:
    """Every run and baseline folder present: case, model, loss, kind ('model'/'baseline'), path.

    A model run's path is its ``runs/case<k>/<model>-<loss>/`` folder, which holds its seeds.
    ``encoding``: the phase encoding of the model runs listed ('periodic': the ``-periodic``
    ablation of docs/study.md 14); baselines are listed with either. ``fresh``: leave out, with a warning, a model
    run whose errors_seeds.csv disagrees with its seed folders (a later run replaced some seeds but did not
    finish), so that no table or figure reads it."""
    output_dir = Path(output_dir)
    rows = []
    for case, case_path in _case_dirs(output_dir / "runs"):
        for run in _visible_dirs(case_path):
            parsed = parse_run_folder(run.name)
            if parsed is not None and parsed[2] == encoding:
                if fresh and _is_stale(run):
                    continue
                rows.append((case, parsed[0], parsed[1], "model", run))
    for case, case_path in _case_dirs(output_dir / "baselines"):
        for run in _visible_dirs(case_path):
            rows.append((case, run.name, "", "baseline", run))
    return pd.DataFrame(rows, columns=RUN_COLUMNS)


def read_errors(path: Path | str, with_seed: bool = False) -> pd.DataFrame:
    """One errors.csv (or errors_seeds.csv, ``with_seed``), checked for the contract's columns."""
    frame = pd.read_csv(path)
    columns = [*ERROR_COLUMNS, "seed"] if with_seed else ERROR_COLUMNS
    missing = set(columns) - set(frame.columns)
    if missing:
        raise ValueError(f"{path}: lacks columns {sorted(missing)} (expected {columns})")
    return frame[columns]


def stale_seeds(run_folder: Path, gathered: pd.DataFrame) -> list[int]:
    """Seeds whose own ``seed<s>/errors.csv`` is missing or differs from their rows in errors_seeds.csv."""
    stale = []
    for seed, rows in gathered.groupby("seed", sort=True):
        path = run_folder / f"seed{int(seed)}" / "errors.csv"
        own = pd.read_csv(path) if path.is_file() else None
        if own is None or len(own) != len(rows) or not np.array_equal(own["g"].to_numpy(), rows["g"].to_numpy()):
            stale.append(int(seed))
    return stale


def _is_stale(run_folder: Path) -> bool:
    path = run_folder / ERRORS_SEEDS
    if not path.is_file():
        return False
    stale = stale_seeds(run_folder, read_errors(path, with_seed=True))
    if stale:
        print(f"warning: {path} disagrees with seed folder(s) {stale}; run left out as stale")
    return bool(stale)


def collect_errors(output_dir: Path | str, study: Study | None = None, encoding: str = "linear") -> pd.DataFrame:
    """All results under output_dir, one row per seed, task and joint: case, model, loss, kind, seed,
    speed, incline, split, joint, g. Models from their ``errors_seeds.csv``; baselines from their
    ``errors.csv`` with seed NaN (deterministic)."""
    study = study or study_for(output_dir)
    frames = []
    for run in find_runs(output_dir, encoding).itertuples():
        if run.kind == "model":
            path = Path(run.path) / ERRORS_SEEDS
            if path.is_file():
                gathered = read_errors(path, with_seed=True)
                frames.append(gathered.assign(case=run.case, model=run.model, loss=run.loss, kind=run.kind))
        else:
            path = Path(run.path) / "errors.csv"
            if path.is_file():
                frames.append(read_errors(path).assign(case=run.case, model=run.model, loss=run.loss,
                                                       kind=run.kind, seed=np.nan))
    if not frames:
        return pd.DataFrame(columns=COLLECTED_COLUMNS)
    return sort_rows(pd.concat(frames, ignore_index=True)[COLLECTED_COLUMNS], study)


MADE_FIELDS = ("profile", "training", "code", "targets")  # what two learned runs must share to be compared


def how_made(params: dict) -> dict:
    """The fields of MADE_FIELDS from one seed's (or baseline's) params.yaml; absent ones are None."""
    training = params.get("training")
    if isinstance(training, dict):
        training = {k: v for k, v in training.items() if k not in PARALLELISM_SETTINGS}
    return {"profile": params.get("profile"), "training": training, "code": params.get("gaitlib_source"),
            "targets": params.get("targets_sha256")}


def run_settings(output_dir: Path | str, encoding: str = "linear") -> dict[tuple, dict]:
    """{(case, model, loss): how the run was made} from its seeds' params.yaml (a baseline's own): the profile,
    the training settings (without parallelism), the code digest of its stage and the targets' sha256. A run
    whose seeds disagree gets the field ``mixed`` naming what differs between them."""
    found: dict[tuple, dict] = {}
    for run in find_runs(output_dir, encoding).itertuples():
        key = (run.case, run.model, run.loss if encoding == "linear" else f"{run.loss}-{encoding}")
        if run.kind == "baseline":
            if encoding != "linear":
                continue
            params = read_params(run.path)
            found[key] = {**dict.fromkeys(MADE_FIELDS), "targets": (params or {}).get("targets_sha256"),
                          "kind": "baseline"}
            continue
        gathered = Path(run.path) / ERRORS_SEEDS
        if not gathered.is_file():
            continue
        seeds = sorted(set(pd.read_csv(gathered, usecols=["seed"])["seed"]))
        made = [how_made(read_params(Path(run.path) / f"seed{int(s)}") or {}) for s in seeds]
        if not made:
            continue
        mixed = [f for f in MADE_FIELDS if any(m[f] != made[0][f] for m in made[1:])]
        found[key] = {**made[0], "kind": "model", "mixed": ", ".join(mixed)}
    return found


def made_differently(settings: dict[tuple, dict], keys: list[tuple]) -> str:
    """The fields in which the runs ``keys`` were made differently ('' when alike, or when a run's record is
    unknown); learned runs are held to every field, a baseline only to the targets."""
    records = [settings[k] for k in keys if k in settings]
    fields = [r["mixed"] for r in records if r.get("mixed")]
    learned = [r for r in records if r.get("kind") == "model"]
    for field in MADE_FIELDS:
        among = learned if field != "targets" else records
        values = {repr(r[field]) for r in among if r.get(field) is not None}
        if len(values) > 1:
            fields.append(field)
    return ", ".join(dict.fromkeys(f for part in fields for f in part.split(", ")))


def expected_runs(study: Study | None = None) -> pd.DataFrame:
    """What the full study runs: every model with the proposed loss, DNN with every loss, every baseline; each case."""
    study = study or load_study()
    rows = []
    for case in list_cases(study):
        rows += [(case, model, loss, "model") for _, model, loss in study_runs(study, [case])]
        rows += [(case, name, "", "baseline") for name in BASELINES]
    return pd.DataFrame(rows, columns=RUN_COLUMNS[:-1])


def run_label(case: int, model: str, loss: str, kind: str) -> str:
    """A run's folder relative to output_dir, e.g. runs/case1/dnn-proposed."""
    folder = baseline_dir("", case, model) if kind == "baseline" else run_dir("", case, model, loss)
    return folder.as_posix()


def missing_runs(errors: pd.DataFrame, study: Study | None = None) -> list[str]:
    """Expected run folders with no results in ``errors`` (``collect_errors``'), as paths relative to output_dir."""
    have = set(zip(errors["case"], errors["model"], errors["loss"]))
    return [run_label(*row) for row in expected_runs(study).itertuples(index=False)
            if (row.case, row.model, row.loss) not in have]


def is_synthetic(output_dir: Path | str) -> DataSource:
    """Whether the targets are the synthetic stand-in (truthy), with the data set's name for labels; without
    data/source.json, synthetic rather than pass as real."""
    return data_source(output_dir)
