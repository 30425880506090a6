"""Reader for Embry et al.'s ``InclineExperiment.mat`` (MATLAB v7.3, i.e. HDF5)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from gaitlib.common.config import Task, task_key

N_PHASE = 150
SYNTHETIC_ATTR = "gaitlib_synthetic"  # set on the root of files written by gaitlib.data.synth
NON_TRIAL_ENTRIES = {"subjectdetails"}

_TRIAL_RE = re.compile(r"^s(?P<speed>\d+(?:x\d+)?)(?P<dir>[di])(?P<incline>\d+(?:x\d+)?)$")


class DataFileError(ValueError):
    """The data file is missing, unreadable or malformed; the message names file and key."""


def parse_trial_name(name: str) -> Task:
    """'s0x8d7x5' -> (0.8, -7.5): speed in m/s, incline in degrees (d = decline)."""
    match = _TRIAL_RE.match(name)
    if not match:
        raise ValueError(f"trial name {name!r} does not parse as s<speed>(d|i)<incline>, "
                         "e.g. 's0x8d10' or 's1i7x5'")
    speed = float(match["speed"].replace("x", "."))
    incline = float(match["incline"].replace("x", "."))
    return task_key(speed, -incline if match["dir"] == "d" else incline)


def trial_name(speed: float, incline: float) -> str:
    """(0.8, -7.5) -> 's0x8d7x5', the inverse of parse_trial_name."""
    def fmt(value: float) -> str:
        return f"{abs(value):g}".replace(".", "x")
    return f"s{fmt(speed)}{'d' if incline < 0 else 'i'}{fmt(incline)}"


@dataclass
class GaitData:
    """Strides kept after ``stepsout``: strides[(subject, speed, incline)][joint] is (n, 150)."""

    source: str
    side: str
    synthetic: bool
    strides: dict[tuple[str, float, float], dict[str, np.ndarray]] = field(default_factory=dict)
    reading: dict = field(default_factory=dict)  # how a LocoHub file was read, for data/source.json

    @property
    def subjects(self) -> list[str]:
        return sorted({key[0] for key in self.strides})

    @property
    def tasks(self) -> list[Task]:
        return sorted({(key[1], key[2]) for key in self.strides})

    def without(self, subject: str) -> "GaitData":
        """The same data with one subject left out (a leave-one-subject-out fold, docs/study.md 13)."""
        if subject not in self.subjects:
            raise KeyError(f"{self.source}: no subject {subject!r} (subjects: {', '.join(self.subjects)})")
        kept = {key: angles for key, angles in self.strides.items() if key[0] != subject}
        return GaitData(self.source, self.side, self.synthetic, kept, self.reading)


def _is_matlab_empty(dataset: h5py.Dataset) -> bool:
    return bool(np.any(dataset.attrs.get("MATLAB_empty", 0)))


def _numeric(dataset: h5py.Dataset, where: str) -> np.ndarray:
    """The dataset as floats; a non-numeric one (strings, references) is the file's fault, named."""
    raw = dataset[()]  # h5py's own errors (a truncated or corrupt file) propagate from here
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as err:
        raise DataFileError(f"{where}: expected a numeric array, got dtype {dataset.dtype}") from err


def _oriented_strides(dataset: h5py.Dataset, where: str) -> np.ndarray:
    """A (strides, 150) float array, whichever way MATLAB's column-major write left it (NaNs kept)."""
    values = _numeric(dataset, where)
    if values.ndim != 2 or N_PHASE not in values.shape:
        raise DataFileError(f"{where}: expected strides x {N_PHASE} samples, got shape {values.shape}")
    # MATLAB's strides x 150 matrix reads back as 150 x strides: axis 0 is the phase
    # axis whenever it has length 150 (also in the ambiguous 150 x 150 case).
    if values.shape[0] == N_PHASE:
        values = values.T
    return values


def _check_no_nan(values: np.ndarray, kept: np.ndarray, where: str, subject: str, trial: str,
                  side: str, joint: str) -> None:
    """Raise naming the strides that hold NaNs, numbered 1-based as MATLAB counts them in the file.

    ``values`` are the strides kept after ``stepsout``; ``kept`` their 0-based indices in the file.
    """
    nan = np.isnan(values)
    n_nan = int(nan.sum())
    if not n_nan:
        return
    rows = [int(kept[r]) + 1 for r in np.flatnonzero(nan.any(axis=1))]
    raise DataFileError(f"{where}: {n_nan} NaN values, in strides {rows[:20]} "
                        f"(subject {subject}, trial {trial}, side {side}, joint {joint}; strides counted "
                        f"1-based as in MATLAB{f', first 20 of {len(rows)}' if len(rows) > 20 else ''}; "
                        "the stepsout strides were dropped first, so these are strides the lab kept)")


def _stepsout(trial: h5py.Group, side: str, n_strides: int, where: str) -> np.ndarray:
    """0-based indices of the strides the lab marked as bad (MATLAB stores them 1-based)."""
    key = f"stepsout/{side}"
    if key not in trial:
        return np.array([], dtype=int)
    dataset = trial[key]
    if _is_matlab_empty(dataset):
        return np.array([], dtype=int)
    values = _numeric(dataset, f"{where}/{key}").ravel()
    if values.size and (np.any(values != np.round(values)) or values.min() < 1 or values.max() > n_strides):
        raise DataFileError(f"{where}/{key}: stride indices {values.tolist()} are not 1-based "
                            f"indices of the {n_strides} strides")
    return np.unique(values.astype(int) - 1)


# What h5py raises for a file it cannot read: OSError for a truncated file or unreadable
# data, KeyError ("bad object header ...") or RuntimeError/ValueError for damaged objects.
# The loader's own complaints are DataFileError, raised as they are.
_H5PY_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)


def load_incline_experiment(path: Path | str, side: str = "right",
                            joints: tuple[str, ...] = ("hip", "knee", "ankle")) -> GaitData:
    """Read every subject's and trial's sagittal joint angles, dropping ``stepsout`` strides.

    The ``stepsout`` strides are dropped before the NaN check: NaNs only in strides the lab
    rejected are fine, a NaN in a kept stride raises. Whatever h5py cannot read (a truncated
    or corrupt file) raises DataFileError naming the file, the entry and h5py's reason.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: data file not found (the real file is InclineExperiment.mat "
                            "from IEEE DataPort, DOI 10.21227/gk32-e868)")
    if not h5py.is_hdf5(path):
        raise DataFileError(f"{path}: not an HDF5 file; a MATLAB v7.3 .mat file is expected "
                            "(re-save older .mat files in MATLAB with save(..., '-v7.3'))")
    at = [f"{path}"]  # the entry being read, so that h5py's own errors can name it
    try:
        gait = _read(path, side, joints, at)
    except DataFileError:
        raise
    except _H5PY_ERRORS as err:
        reason = err.args[0] if isinstance(err, KeyError) and err.args else err
        raise DataFileError(f"{at[0]}: h5py cannot read it ({type(err).__name__}: {reason}); the file is "
                            "truncated or corrupt (compare its size with the original, or download it "
                            "again)") from err
    if not gait.strides:
        raise DataFileError(f"{path}: Gaitcycle holds no trials")
    return gait


def _read(path: Path, side: str, joints: tuple[str, ...], at: list[str]) -> GaitData:
    """The loader's body; ``at[0]`` always names the entry being read."""
    with h5py.File(path, "r") as handle:
        if "Gaitcycle" not in handle:
            raise DataFileError(f"{path}: no group 'Gaitcycle' at the top level "
                                f"(found: {', '.join(sorted(handle.keys())) or 'nothing'})")
        gait = GaitData(source=str(path), side=side, synthetic=bool(handle.attrs.get(SYNTHETIC_ATTR, False)))
        at[0] = f"{path}: Gaitcycle"
        for subject, subject_group in sorted(handle["Gaitcycle"].items()):
            at[0] = f"{path}: Gaitcycle/{subject}"
            if not isinstance(subject_group, h5py.Group):
                continue
            for name, trial in sorted(subject_group.items()):
                if name in NON_TRIAL_ENTRIES or not isinstance(trial, h5py.Group):
                    continue
                where = at[0] = f"{path}: Gaitcycle/{subject}/{name}"
                try:
                    speed, incline = parse_trial_name(name)
                except ValueError as err:
                    raise DataFileError(f"{where}: {err}") from err
                angles: dict[str, np.ndarray] = {}
                for joint in joints:
                    key = f"kinematics/jointangles/{side}/{joint}/x"
                    at[0] = f"{where}/{key}"
                    if key not in trial:
                        raise DataFileError(f"{where}: missing key {key}")
                    values = _oriented_strides(trial[key], f"{where}/{key}")
                    at[0] = f"{where}/stepsout/{side}"
                    kept = np.setdiff1d(np.arange(len(values)), _stepsout(trial, side, len(values), where))
                    angles[joint] = values[kept]
                    _check_no_nan(angles[joint], kept, f"{where}/{key}", subject, name, side, joint)
                gait.strides[(subject, speed, incline)] = angles
    return gait


def subject_names(path: Path | str) -> list[str]:
    """The subjects (groups under ``Gaitcycle``) of a data file, without reading any stride."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as handle:
            return sorted(name for name, group in handle["Gaitcycle"].items() if isinstance(group, h5py.Group))
    except _H5PY_ERRORS as err:
        raise DataFileError(f"{path}: cannot list the subjects under Gaitcycle ({type(err).__name__}: {err})") from err
