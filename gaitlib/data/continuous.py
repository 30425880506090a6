"""Continuous walks: the ``Continuous`` recordings of ``InclineExperiment.mat`` (the real file or the stand-in),
with their heel strikes and the truth that follows from them.

The layout read, in h5py's view (MATLAB stores arrays column-major, so MATLAB's N x 3 reads as 3 x N; either
orientation is accepted), as the public readers of the real file index it (twhsu-stanley/
Robotic_prosthetics_state_estimation's ``continuous_data_incExp.py``, jmontp's dataport readers):

- ``Continuous/<subject>/<trial>/time``: (1, N) seconds (100 Hz in the real file);
- ``Continuous/<subject>/<trial>/description``: (2, k) HDF5 object references, a MATLAB cell: row 0 the names,
  row 1 the values (1 x 1 doubles); the speed (m/s) and the incline (deg) are the cells named so, else, as the
  readers above take them, columns 0 and 1;
- ``Continuous/<subject>/<trial>/kinematics/jointangles/<side>/<joint>``: (3, N) degrees, row 0 sagittal;
- the heel strikes: ``Gaitcycle/<subject>/<trial>/cycles/<side>/frame``, (strides, 150), the frame of each of a
  stride's 150 samples: ``frame[:, 0]`` are the strides' heel strikes, ``frame[-1, -1]`` the end of the last.
  MATLAB counts frames from 1, so sample index = frame - 1 (rounded). The anchor above uses the frames as
  0-based indices, which puts every heel strike one sample (10 ms, about 1 % of a stride) late if they are
  1-based, as a MATLAB index is; the real file was not at hand to settle it, so this follows MATLAB's convention.
  A (150, strides) array, or a plain list of heel strikes, is read as well.

The stand-in's ramps extend the layout (gaitlib.data.synth_walks): their heel strikes at
``Continuous/<subject>/<trial>/cycles/<side>/frame`` (where ``Gaitcycle`` has no such trial), and every sample's
speed and incline at ``Continuous/<subject>/<trial>/speed`` and ``.../incline`` (1, N), read in place of the
description's scalars when present.

Truth (``Walk.truth``): phase linear in time from 0 at each heel strike to the next, phase rate 1 / that stride's
time, speed and incline the trial's (per sample); phase and phase rate are NaN before the first heel strike and
after the last. Angles must be finite between the first and the last heel strike (outside it there is no truth).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pandas as pd

from .loader import _H5PY_ERRORS, N_PHASE, DataFileError, _numeric

SIDES = ("left", "right")
JOINTS = ("pelvis", "hip", "knee", "ankle", "foot")
NON_TRIAL_ENTRIES = {"subjectdetails"}
TRUTH_COLUMNS = ("time_s", "phase", "phase_rate_hz", "speed_mps", "incline_deg")


@dataclass
class Walk:
    """One leg's sagittal angles along a continuous recording, its heel strikes (0-based sample indices) and the
    task per sample; ``ramped`` when speed or incline changes along it."""

    subject: str
    trial: str
    side: str
    time_s: np.ndarray
    angles_deg: dict[str, np.ndarray]
    heel_strikes: np.ndarray
    speed_mps: np.ndarray
    incline_deg: np.ndarray
    ramped: bool

    def truth(self) -> pd.DataFrame:
        """time_s, phase, phase_rate_hz, speed_mps, incline_deg per sample. Phase runs linearly in time from 0 at
        a heel strike towards 1 at the next, phase rate is 1 / that stride's time; at the last heel strike phase
        is 0 and the rate the last stride's; before the first and after the last both are NaN."""
        time = np.asarray(self.time_s, dtype=float)
        strikes = np.asarray(self.heel_strikes, dtype=int)
        stride = np.searchsorted(strikes, np.arange(len(time)), side="right") - 1
        inside = (stride >= 0) & (stride < len(strikes) - 1)
        stride = np.clip(stride, 0, len(strikes) - 2)
        start, stop = time[strikes[stride]], time[strikes[stride + 1]]
        phase = np.where(inside, (time - start) / (stop - start), np.nan)
        rate = np.where(inside, 1.0 / (stop - start), np.nan)
        last = strikes[-1]
        phase[last], rate[last] = 0.0, 1.0 / (time[last] - time[strikes[-2]])
        return pd.DataFrame({"time_s": time, "phase": phase, "phase_rate_hz": rate,
                             "speed_mps": np.asarray(self.speed_mps, dtype=float),
                             "incline_deg": np.asarray(self.incline_deg, dtype=float)})


def has_walks(path: Path | str) -> bool:
    """Whether the data file holds continuous walks: an HDF5 file whose ``Continuous`` group holds a recording
    (False for anything else, e.g. a LocoHub parquet file or folder)."""
    path = Path(path)
    if not path.is_file() or not h5py.is_hdf5(path):
        return False
    try:
        with h5py.File(path, "r") as handle:
            return "Continuous" in handle and bool(_walk_entries(handle["Continuous"]))
    except _H5PY_ERRORS as err:
        raise DataFileError(f"{path}: h5py cannot read it ({type(err).__name__}: {err}); the file is truncated or "
                            "corrupt") from err


def load_walks(path: Path | str, side: str = "right", joints: tuple[str, ...] = ("hip", "knee", "ankle"),
               subjects: Iterable[str] | None = None) -> list[Walk]:
    """Every continuous walk of the file (or of ``subjects``), for one leg, in subject and trial order.

    DataFileError naming the file and the key when the file has no ``Continuous`` group, a walk lacks a key, a
    heel strike falls outside its walk, or a value is NaN."""
    if side not in SIDES:
        raise ValueError(f"load_walks: side {side!r} is not one of {', '.join(SIDES)}")
    unknown = [joint for joint in joints if joint not in JOINTS]
    if unknown:
        raise ValueError(f"load_walks: joints {unknown} are not among {', '.join(JOINTS)}")
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: data file not found")
    if not h5py.is_hdf5(path):
        raise DataFileError(f"{path}: not an HDF5 file, so it has no continuous walks (a MATLAB v7.3 .mat file "
                            "is expected)")
    at = [f"{path}"]
    try:
        with h5py.File(path, "r") as handle:
            return _read(handle, path, side, tuple(joints), None if subjects is None else list(subjects), at)
    except DataFileError:
        raise
    except _H5PY_ERRORS as err:
        reason = err.args[0] if isinstance(err, KeyError) and err.args else err
        raise DataFileError(f"{at[0]}: h5py cannot read it ({type(err).__name__}: {reason}); the file is "
                            "truncated or corrupt") from err


def _walk_entries(continuous: h5py.Group) -> list[tuple[str, str]]:
    """(subject, trial) of every recording under ``Continuous``, sorted."""
    entries = []
    for subject, group in sorted(continuous.items()):
        if isinstance(group, h5py.Group):
            entries += [(subject, trial) for trial, walk in sorted(group.items())
                        if trial not in NON_TRIAL_ENTRIES and isinstance(walk, h5py.Group)]
    return entries


def _read(handle: h5py.File, path: Path, side: str, joints: tuple[str, ...], subjects: list[str] | None,
          at: list[str]) -> list[Walk]:
    if "Continuous" not in handle:
        raise DataFileError(f"{path}: no group 'Continuous' at the top level (found: "
                            f"{', '.join(sorted(handle.keys())) or 'nothing'}), so it has no continuous walks")
    entries = _walk_entries(handle["Continuous"])
    if not entries:
        raise DataFileError(f"{path}: the group 'Continuous' holds no recordings, so it has no continuous walks "
                            "(a synthetic stand-in written before it had walks: write it again)")
    if subjects is not None:
        known = sorted({subject for subject, _ in entries})
        missing = [subject for subject in subjects if subject not in known]
        if missing:
            raise DataFileError(f"{path}: no continuous walks of subjects {missing} under Continuous "
                                f"(subjects: {', '.join(known)})")
        entries = [entry for entry in entries if entry[0] in subjects]
    walks = []
    for subject, trial in entries:
        at[0] = f"{path}: Continuous/{subject}/{trial}"
        walks.append(_read_walk(handle, path, subject, trial, side, joints, at))
    return walks


def _dataset(group: h5py.Group, key: str, where: str) -> h5py.Dataset:
    if key not in group or not isinstance(group[key], h5py.Dataset):
        raise DataFileError(f"{where}: missing key {key}")
    return group[key]


def _vector(dataset: h5py.Dataset, where: str, n: int | None = None) -> np.ndarray:
    """A (1, N) or (N, 1) array as (N,)."""
    values = _numeric(dataset, where)
    if values.ndim > 2 or (values.ndim == 2 and 1 not in values.shape):
        raise DataFileError(f"{where}: expected a 1 x N array, got shape {values.shape}")
    values = values.ravel()
    if n is not None and len(values) != n:
        raise DataFileError(f"{where}: {len(values)} samples, but the walk's time has {n}")
    return values


def _sagittal(dataset: h5py.Dataset, where: str, n: int) -> np.ndarray:
    """Row 0 of a (3, N) joint-angle array (or column 0 of MATLAB's N x 3 as stored untransposed)."""
    values = _numeric(dataset, where)
    if values.ndim == 2 and values.shape[1] == n and values.shape[0] <= 3:
        return values[0]
    if values.ndim == 2 and values.shape[0] == n and values.shape[1] <= 3:
        return values[:, 0]
    raise DataFileError(f"{where}: expected 3 x {n} angles (sagittal, frontal, transverse), got shape "
                        f"{values.shape}")


def _heel_strikes(dataset: h5py.Dataset, where: str, n: int) -> np.ndarray:
    """0-based sample indices of the heel strikes from MATLAB's 1-based frames (see the module docstring)."""
    frames = _numeric(dataset, where)
    if frames.ndim == 2 and frames.shape[1] == N_PHASE:  # the real file's strides x 150
        strikes = np.concatenate([frames[:, 0], frames[-1:, -1]])
    elif frames.ndim == 2 and frames.shape[0] == N_PHASE:
        strikes = np.concatenate([frames[0, :], frames[-1:, -1]])
    elif frames.ndim <= 2 and (frames.ndim < 2 or 1 in frames.shape):
        strikes = frames.ravel()
    else:
        raise DataFileError(f"{where}: expected strides x {N_PHASE} frames (or a list of heel strikes), got "
                            f"shape {frames.shape}")
    if np.isnan(strikes).any():
        raise DataFileError(f"{where}: NaN heel strikes (at {np.flatnonzero(np.isnan(strikes)).tolist()[:10]})")
    strikes = np.unique(np.round(strikes).astype(int) - 1)
    outside = strikes[(strikes < 0) | (strikes >= n)]
    if outside.size:
        raise DataFileError(f"{where}: heel strikes at samples {(outside + 1).tolist()[:10]} (1-based frames) fall "
                            f"outside the walk's {n} samples")
    if len(strikes) < 2:
        raise DataFileError(f"{where}: {len(strikes)} heel strike(s); a walk needs at least one whole stride")
    lengths = np.diff(strikes)
    long = np.flatnonzero(lengths > 1.75 * np.median(lengths))
    if long.size:
        raise DataFileError(f"{where}: the strides are not contiguous: {long.size} interval(s) between heel strikes "
                            f"longer than 1.75 x the median stride ({int(np.median(lengths))} samples), e.g. frames "
                            f"{strikes[long[0]] + 1}-{strikes[long[0] + 1] + 1}; their phase is unknown")
    return strikes


def _references(handle: h5py.File, dataset: h5py.Dataset, where: str) -> np.ndarray:
    """The cell array's references as (2, k): row 0 names, row 1 values."""
    if h5py.check_ref_dtype(dataset.dtype) is None:
        raise DataFileError(f"{where}: expected a MATLAB cell of object references, got dtype {dataset.dtype}")
    cells = dataset[()]
    if cells.ndim != 2 or 2 not in cells.shape:
        raise DataFileError(f"{where}: expected a 2 x k cell of names and values, got shape {cells.shape}")
    return cells if cells.shape[0] == 2 else cells.T


def _name(handle: h5py.File, reference) -> str | None:
    """A MATLAB char array's text, or None for anything else."""
    try:
        values = handle[reference][()]
    except _H5PY_ERRORS:
        return None
    if not (isinstance(values, np.ndarray) and np.issubdtype(values.dtype, np.integer)):
        return None
    return "".join(chr(int(c)) for c in values.ravel()).strip().lower()


def _description(handle: h5py.File, group: h5py.Group, where: str) -> tuple[float, float]:
    """(speed m/s, incline deg) of the trial's description."""
    key = f"{where}/description"
    cells = _references(handle, _dataset(group, "description", where), key)
    names = [_name(handle, reference) for reference in cells[0]]

    def column(words: tuple[str, ...], default: int) -> int:
        named = [k for k, name in enumerate(names) if name and any(word in name for word in words)]
        return named[0] if named else default

    found = []
    for quantity, k in (("speed", column(("speed",), 0)), ("incline", column(("incline", "ramp", "slope"), 1))):
        if k >= cells.shape[1]:
            raise DataFileError(f"{key}: no cell for the {quantity} (shape {cells.shape})")
        try:
            value = _numeric(handle[cells[1, k]], f"{key}[1][{k}]").ravel()
        except _H5PY_ERRORS as err:
            raise DataFileError(f"{key}[1][{k}]: the {quantity}'s reference does not resolve ({err})") from err
        if value.size != 1 or not np.isfinite(value[0]):
            raise DataFileError(f"{key}[1][{k}]: the {quantity} is {value.tolist()}, expected one finite number")
        found.append(float(value[0]))
    return found[0], found[1]


def _read_walk(handle: h5py.File, path: Path, subject: str, trial: str, side: str, joints: tuple[str, ...],
               at: list[str]) -> Walk:
    where = f"{path}: Continuous/{subject}/{trial}"
    group = handle["Continuous"][subject][trial]
    time = _vector(_dataset(group, "time", where), f"{where}/time")
    n = len(time)
    # The heel strikes: the real file's under Gaitcycle, else the stand-in's ramps' beside the walk.
    key = f"cycles/{side}/frame"
    gaitcycle = handle.get(f"Gaitcycle/{subject}/{trial}")
    if isinstance(gaitcycle, h5py.Group) and key in gaitcycle:
        frames, frames_at = gaitcycle[key], f"{path}: Gaitcycle/{subject}/{trial}/{key}"
    elif key in group:
        frames, frames_at = group[key], f"{where}/{key}"
    else:
        raise DataFileError(f"{path}: Gaitcycle/{subject}/{trial}: missing key {key} (the heel strikes of "
                            f"Continuous/{subject}/{trial}; nor is there {key} beside the walk)")
    at[0] = frames_at
    strikes = _heel_strikes(frames, frames_at, n)
    span = slice(strikes[0], strikes[-1] + 1)
    angles = {}
    for joint in joints:
        key = f"kinematics/jointangles/{side}/{joint}"
        at[0] = f"{where}/{key}"
        angles[joint] = _sagittal(_dataset(group, key, where), f"{where}/{key}", n)
        bad = np.flatnonzero(np.isnan(angles[joint][span])) + strikes[0]
        if bad.size:
            raise DataFileError(f"{where}/{key}: {bad.size} NaN values between the first and the last heel strike "
                                f"(samples {bad[:10].tolist()}, 0-based)")
    at[0] = where
    if "speed" in group and "incline" in group:  # the stand-in's ramps: every sample's task
        speed, incline = (_vector(group[k], f"{where}/{k}", n) for k in ("speed", "incline"))
    else:
        speed_mps, incline_deg = _description(handle, group, where)
        speed, incline = np.full(n, speed_mps), np.full(n, incline_deg)
    for name, values in (("speed", speed), ("incline", incline)):
        if not np.isfinite(values).all():
            raise DataFileError(f"{where}/{name}: {int((~np.isfinite(values)).sum())} values are not finite")
    if not np.isfinite(time).all() or np.any(np.diff(time) <= 0):
        raise DataFileError(f"{where}/time: not finite and increasing")
    return Walk(subject, trial, side, time, angles, strikes, speed, incline,
                ramped=bool(np.ptp(speed) > 0 or np.ptp(incline) > 0))
