"""The study's parameters, read from the YAML files under ``params/`` (each value checked by ``validation``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .params_files import load_yaml
from .profile import Profile, read_profile
from .profile import list_profiles as profile_names
from .validation import ParamsError

PARAMS_DIR = Path(__file__).resolve().parents[2] / "params"

Task = tuple[float, float]  # (speed m/s, incline deg)


def task_key(speed: float, incline: float) -> Task:
    """A task as a hashable key, rounded so that 1.0 and 1.0000001 agree."""
    return (round(float(speed), 3), round(float(incline), 3))


@dataclass(frozen=True)
class Study:
    seed: int
    side: str
    joints: tuple[str, ...]
    n_phase: int
    speeds: tuple[float, ...]
    inclines: tuple[float, ...]
    outlier_sd: float
    training_threads: int
    normalisation: dict[str, dict[str, float]]
    hidden: tuple[int, ...]
    model_names: tuple[str, ...]
    ensembles: dict[str, tuple[str, ...]]
    losses: tuple[str, ...]
    synthetic: dict[str, Any]
    params_dir: Path
    recipe: dict[str, Any] | None = None  # the `converge` recipe's thresholds (docs/study.md 16)
    personalization: dict[str, Any] | None = None  # calibration task, strides k, draws R (docs/study.md 15)

    @property
    def tasks(self) -> list[Task]:
        """The task grid (every speed x every incline), speed-major, as (speed, incline) keys."""
        return [task_key(s, i) for s in self.speeds for i in self.inclines]

    def with_grid(self, speeds, inclines) -> "Study":
        """The same study on another task grid (the data's: docs/study.md 17); the splits follow by rule."""
        speeds, inclines = check_grid(speeds, inclines)
        return dataclasses.replace(self, speeds=speeds, inclines=inclines)

    def task_index(self, task: Task) -> tuple[int, int]:
        """(speed index, incline index) of a task on the grid."""
        speed, incline = task_key(*task)
        return (list(map(float, self.speeds)).index(speed),
                list(map(float, self.inclines)).index(incline))


def load_study(params_dir: Path | str | None = None) -> Study:
    params_dir = Path(params_dir) if params_dir else PARAMS_DIR
    path = params_dir / "study.yaml"
    raw = load_yaml(path)
    try:
        models = raw["models"]
        return Study(
            seed=int(raw["seed"]),
            side=str(raw["side"]),
            joints=tuple(raw["joints"]),
            n_phase=int(raw["n_phase"]),
            speeds=tuple(float(s) for s in raw["speeds"]),
            inclines=tuple(float(i) for i in raw["inclines"]),
            outlier_sd=float(raw["outlier_sd"]),
            training_threads=int(raw["training_threads"]),
            normalisation={k: {"low": float(v["low"]), "high": float(v["high"])}
                           for k, v in raw["normalisation"].items()},
            hidden=tuple(int(h) for h in models["hidden"]),
            model_names=tuple(models["names"]),
            ensembles={k: tuple(v) for k, v in models["ensembles"].items()},
            losses=tuple(raw["losses"]),
            synthetic=dict(raw["synthetic"]),
            params_dir=params_dir,
            recipe=raw.get("recipe"),
            personalization=raw.get("personalization"),
        )
    except KeyError as err:
        raise ParamsError(f"{path}: missing key {err}") from err


def load_baseline_params(study: Study) -> dict[str, Any]:
    """params/baselines.yaml of the study's params folder."""
    return load_yaml(study.params_dir / "baselines.yaml")


def case_number(case: int | str) -> int:
    """1 from 1, '1' or 'case1'."""
    text = str(case).strip().lower().removeprefix("case")
    if not text.isdigit():
        raise ParamsError(f"case {case!r}: expected a case number such as 1 or 'case1'")
    return int(text)


def list_cases(study: Study) -> list[int]:
    """The case numbers that have a file params/cases/case<k>.yaml."""
    stems = (p.stem.removeprefix("case") for p in (study.params_dir / "cases").glob("case*.yaml"))
    return sorted(int(stem) for stem in stems if stem.isdigit())


MIN_SPEEDS, MIN_INCLINES = 2, 3  # the smallest grid that holds a split (docs/study.md 17)
SPLIT_RULES = ("checkerboard",)


def check_grid(speeds, inclines, where: str = "task grid") -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The grid's axes, sorted and rounded as task keys; ParamsError when it cannot hold a split."""
    speeds = tuple(sorted({task_key(s, 0)[0] for s in speeds}))
    inclines = tuple(sorted({task_key(0, i)[1] for i in inclines}))
    if len(speeds) < MIN_SPEEDS or len(inclines) < MIN_INCLINES:
        raise ParamsError(f"{where}: {len(speeds)} speed(s) {list(speeds)} x {len(inclines)} incline(s) "
                          f"{list(inclines)}; a split needs at least {MIN_SPEEDS} speeds x {MIN_INCLINES} inclines "
                          "(docs/study.md 17)")
    return speeds, inclines


def grid_of_tasks(subjects_per_task: dict[Task, int], where: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The task grid of a data set (docs/study.md 17): the speeds and inclines present, every combination recorded
    for at least 2 subjects; ParamsError naming the gaps, or a grid too small for a split."""
    counts = {task_key(*task): n for task, n in subjects_per_task.items()}
    speeds, inclines = check_grid([t[0] for t in counts], [t[1] for t in counts], where)
    gaps = [(f"{s} m/s, {i:+g} deg: {counts.get((s, i), 0)} subject(s)") for s in speeds for i in inclines
            if counts.get((s, i), 0) < 2]
    if gaps:
        raise ParamsError(f"{where}: the task grid (speeds {list(speeds)} m/s x inclines {list(inclines)} deg) has "
                          f"tasks recorded for fewer than 2 subjects: {'; '.join(gaps)} (docs/study.md 17)")
    return speeds, inclines


def _grid_task(entry, speeds, inclines, path: Path) -> Task:
    """A [speed index, incline index] entry of a rule (negative: from the end) as a task of this grid."""
    if not (isinstance(entry, (list, tuple)) and len(entry) == 2 and all(isinstance(v, int) for v in entry)):
        raise ParamsError(f"{path}: add entry {entry!r} is not [speed index, incline index]")
    try:
        return task_key(speeds[entry[0]], inclines[entry[1]])
    except IndexError:
        raise ParamsError(f"{path}: add entry {list(entry)} is outside the {len(speeds)} x {len(inclines)} "
                          "task grid") from None


def load_case(case: int | str, study: Study) -> list[Task]:
    """The training tasks of a case on the study's task grid; every other grid task is a test task.

    A case file gives either a ``rule`` (``checkerboard``: the tasks whose speed index + incline index is
    even, docs/study.md 3), with ``add``: grid positions of further training tasks (docs/study.md 17's Case 2), or an
    explicit ``train`` list of [speed, incline] tasks."""
    number = case_number(case)
    path = study.params_dir / "cases" / f"case{number}.yaml"
    if not path.is_file():
        known = ", ".join(f"case{k}" for k in list_cases(study))
        raise ParamsError(f"case {case!r}: no file {path} (known cases: {known})")
    raw = load_yaml(path)
    grid = set(study.tasks)
    if "rule" in raw:
        if raw["rule"] not in SPLIT_RULES:
            raise ParamsError(f"{path}: rule {raw['rule']!r} is not one of {', '.join(SPLIT_RULES)}")
        base = [task_key(s, i) for a, s in enumerate(study.speeds) for b, i in enumerate(study.inclines)
                if (a + b) % 2 == 0]
        added = [_grid_task(entry, study.speeds, study.inclines, path) for entry in raw.get("add") or []]
        if added and not set(added) - set(base):
            raise ParamsError(f"{path}: on this task grid (speeds {list(study.speeds)}, inclines "
                              f"{list(study.inclines)}) every added task {[list(t) for t in added]} already trains "
                              "in the checkerboard, so the case adds none (docs/study.md 17)")
        return sorted(set(base) | set(added))
    if "train" not in raw or not isinstance(raw["train"], list):
        raise ParamsError(f"{path}: missing key 'rule' (e.g. checkerboard) or 'train' (a list of [speed, incline] "
                          "tasks)")
    train: list[Task] = []
    for entry in raw["train"]:
        if not (isinstance(entry, (list, tuple)) and len(entry) == 2):
            raise ParamsError(f"{path}: train entry {entry!r} is not [speed, incline]")
        task = task_key(*entry)
        if task not in grid:
            raise ParamsError(f"{path}: train task {list(task)} is not on the task grid "
                              f"(speeds {list(study.speeds)}, inclines {list(study.inclines)})")
        if task in train:
            raise ParamsError(f"{path}: train task {list(task)} is listed twice")
        train.append(task)
    return train


def splits(study: Study) -> dict[str, dict[str, list[Task]]]:
    """Every case's training and test tasks on the study's grid: what ``grid.json`` records."""
    out = {}
    for number in list_cases(study):
        train = load_case(number, study)
        trains = set(train)
        out[f"case{number}"] = {"train": train, "test": [t for t in study.tasks if t not in trains]}
    return out


def list_profiles(study: Study) -> list[str]:
    return profile_names(study.params_dir)


def load_profile(name: str, study: Study, overrides: dict[str, Any] | None = None) -> Profile:
    """The training profile ``name`` of this study, parsed once (gaitlib.common.profile): every value checked,
    any non-None override taking precedence, and its parts (main, periodic, LOSO) with their seeds."""
    return read_profile(name, study.params_dir, overrides)
