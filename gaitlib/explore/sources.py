"""What the explorer draws, read from a study's output folder: a run's controller (each seed, or the seeds' mean;
the runs themselves come from ``evaluation.run_models``, the baselines among them), the data's mean and SE at the
nearest grid task, a person's calibration strides (a held-out subject's, or a CSV's), and the data file's continuous
walks, when it has them (``gaitlib.data.continuous``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, Task, task_key
from gaitlib.common.runs import data_dir, read_source, study_for
from gaitlib.data.preprocess import kept_strides_of, load_targets, normalise
from gaitlib.deploy.controller import Controller, TaskCurves
from gaitlib.evaluation.run_models import RunModel

SEED_MEAN = "mean"          # the seed choice that averages every seed's controller
N_PHASE = 150               # the data's phase samples: i / 149, i = 0..149
STRIDES_COLUMNS = ("stride", "sample")  # a strides CSV: these, then one column per joint


def chosen_controller(run: RunModel, seed: int | str | None = SEED_MEAN) -> "Controller | SeedMean":
    """The run's controller at one seed, or (``seed="mean"``) the mean of every seed's: a run of one seed (a
    baseline) is that seed's controller either way."""
    if seed == SEED_MEAN:
        return run.controller(run.seeds[0]) if len(run.seeds) == 1 else SeedMean(run.controllers())
    return run.controller(seed)


class SeedMean:
    """The mean of several seeds' controllers, called like one ``Controller`` (and personalized seed by seed)."""

    def __init__(self, members: list[Controller]):
        if not members:
            raise ValueError("SeedMean: no controller to average")
        first = members[0]
        for member in members[1:]:
            if member.joints != first.joints or member.trained_ranges != first.trained_ranges:
                raise ValueError(f"{member.source}: joints or trained range differ from {first.source}")
        self.members = members
        self.joints, self.trained_ranges, self.train_tasks = first.joints, first.trained_ranges, first.train_tasks
        self.name, self.source = first.name, f"mean of {len(members)} seeds"
        personal = [m.personal for m in members if m.personal is not None]
        self.personal = personal[0] | {"methods": sorted({p["method"] for p in personal})} if personal else None

    def __call__(self, phase, incline_deg, speed_mps, **options) -> np.ndarray:
        return np.mean([member(phase, incline_deg, speed_mps, **options) for member in self.members], axis=0)

    def velocity(self, phase, incline_deg, speed_mps, **options) -> np.ndarray:
        return np.mean([member.velocity(phase, incline_deg, speed_mps, **options) for member in self.members],
                       axis=0)

    def personalized(self, strides_deg, speed_mps: float, incline_deg: float,
                     method: str = "recommended") -> "SeedMean":
        return SeedMean([m.personalized(strides_deg, speed_mps, incline_deg, method) for m in self.members])

    def as_controller(self) -> Controller:
        """One ``Controller`` whose members are every seed's members: the same mean (the seeds hold as many members
        each), for what needs a ``Controller`` itself (the EKF's measurement model, with its analytic Jacobian)."""
        first = self.members[0]
        counts = {len(m.spec.get("members", ())) for m in self.members}
        if any(m.kind != "keras" or m.personal is not None for m in self.members) or len(counts) != 1:
            raise ValueError(f"{first.source}: only unpersonalized learned seeds of one architecture merge into one "
                             "controller")
        members, arrays = [], {k: v for k, v in first._spec_arrays.items()}
        for number, seed in enumerate(self.members):
            rename = {}
            for member in seed.spec["members"]:
                layers = []
                for layer in member["layers"]:
                    layer = dict(layer)
                    for key in ("kernel", "bias"):
                        if key in layer:
                            layer[key] = rename.setdefault(layer[key], f"seed{number}_{layer[key]}")
                    if "directions" in layer:
                        layer["directions"] = [{name: rename.setdefault(ref, f"seed{number}_{ref}")
                                                for name, ref in d.items()} for d in layer["directions"]]
                    layers.append(layer)
                members.append(dict(member, layers=layers))
            arrays |= {new: seed._spec_arrays[old] for old, new in rename.items()}
        return Controller(dict(first.spec, members=members), arrays, source=self.source, dtype=first.dtype)


@dataclass(frozen=True)
class NearestTask:
    task: Task              # (speed m/s, incline deg) of the grid task nearest the query
    mean: np.ndarray        # (150, J) degrees: the inter-subject mean there
    se: np.ndarray          # (150, J) degrees: its standard error
    speed_offset_mps: float  # grid task minus query
    incline_offset_deg: float


class StudyData:
    """The data a study's output folder was made from: its grid, targets (mean and SE per task) and its subjects'
    strides."""

    def __init__(self, output_dir: Path | str, study: Study | None = None):
        self.output_dir = Path(output_dir)
        self.study = study_for(self.output_dir, study)
        self.targets = load_targets(self.output_dir, self.study)
        self.joints = tuple(self.targets.joints)
        # Every grid task under the FSM baseline's nearest-task rule (the controller's TaskCurves, its one
        # implementation): "nearest" means here what it means there, without importing the baselines' fitting.
        tasks = np.array(self.targets.tasks, dtype=float).reshape(-1, 2)
        self._grid = TaskCurves({"rule": "nearest", "curves": "curves", "points": "points", "tasks": "tasks"},
                                {"curves": self.targets.mean, "points": self._normalised(tasks), "tasks": tasks})
        self._gait = None
        self._subjects: list[str] | None = None
        self._walks: dict | None = None
        self.walks_note = ""  # why the data file offers no recorded walk, when it offers none

    def _normalised(self, tasks: np.ndarray) -> np.ndarray:
        """(N, 2) normalised (speed, incline): where task distances are measured."""
        return np.stack([normalise(tasks[:, 0], "speed", self.study), normalise(tasks[:, 1], "incline", self.study)],
                        axis=-1)

    @property
    def speeds_mps(self) -> tuple[float, ...]:
        return tuple(sorted({s for s, _ in self.targets.tasks}))

    @property
    def inclines_deg(self) -> tuple[float, ...]:
        return tuple(sorted({i for _, i in self.targets.tasks}))

    def nearest(self, speed_mps: float, incline_deg: float) -> NearestTask:
        """The grid task nearest the query in normalised (speed, incline), ties to the lower speed, then incline."""
        best = int(self._grid.nearest(self._normalised(np.array([[speed_mps, incline_deg]], dtype=float)))[0])
        task = self.targets.tasks[best]
        return NearestTask(task, self.targets.mean[best], self.targets.se[best],
                           round(task[0] - speed_mps, 6), round(task[1] - incline_deg, 6))

    def gait(self):
        """The strides the targets came from (data/source.json's record), read once, when first asked for."""
        if self._gait is None:
            from gaitlib.data import load_study_gait

            self._gait = load_study_gait(self.output_dir, self.study)
        return self._gait

    def subjects(self) -> list[str]:
        """The data's subjects, as data/source.json lists them (the strides are read only to personalize)."""
        if self._subjects is None:
            try:
                listed = read_source(self.output_dir).get("subjects")
            except (OSError, ValueError):
                listed = None
            self._subjects = [str(s) for s in listed] if isinstance(listed, list) else list(self.gait().subjects)
        return list(self._subjects)

    def walks_file(self) -> Path | None:
        """The data file the study was made from (data/source.json ``source``), where its walks are."""
        try:
            source = read_source(self.output_dir).get("source")
        except (OSError, ValueError):
            return None
        return Path(source) if source else None

    def recorded_walks(self) -> dict:
        """``{"<subject>/<trial>": Walk}``: the data file's continuous walks (its ``Continuous`` group), read once
        when first asked for; none when the file has no such group, or is gone (``walks_note`` says which)."""
        if self._walks is None:
            from gaitlib.data.continuous import has_walks, load_walks

            path, self._walks = self.walks_file(), {}
            try:
                if path is None or not path.is_file():
                    self.walks_note = f"{path or data_dir(self.output_dir) / 'source.json'}: no data file to read walks"
                elif not has_walks(path):
                    self.walks_note = f"{path}: no continuous walks (no Continuous group)"
                else:
                    side = str(read_source(self.output_dir).get("side") or "right")
                    walks = load_walks(path, side=side, joints=self.joints)
                    self._walks = {f"{walk.subject}/{walk.trial}": walk for walk in walks}
            except (OSError, ValueError) as err:  # DataFileError is a ValueError: a malformed walk, named
                self.walks_note = str(err)
        return self._walks

    def recorded_walk_labels(self) -> dict[str, str]:
        from .estimate import walk_label

        return {key: walk_label(walk) for key, walk in self.recorded_walks().items()}

    def recorded_walk(self, key: str):
        walks = self.recorded_walks()
        if key not in walks:
            raise ValueError(f"{self.walks_file()}: no recorded walk {key!r} (walks: {', '.join(walks) or 'none'})")
        return walks[key]

    def calibration_task(self) -> Task:
        """Where the study's personalization records a person's calibration strides (params ``personalization``)."""
        return task_key(*self.study.personalization["calibration_task"])

    def subject_strides(self, subject: str, n_strides: int, task: Task | None = None) -> np.ndarray:
        """(k, 150, J): the first ``n_strides`` of a subject's kept strides at the calibration task."""
        task = task or self.calibration_task()
        if subject not in self.subjects():
            raise ValueError(f"{data_dir(self.output_dir)}: no subject {subject!r} (subjects {self.subjects()})")
        strides = kept_strides_of(self.gait(), self.study, subject, task)
        if n_strides < 1:
            raise ValueError(f"n_strides={n_strides}: expected at least 1")
        return strides[:n_strides]


def read_strides_csv(path: Path | str, joints: tuple[str, ...]) -> np.ndarray:
    """(k, 150, J) strides from a CSV with columns ``stride, sample, <joint>...``: one row per stride and phase
    sample (sample 0-149, at phase sample / 149), angles in degrees: the layout ``Controller.personalized`` takes."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: strides CSV not found")
    frame = pd.read_csv(path)
    missing = [c for c in (*STRIDES_COLUMNS, *joints) if c not in frame.columns]
    if missing:
        raise ValueError(f"{path}: lacks columns {missing} (expected {', '.join((*STRIDES_COLUMNS, *joints))})")
    samples = frame["sample"].to_numpy()
    if not np.array_equal(np.sort(np.unique(samples)), np.arange(N_PHASE)):
        raise ValueError(f"{path}: column sample must hold 0-{N_PHASE - 1} for every stride")
    strides = []
    for stride, rows in frame.groupby("stride", sort=True):
        if len(rows) != N_PHASE or set(rows["sample"]) != set(range(N_PHASE)):
            raise ValueError(f"{path}: stride {stride} has {len(rows)} rows, expected samples 0-{N_PHASE - 1} once")
        strides.append(rows.sort_values("sample")[list(joints)].to_numpy(dtype=float))
    values = np.stack(strides)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{path}: contains empty, NaN or infinite angles")
    return values


def write_strides_csv(strides: np.ndarray, joints: tuple[str, ...], path: Path | str) -> Path:
    """The inverse of ``read_strides_csv``: (k, 150, J) strides as a CSV of that layout."""
    k, n_phase, _ = strides.shape
    frame = pd.DataFrame({"stride": np.repeat(np.arange(k), n_phase), "sample": np.tile(np.arange(n_phase), k)})
    for j, joint in enumerate(joints):
        frame[joint] = strides[:, :, j].ravel()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(path, index=False)
    return path
