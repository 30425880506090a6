"""From strides to targets: outlier removal, subject means, inter-subject mean and SE (docs/study.md 2-3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, Task, task_key
from gaitlib.common.runs import data_source, preprocessed_file
from gaitlib.deploy.controller import (
    PHASE_ENCODINGS,  # one definition of the encodings and their maths: the controller's
)
from gaitlib.deploy.controller import encode_phase as _periodic_inputs

from .loader import GaitData

TARGET_COLUMNS = ["speed", "incline", "phase", "joint", "mean", "se", "n_subjects"]
SURFACE_SPEED = 1.0   # m/s: F5/F6 draw each model over phase x incline at this speed
SURFACE_POINTS = 150  # phase points and incline points of that grid


def outlier_mask(strides: np.ndarray, n_sd: float) -> np.ndarray:
    """True for strides (rows) within n_sd pooled SDs of the pooled mean at every instant."""
    if len(strides) < 2:
        return np.ones(len(strides), dtype=bool)
    mean = strides.mean(axis=0)
    sd = strides.std(axis=0, ddof=1)
    return ~np.any(np.abs(strides - mean) > n_sd * sd, axis=1)


@dataclass
class Targets:
    """Inter-subject mean and SE per task, phase point and joint: arrays (tasks, phase, joints)."""

    tasks: list[Task]
    joints: tuple[str, ...]
    mean: np.ndarray
    se: np.ndarray
    n_subjects: np.ndarray  # (tasks, joints)
    synthetic: bool = False

    @property
    def phase(self) -> np.ndarray:
        n_phase = self.mean.shape[1]
        return np.arange(n_phase) / (n_phase - 1)

    def index(self, task: Task) -> int:
        key = task_key(*task)
        if key not in self.tasks:
            raise KeyError(f"task (speed {key[0]} m/s, incline {key[1]} deg) is not in the targets "
                           f"(it has {len(self.tasks)} tasks)")
        return self.tasks.index(key)

    def select(self, tasks: list[Task]) -> "Targets":
        rows = [self.index(t) for t in tasks]
        return Targets([task_key(*t) for t in tasks], self.joints, self.mean[rows], self.se[rows],
                       self.n_subjects[rows], self.synthetic)

    def to_frame(self) -> pd.DataFrame:
        n_tasks, n_phase, n_joints = self.mean.shape
        speed, incline = np.array(self.tasks).T
        return pd.DataFrame({
            "speed": np.repeat(speed, n_phase * n_joints),
            "incline": np.repeat(incline, n_phase * n_joints),
            "phase": np.tile(np.repeat(self.phase, n_joints), n_tasks),
            "joint": np.tile(self.joints, n_tasks * n_phase),
            "mean": self.mean.ravel(),
            "se": self.se.ravel(),
            "n_subjects": np.repeat(self.n_subjects, n_phase, axis=0).ravel(),
        })[TARGET_COLUMNS]

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, joints: tuple[str, ...], synthetic: bool = False) -> "Targets":
        missing = set(TARGET_COLUMNS) - set(frame.columns)
        if missing:
            raise ValueError(f"targets table lacks columns {sorted(missing)}")
        tasks = sorted({task_key(s, i) for s, i in zip(frame["speed"], frame["incline"])})
        n_phase = frame["phase"].nunique()
        keyed = frame.assign(task=[tasks.index(task_key(s, i)) for s, i in zip(frame["speed"], frame["incline"])],
                             phase_index=np.rint(frame["phase"] * (n_phase - 1)).astype(int),
                             joint_index=frame["joint"].map({j: k for k, j in enumerate(joints)}))
        if keyed["joint_index"].isna().any():
            raise ValueError(f"targets table has joints {sorted(set(frame['joint']) - set(joints))} "
                             f"outside {list(joints)}")
        shape = (len(tasks), n_phase, len(joints))
        if len(keyed) != np.prod(shape):
            raise ValueError(f"targets table has {len(keyed)} rows, expected {np.prod(shape)} "
                             f"({len(tasks)} tasks x {n_phase} phases x {len(joints)} joints)")
        mean, se = np.full(shape, np.nan), np.full(shape, np.nan)
        n_subjects = np.zeros(shape[::2], dtype=int)
        idx = (keyed["task"].to_numpy(), keyed["phase_index"].to_numpy(), keyed["joint_index"].to_numpy(int))
        mean[idx], se[idx] = keyed["mean"], keyed["se"]
        n_subjects[idx[0], idx[2]] = keyed["n_subjects"]
        return cls(tasks, tuple(joints), mean, se, n_subjects, synthetic)


def _kept_strides(gait: GaitData, study: Study):
    """(task index, joint index, subject, its kept strides (n, 150)): outliers dropped from the pooled strides
    of the subjects present (docs/study.md section 2); subjects with no kept stride are left out."""
    for t, (speed, incline) in enumerate(gait.tasks):
        subjects = [s for s in gait.subjects if (s, speed, incline) in gait.strides]
        for j, joint in enumerate(study.joints):
            per_subject = [gait.strides[(s, speed, incline)][joint] for s in subjects]
            pooled = np.concatenate(per_subject)
            keep = outlier_mask(pooled, study.outlier_sd)
            bounds = np.cumsum([0] + [len(p) for p in per_subject])
            for subject, a, b in zip(subjects, bounds[:-1], bounds[1:]):
                if keep[a:b].any():
                    yield t, j, subject, pooled[a:b][keep[a:b]]


def _subject_means(gait: GaitData, study: Study) -> dict[tuple[int, int], dict[str, np.ndarray]]:
    """{(task index, joint index): {subject: mean stride}}: outliers dropped from the pooled strides
    of the subjects present, then each subject's kept strides averaged (docs/study.md section 2)."""
    means: dict[tuple[int, int], dict[str, np.ndarray]] = {
        (t, j): {} for t in range(len(gait.tasks)) for j in range(len(study.joints))}
    for t, j, subject, kept in _kept_strides(gait, study):
        means[t, j][subject] = kept.mean(axis=0)
    return means


def pooled_stride_sd(gait: GaitData, study: Study) -> np.ndarray:
    """(J, 150): the stride-to-stride SD of one person at one task, pooled over subjects and tasks (the
    root of the mean within-subject variance of the kept strides), what personalization's noise model uses."""
    variances: dict[int, list[np.ndarray]] = {}
    for _, j, _, kept in _kept_strides(gait, study):
        if len(kept) >= 2:
            variances.setdefault(j, []).append(kept.var(axis=0, ddof=1))
    return np.stack([np.sqrt(np.mean(variances[j], axis=0)) for j in range(len(study.joints))])


def compute_targets(gait: GaitData, study: Study) -> Targets:
    """Drop outliers from the pooled strides, average each subject, then across subjects."""
    tasks = gait.tasks
    shape = (len(tasks), study.n_phase, len(study.joints))
    mean, se = np.zeros(shape), np.zeros(shape)
    n_subjects = np.zeros(shape[::2], dtype=int)
    for (t, j), by_subject in _subject_means(gait, study).items():
        if len(by_subject) < 2:
            speed, incline = tasks[t]
            raise ValueError(f"{gait.source}: task (speed {speed} m/s, incline {incline} deg), joint "
                             f"{study.joints[j]}: {len(by_subject)} subject(s) left after outlier removal; "
                             "the SE needs at least 2")
        subject_means = np.array(list(by_subject.values()))
        mean[t, :, j] = subject_means.mean(axis=0)
        se[t, :, j] = subject_means.std(axis=0, ddof=1) / np.sqrt(len(subject_means))
        n_subjects[t, j] = len(subject_means)
    return Targets(tasks, tuple(study.joints), mean, se, n_subjects, gait.synthetic)


def subject_curves(gait: GaitData, study: Study) -> tuple[list[str], np.ndarray]:
    """Each subject's own mean curve, (subjects, tasks, phase, joints) over ``gait.tasks``, after the
    same stepsout and pooled-outlier steps as the targets; NaN where a subject has no kept stride."""
    subjects = gait.subjects
    curves = np.full((len(subjects), len(gait.tasks), study.n_phase, len(study.joints)), np.nan)
    for (t, j), by_subject in _subject_means(gait, study).items():
        for subject, curve in by_subject.items():
            curves[subjects.index(subject), t, :, j] = curve
    return subjects, curves


def normalise(values: np.ndarray | float, name: str, study: Study) -> np.ndarray:
    """Map incline (deg) or speed (m/s) to [0, 1] with the ranges in params (eq. 12)."""
    bounds = study.normalisation[name]
    return (np.asarray(values, dtype=float) - bounds["low"]) / (bounds["high"] - bounds["low"])




def check_phase_encoding(encoding: str) -> str:
    if encoding not in PHASE_ENCODINGS:
        raise ValueError(f"phase_encoding={encoding!r}: valid encodings are {', '.join(PHASE_ENCODINGS)}")
    return encoding


def n_model_inputs(encoding: str = "linear") -> int:
    """3 for the paper's (phase, incline, speed); 4 for (sin 2 pi phase, cos 2 pi phase, incline, speed)."""
    return 3 if check_phase_encoding(encoding) == "linear" else 4


def encode_phase(x: np.ndarray, encoding: str = "linear") -> np.ndarray:
    """(..., 3) normalised (phase, incline, speed) -> the model's inputs under ``encoding`` (docs/study.md 14).

    ``periodic`` replaces phase by sin 2 pi phase and cos 2 pi phase, so phase 0 and phase 1 are
    the same input and a model cannot jump at heel strike.
    """
    x = np.asarray(x, dtype=float)
    return x if check_phase_encoding(encoding) == "linear" else _periodic_inputs(x)


def model_inputs(phase: np.ndarray, incline: np.ndarray, speed: np.ndarray, study: Study,
                 encoding: str = "linear") -> np.ndarray:
    """(N, 3) normalised inputs in the model's order (phase, incline, speed), or (N, 4) if periodic."""
    phase, incline, speed = np.broadcast_arrays(np.asarray(phase, float), incline, speed)
    x = np.stack([phase, normalise(incline, "incline", study), normalise(speed, "speed", study)], axis=-1)
    return encode_phase(x, encoding)


def task_inputs(tasks: list[Task], study: Study, encoding: str = "linear") -> np.ndarray:
    """(len(tasks) * 150, 3 or 4) inputs for every phase point of each task, task-major."""
    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    speed, incline = np.array(tasks, dtype=float).reshape(-1, 2).T
    x = model_inputs(phase[None, :], incline[:, None], speed[:, None], study, encoding)
    return x.reshape(-1, x.shape[-1])


def training_arrays(targets: Targets, tasks: list[Task], study: Study,
                    encoding: str = "linear") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inputs X (N, 3 or 4), target means Y (N, 3) and SEs (N, 3) for the given tasks."""
    subset = targets.select(tasks)
    n_joints = len(targets.joints)
    return (task_inputs(tasks, study, encoding), subset.mean.reshape(-1, n_joints),
            subset.se.reshape(-1, n_joints))


def split_of(task: Task, train_tasks: list[Task]) -> str:
    return "train" if task_key(*task) in {task_key(*t) for t in train_tasks} else "test"


def surface_frame(predict, study: Study) -> pd.DataFrame:
    """surface.csv: ``predict(phase, incline_deg, speed_mps) -> (N, joints)`` over the F5/F6 grid.

    150 phases in [0, 1] x 150 inclines over the normalisation range, at SURFACE_SPEED; phase-major rows.
    """
    bounds = study.normalisation["incline"]
    phase, incline = np.meshgrid(np.linspace(0, 1, SURFACE_POINTS),
                                 np.linspace(bounds["low"], bounds["high"], SURFACE_POINTS), indexing="ij")
    phase, incline = phase.ravel(), incline.ravel()
    pred = np.asarray(predict(phase, incline, np.full_like(phase, SURFACE_SPEED)))
    joints = list(study.joints)
    return pd.DataFrame({"phase": np.repeat(phase, len(joints)), "incline": np.repeat(incline, len(joints)),
                         "joint": np.tile(joints, phase.size), "pred": pred.ravel()})


def load_targets(output_dir: Path | str, study: Study) -> Targets:
    """The preprocessed targets a run trains and is scored on (data/targets.csv)."""
    path = preprocessed_file(output_dir, "targets.csv")
    return Targets.from_frame(pd.read_csv(path), study.joints, synthetic=data_source(output_dir))


def personal_reference(gait: GaitData, study: Study, tasks: list[Task]) -> dict[str, np.ndarray]:
    """What a controller.npz carries for personalization (docs/study.md 15): the grid ``tasks`` (T, 2), every
    subject's own mean curve there (S, T, J, 150; subjects lacking a task are left out) and the pooled
    stride-to-stride SD (J, 150)."""
    subjects, curves = subject_curves(gait, study)
    order = [gait.tasks.index(t) for t in tasks]
    curves = np.transpose(curves[:, order], (0, 1, 3, 2))  # (S, T, J, P)
    complete = np.all(np.isfinite(curves), axis=(1, 2, 3))
    return {"personal_tasks": np.array(tasks, dtype=np.float64),
            "personal_subjects": curves[complete].astype(np.float32),
            "personal_stride_sd": pooled_stride_sd(gait, study).astype(np.float32)}


def kept_strides_of(gait: GaitData, study: Study, subject: str, task: Task) -> np.ndarray:
    """(n, 150, J): one subject's strides at one task that survive the stepsout and the pooled outlier step
    (docs/study.md section 2) in every joint: a person's calibration strides (docs/study.md 15)."""
    if task not in gait.tasks:
        raise ValueError(f"{gait.source}: task {list(task)} is not in the data")
    speed, incline = task
    if (subject, speed, incline) not in gait.strides:
        raise ValueError(f"{gait.source}: subject {subject} has no strides at {speed} m/s, {incline} deg")
    subjects = [s for s in gait.subjects if (s, speed, incline) in gait.strides]
    keep_all = None
    angles = []
    for joint in study.joints:
        per_subject = [gait.strides[(s, speed, incline)][joint] for s in subjects]
        keep = outlier_mask(np.concatenate(per_subject), study.outlier_sd)
        bounds = np.cumsum([0] + [len(p) for p in per_subject])
        k = subjects.index(subject)
        mine = keep[bounds[k]:bounds[k + 1]]
        keep_all = mine if keep_all is None else keep_all & mine
        angles.append(per_subject[k])
    return np.stack([a[keep_all] for a in angles], axis=-1)


def personal_reference_of(output_dir: Path | str, study: Study, tasks: list) -> dict | None:
    """The training subjects' curves a run's controller.npz carries for personalization (docs/study.md 15), from
    the strides the targets came from (data/source.json); None when the folder has no such record."""
    from . import load_study_gait

    try:
        gait = load_study_gait(output_dir, study)
    except (OSError, ValueError, KeyError) as err:
        print(f"warning: controller.npz without the subjects' curves personalization needs: {err}", flush=True)
        return None
    return personal_reference(gait, study, list(tasks))
