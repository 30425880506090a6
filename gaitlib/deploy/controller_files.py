"""The ``controller.npz`` file on the writing side, for every model kind, NumPy only like its reader: the header
(format, joints, the normalisation and trained ranges, the training tasks), the training subjects' curves that
personalization needs, and the atomic write. ``gaitlib.models.export`` (the Keras models) and
``gaitlib.baselines.export`` (the baselines) fill in what their kind evaluates; ``controller`` reads every file
back."""

from __future__ import annotations

import io
import json
import os
import uuid
from pathlib import Path

import numpy as np

from .controller import FORMAT, VERSION, Controller


def normalisation_ranges(normalisation: dict) -> dict[str, list[float]]:
    """A study's ``normalisation`` (params/study.yaml: ``{incline: {low, high}, speed: {low, high}}``) as the file's
    ranges (phase: the whole cycle)."""
    incline, speed = normalisation["incline"], normalisation["speed"]
    return {"phase": [0.0, 1.0], "incline": [incline["low"], incline["high"]], "speed": [speed["low"], speed["high"]]}


def checked_train_tasks(train_tasks) -> list[list[float]]:
    """The training tasks as [[speed m/s, incline deg], ...]; ValueError if empty or malformed."""
    if train_tasks is None or isinstance(train_tasks, (str, bytes)):
        raise ValueError(f"train_tasks={train_tasks!r}: expected the training tasks, a list of (speed, incline)")
    tasks = []
    for task in train_tasks:
        values = np.asarray(task, dtype=np.float64).ravel()
        if values.shape != (2,) or not np.isfinite(values).all():
            raise ValueError(f"train_tasks: {task!r} is not a finite (speed m/s, incline deg) pair")
        tasks.append([float(values[0]), float(values[1])])
    if not tasks:
        raise ValueError("train_tasks is empty: the trained range needs at least one training task")
    return tasks


def trained_ranges(tasks: list[list[float]], normalisation: dict[str, list[float]]) -> dict[str, list[float]]:
    """Speed and incline min/max over the training tasks (phase: the whole cycle)."""
    speeds, inclines = np.array(tasks).T
    trained = {"phase": [0.0, 1.0], "incline": [float(inclines.min()), float(inclines.max())],
               "speed": [float(speeds.min()), float(speeds.max())]}
    for key, unit in (("speed", "m/s"), ("incline", "deg")):
        (lo, hi), (n_lo, n_hi) = trained[key], normalisation[key]
        if lo < n_lo or hi > n_hi:
            raise ValueError(f"train_tasks: {key} {lo:g} to {hi:g} {unit} reaches outside the normalisation range "
                             f"[{n_lo:g}, {n_hi:g}] {unit} (tasks are (speed m/s, incline deg) pairs)")
    return trained


def file_content(spec: dict, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every entry of the controller file: the arrays, the spec as JSON and the tables derived from it."""
    def table(ranges):
        return np.array([ranges["phase"], ranges["incline"], ranges["speed"]], dtype=np.float64)

    return dict(arrays, spec=np.array(json.dumps(spec)), joints=np.array(spec["joints"]),
                trained_ranges=table(spec["trained_ranges"]),
                normalisation_ranges=table(spec["normalisation_ranges"]))


def write_controller(path: Path | str, spec: dict, arrays: dict[str, np.ndarray]) -> Path:
    """A spec and its arrays as one controller ``.npz``, written atomically (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, **file_content(spec, arrays))
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as handle:
            handle.write(buffer.getvalue())
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def header(name: str, kind: str, joints, normalisation: dict) -> dict:
    """What every controller file states of itself: format, kind, joints, units, the normalisation range."""
    return {"format": FORMAT, "version": VERSION, "kind": kind, "model": name,
            "joints": list(joints), "normalisation_ranges": normalisation_ranges(normalisation),
            "units": {"phase": "cycle fraction", "incline": "deg", "speed": "m/s", "angles": "deg"},
            "inputs": ["phase", "incline", "speed"],
            "normalisation": "(value - low) / (high - low) for incline and speed, with normalisation_ranges; "
                             "phase as is",
            "trained_ranges_note": "min and max of speed and incline over train_tasks: queries outside are "
                                   "refused unless clamped or explicitly extrapolated (up to normalisation_ranges)"}


def add_trained(spec: dict, train_tasks) -> dict:
    """The training tasks and the trained range they span, checked."""
    tasks = checked_train_tasks(train_tasks)
    spec["train_tasks"] = tasks
    spec["trained_ranges"] = trained_ranges(tasks, spec["normalisation_ranges"])
    return spec


PERSONAL_ARRAYS = ("personal_tasks", "personal_subjects", "personal_stride_sd")


def add_personal(spec: dict, arrays: dict, personal: dict | None) -> None:
    """The training subjects' own curves a controller needs to personalize itself (docs/study.md 15)."""
    if personal is None:
        return
    missing = [k for k in PERSONAL_ARRAYS if k not in personal]
    if missing:
        raise ValueError(f"personal: missing {', '.join(missing)} (see data.preprocess.personal_reference)")
    arrays.update({k: np.asarray(personal[k]) for k in PERSONAL_ARRAYS})
    spec["personal"] = {"n_subjects": int(len(personal["personal_subjects"])),
                        "note": "personal_subjects (S, T, J, 150): the training subjects' own mean curves at "
                                "personal_tasks (speed m/s, incline deg); personal_stride_sd (J, 150): the "
                                "pooled stride-to-stride SD; used by Controller.personalized"}


def add_personal_population(spec: dict, arrays: dict) -> None:
    """Add the model's own curves at the training subjects' tasks (``personal_population``) to a controller that
    can be personalized, so that ``Controller.personalized`` never evaluates the model there on the device. They
    come from the controller the file would hold (its spec through JSON, as a loaded file has it)."""
    if "personal_subjects" not in arrays:
        return
    arrays["personal_population"] = controller_of(spec, arrays).population_at_personal_tasks()
    spec["personal"]["note"] += "; personal_population (T, J, 150): this model's own curves there (float64)"


def controller_of(spec: dict, arrays: dict[str, np.ndarray], dtype=np.float32) -> Controller:
    """The controller a file of this spec and these arrays holds, without writing it (its spec through JSON,
    as a loaded file has it)."""
    content = file_content(spec, arrays)
    return Controller(json.loads(str(content.pop("spec"))), content, dtype=dtype)
