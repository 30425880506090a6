"""The synthetic stand-in's continuous walks: a ``Continuous`` group in the real ``InclineExperiment.mat``'s layout.

The real file's layout, as its public readers index it (twhsu-stanley/Robotic_prosthetics_state_estimation's
``continuous_data_incExp.py``, jmontp's dataport readers), in h5py's view (MATLAB stores arrays column-major, so
MATLAB's N x 3 reads as 3 x N):

- ``Continuous/<subject>/<trial>/time``: (1, N) seconds, at 100 Hz;
- ``Continuous/<subject>/<trial>/description``: (2, k) HDF5 object references, a MATLAB cell array: row 0 the
  names, row 1 the values; column 0 the speed (m/s), column 1 the incline (deg), each value a 1 x 1 double (the
  referenced objects live under ``#refs#``, as MATLAB writes them);
- ``Continuous/<subject>/<trial>/kinematics/jointangles/{left,right}/{pelvis,hip,knee,ankle,foot}``: (3, N)
  degrees, row 0 sagittal (rows 1 and 2, frontal and transverse, are zeros here);
- ``Gaitcycle/<subject>/<trial>/cycles/{left,right}/frame``: (strides, 150), the frame of each of a stride's 150
  samples, 1-based as MATLAB counts: ``frame[:, 0]`` are the heel strikes (indices + 1 into the Continuous
  arrays), ``frame[-1, -1]`` the end of the last stride.

The constant walks are written so, under the trial names of their tasks (``Gaitcycle`` gains a ``cycles`` group in
the trials walked; its loader reads fixed keys, so that is harmless). The ramps are no trial of the real file, and
their names must stay out of ``Gaitcycle`` (its loader parses every trial name there), so they use an extension
of the layout, under ``Continuous`` alone:

- ``Continuous/<subject>/ramp<k>_<from trial>_<to trial>/cycles/{left,right}/frame``: the heel strikes, as above;
- ``Continuous/<subject>/<ramp>/speed`` and ``.../incline``: (1, N), every sample's speed (m/s) and incline (deg);
  the ramp's ``description`` holds its first task.

gaitlib.data.continuous reads both. Times, frames and ramps are stored deflate-compressed, as MATLAB v7.3 may;
the joint angles are chunked by row, with their frontal and transverse rows (zeros) left unwritten.

How a walk is made (settings: the ``walks`` block of params/estimation.yaml): the right leg's stride times follow
the speed (``stride_time_s``), scaled by the subject's own cadence and varied stride to stride; the left leg's
heel strikes fall halfway through the right's strides. Each stride of each leg is the subject's curve at that
stride's speed and incline (its task at mid-stride), built by ``synth_curves.one_stride`` from the population
curve ``synth_curves.mean_curve`` (through ``synth_curves.curve_through``, the key points of all its strides'
inclines morphed at once)
with the subject's traits (those its Gaitcycle strides were drawn with) and its offset at that task (between grid
tasks, interpolated over the grid), plus fresh stride-to-stride variation; it is drawn on the 150-sample phase grid
and sampled at 100 Hz along the stride by a periodic cubic spline. Consecutive strides cross-fade over ``blend`` of a
stride each side of a heel strike, so no angle jumps there. Speed and incline ramp linearly in time from the first
heel strike to the last. Pelvis and foot are simple placeholders (a pelvic tilt oscillating twice a stride, a foot
angle once). The file is motion capture: no sensor noise (the estimation adds it, params/estimation.yaml ``imu``).
The walks draw from their own random stream, after every Gaitcycle draw, so the Gaitcycle arrays are those of a
stand-in written without walks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from scipy.interpolate import CubicSpline

from gaitlib.common.config import Study, task_key
from gaitlib.common.params_files import load_yaml
from gaitlib.common.validation import ParamsError

from .loader import N_PHASE, trial_name
from .synth_curves import FINE_PHASE, curve_through, keypoints, one_stride, subject_name

SETTINGS_FILE = "estimation.yaml"
SIDES = ("left", "right")
JOINTS_WRITTEN = ("pelvis", "hip", "knee", "ankle", "foot")
# Placeholders for the joints the study does not model (deg): mean, amplitude, cycles per stride.
PELVIS_TILT = (10.0, 2.0, 2)
FOOT_ANGLE = (-90.0, 25.0, 1)
PHASE_GRID = np.arange(N_PHASE) / (N_PHASE - 1)
COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


@dataclass(frozen=True)
class WalkSettings:
    """The ``walks`` block of params/estimation.yaml, and its ``sample_rate_hz``."""

    source: Path
    sample_rate_hz: float
    constant: int
    ramps: int
    strides: int
    stride_time_at_0_8_s: float
    stride_time_per_mps: float
    subject_stride_time_sd: float
    stride_time_sd: float
    blend: float
    margin: tuple[float, float]
    seed: int

    def stride_time_s(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """The nominal stride time at a speed: the cadence follows speed."""
        return self.stride_time_at_0_8_s + self.stride_time_per_mps * (np.asarray(speed_mps, float) - 0.8)


def load_walk_settings(study: Study) -> WalkSettings:
    """params/estimation.yaml's ``walks`` block; ParamsError naming the file and the key at fault."""
    path = Path(study.params_dir) / SETTINGS_FILE
    raw = load_yaml(path)

    def get(*keys: str) -> Any:
        value: Any = raw
        for depth, key in enumerate(keys):
            if not isinstance(value, dict) or key not in value:
                raise ParamsError(f"{path}: missing key {'.'.join(keys[:depth + 1])}")
            value = value[key]
        return value

    def number(*keys: str, low: float = 0.0, integer: bool = False, strict: bool = False) -> float:
        value = get(*keys)
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
        ok = ok and (value > low if strict else value >= low) and (not integer or float(value).is_integer())
        if not ok:
            kind = "an integer" if integer else "a number"
            raise ParamsError(f"{path}: {'.'.join(keys)} = {value!r}: expected {kind} "
                              f"{'>' if strict else '>='} {low:g}")
        return int(value) if integer else float(value)

    margin = get("walks", "margin")
    if not (isinstance(margin, list) and len(margin) == 2 and all(isinstance(m, (int, float)) for m in margin)
            and 0 <= margin[0] <= margin[1] < 1):
        raise ParamsError(f"{path}: walks.margin = {margin!r}: expected [low, high] with 0 <= low <= high < 1 "
                          "(fractions of a stride)")
    settings = WalkSettings(
        source=path, sample_rate_hz=number("sample_rate_hz", strict=True),
        constant=number("walks", "constant", integer=True), ramps=number("walks", "ramps", integer=True),
        strides=number("walks", "strides", low=1, integer=True),
        stride_time_at_0_8_s=number("walks", "stride_time_s", "at_0_8_mps", strict=True),
        stride_time_per_mps=number("walks", "stride_time_s", "per_mps", low=-np.inf),
        subject_stride_time_sd=number("walks", "subject_stride_time_sd"),
        stride_time_sd=number("walks", "stride_time_sd"), blend=number("walks", "blend"),
        margin=(float(margin[0]), float(margin[1])), seed=number("walks", "seed", integer=True))
    if settings.blend >= 0.5:
        raise ParamsError(f"{path}: walks.blend = {settings.blend!r}: expected a fraction of a stride below 0.5")
    return settings


def _write(group: h5py.Group, name: str, values: np.ndarray) -> None:
    """An array as MATLAB v7.3 writes it: transposed (column-major), class attribute set; deflate-compressed
    (times, frames and ramps are near linear, so their bytes, shuffled, compress well)."""
    dataset = group.create_dataset(name, data=np.asarray(values, dtype=float).T, **COMPRESSION)
    dataset.attrs["MATLAB_class"] = np.bytes_("double")


def _write_sagittal(group: h5py.Group, name: str, sagittal: np.ndarray) -> None:
    """A (3, N) joint-angle array whose frontal and transverse rows are zeros: chunked by row, with only the
    sagittal row's chunk written, the others read as HDF5's fill value 0 (and cost no space: the angles
    themselves, smooth doubles, hardly compress)."""
    dataset = group.create_dataset(name, shape=(3, len(sagittal)), dtype=float, chunks=(1, len(sagittal)),
                                   fillvalue=0.0)
    dataset[0] = sagittal
    dataset.attrs["MATLAB_class"] = np.bytes_("double")


class _Refs:
    """MATLAB's ``#refs#`` group: the objects a cell array's references point to (one object per distinct
    value, referenced by every cell holding it)."""

    def __init__(self, handle: h5py.File):
        self.group = handle.require_group("#refs#")
        self.known: dict[tuple[str, object], h5py.Reference] = {}

    def _new(self, data: np.ndarray, matlab_class: str) -> h5py.Dataset:
        dataset = self.group.create_dataset(f"w{len(self.group) + 1}", data=data)
        dataset.attrs["MATLAB_class"] = np.bytes_(matlab_class)
        return dataset

    def char(self, text: str) -> h5py.Reference:
        if ("char", text) not in self.known:
            dataset = self._new(np.array([[ord(c)] for c in text], dtype=np.uint16), "char")
            dataset.attrs["MATLAB_int_decode"] = np.int32(2)
            self.known[("char", text)] = dataset.ref
        return self.known[("char", text)]

    def double(self, value: float) -> h5py.Reference:
        if ("double", float(value)) not in self.known:
            self.known[("double", float(value))] = self._new(np.array([[float(value)]]), "double").ref
        return self.known[("double", float(value))]


def _write_description(trial: h5py.Group, refs: _Refs, speed_mps: float, incline_deg: float) -> None:
    """The trial's description: a cell of names (row 0) and values (row 1), speed then incline."""
    cells = np.empty((2, 2), dtype=h5py.ref_dtype)
    cells[0, 0], cells[1, 0] = refs.char("speed"), refs.double(speed_mps)
    cells[0, 1], cells[1, 1] = refs.char("incline"), refs.double(incline_deg)
    dataset = trial.create_dataset("description", data=cells, dtype=h5py.ref_dtype)
    dataset.attrs["MATLAB_class"] = np.bytes_("cell")


def _frames(strikes: np.ndarray) -> np.ndarray:
    """(strides, 150) 1-based frames of each stride's 150 samples, heel strike to heel strike, as the real file."""
    start, stop = strikes[:-1, None].astype(float), strikes[1:, None].astype(float)
    return 1.0 + start + PHASE_GRID[None, :] * (stop - start)


def _grid_values(table: np.ndarray, speeds: np.ndarray, inclines: np.ndarray, speed: np.ndarray,
                 incline: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a (speeds, inclines) table at tasks inside the grid; exact at its tasks."""
    def bracket(axis: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if len(axis) == 1:
            zero = np.zeros(len(values), dtype=int)
            return zero, zero, np.zeros(len(values))
        k = np.clip(np.searchsorted(axis, values) - 1, 0, len(axis) - 2)
        return k, k + 1, np.clip((values - axis[k]) / (axis[k + 1] - axis[k]), 0.0, 1.0)

    s0, s1, ws = bracket(speeds, np.asarray(speed, float))
    i0, i1, wi = bracket(inclines, np.asarray(incline, float))
    low = (1 - wi) * table[s0, i0] + wi * table[s0, i1]
    high = (1 - wi) * table[s1, i0] + wi * table[s1, i1]
    return (1 - ws) * low + ws * high


def _smooth_step(u: np.ndarray) -> np.ndarray:
    """0 at u = -1, 1/2 at 0, 1 at 1, flat at both ends."""
    return 0.5 + 0.5 * np.sin(0.5 * np.pi * u)


def _blended(curves: np.ndarray, strikes: np.ndarray, samples: np.ndarray, blend: float) -> np.ndarray:
    """(joints, N): the strides' curves ((joints, strides, 150) on the phase grid, each periodic) along the
    samples, each stride cross-fading into its neighbours over ``blend`` of a stride each side of its heel strikes."""
    n_joints, n_strides, _ = curves.shape
    values = curves.reshape(n_joints * n_strides, N_PHASE).copy()
    values[:, -1] = values[:, 0]  # the same instant; equal up to rounding already
    spline = CubicSpline(PHASE_GRID, values.T, bc_type="periodic")
    stride = np.clip(np.searchsorted(strikes, samples, side="right") - 1, 0, n_strides - 1)
    phase = (samples - strikes[stride]) / (strikes[stride + 1] - strikes[stride])
    at = spline(phase).reshape(len(samples), n_joints, n_strides)  # every stride's curve at each sample's phase
    rows = np.arange(len(samples))

    def of(index: np.ndarray) -> np.ndarray:
        return at[rows, :, index].T  # (joints, N)

    own = of(stride)
    if blend <= 0:
        return own
    early, late = phase < blend, phase > 1 - blend
    neighbour = np.where(early, of(np.maximum(stride - 1, 0)),
                         np.where(late, of(np.minimum(stride + 1, n_strides - 1)), own))
    weight = np.ones_like(phase)
    weight[early] = _smooth_step(phase[early] / blend)
    weight[late] = _smooth_step((1 - phase[late]) / blend)
    return weight * own + (1 - weight) * neighbour


@dataclass
class _Plan:
    """One walk's timing, in samples of the whole (virtual) walk; the recording is samples start..stop."""

    strikes: dict[str, np.ndarray]  # side -> heel strikes bracketing the recording, first <= start, last >= stop
    start: int
    stop: int
    first: tuple[float, float]      # the tasks (speed m/s, incline deg) at the first and the last heel strike
    last: tuple[float, float]
    ramp: np.ndarray                # (N,) per recorded sample: 0 up to the first heel strike, 1 from the last

    @property
    def speed_mps(self) -> np.ndarray:
        return self.first[0] + self.ramp * (self.last[0] - self.first[0])

    @property
    def incline_deg(self) -> np.ndarray:
        return self.first[1] + self.ramp * (self.last[1] - self.first[1])


def _plan(rng: np.random.Generator, settings: WalkSettings, cadence: float, first: tuple[float, float],
          last: tuple[float, float]) -> _Plan:
    """Heel strikes and tasks of a walk of ``settings.strides`` full strides from task ``first`` to ``last``."""
    n = settings.strides
    fs = settings.sample_rate_hz
    # The right leg: a partial stride before the first heel strike, n full strides, a partial one after the last.
    fraction = np.clip((np.arange(n + 2) - 0.5) / n, 0.0, 1.0)
    speed = first[0] + fraction * (last[0] - first[0])
    times = cadence * settings.stride_time_s(speed) * (1 + rng.normal(0, settings.stride_time_sd, n + 2))
    lengths = np.maximum(np.round(times * fs).astype(int), 8)
    right = np.concatenate([[0], np.cumsum(lengths)])
    margins = rng.uniform(*settings.margin, size=2)
    start = int(right[1] - np.round(margins[0] * lengths[0]))
    stop = int(right[n + 1] + np.round(margins[1] * lengths[n + 1]))
    # The left leg strikes halfway through each right stride; one more stride each end brackets the recording.
    middles = right[:-1] + lengths // 2
    left = np.concatenate([[middles[0] - lengths[0]], middles, [middles[-1] + lengths[-1]]])
    ramp = np.clip((np.arange(start, stop + 1) - right[1]) / (right[n + 1] - right[1]), 0.0, 1.0)
    return _Plan({"right": right, "left": left}, start, stop, first, last, ramp)


def _populations(joint: str, speed: np.ndarray, incline: np.ndarray, cache: dict) -> list[np.ndarray]:
    """The population-mean curves on FINE_PHASE at each stride's task (mean_curve's, with the key points of all
    the inclines morphed at once), each computed once per file: constant walks at a task share it."""
    keys = [(joint, task_key(s, i)) for s, i in zip(speed, incline)]
    new = [k for k, key in enumerate(keys) if key not in cache]
    if new:
        points = keypoints(joint, incline[new])
        for k, at in zip(new, points):
            cache.setdefault(keys[k], curve_through(joint, float(speed[k]), at, FINE_PHASE))
    return [cache[key] for key in keys]


def _walk_angles(rng: np.random.Generator, plan: _Plan, side: str, traits: dict, offsets: dict[str, np.ndarray],
                 study: Study, settings: WalkSettings, populations: dict) -> dict[str, np.ndarray]:
    """Joint -> (N,) sagittal angles of one leg along the recording."""
    strikes = plan.strikes[side]
    samples = np.arange(plan.start, plan.stop + 1)
    middles = np.clip((strikes[:-1] + strikes[1:]) // 2, plan.start, plan.stop) - plan.start
    speed, incline = plan.speed_mps[middles], plan.incline_deg[middles]
    speeds, inclines = np.asarray(study.speeds, float), np.asarray(study.inclines, float)
    curves = []
    for joint in study.joints:
        task_offset = _grid_values(offsets[joint], speeds, inclines, speed, incline)
        curves.append([one_stride(rng, population, traits[joint], offset, PHASE_GRID) for population, offset
                       in zip(_populations(joint, speed, incline, populations), task_offset)])
    angles = dict(zip(study.joints, _blended(np.array(curves), strikes, samples, settings.blend)))
    stride = np.clip(np.searchsorted(strikes, samples, side="right") - 1, 0, len(strikes) - 2)
    phase = (samples - strikes[stride]) / (strikes[stride + 1] - strikes[stride])
    for joint, (mean, amplitude, cycles) in {"pelvis": PELVIS_TILT, "foot": FOOT_ANGLE}.items():
        angles.setdefault(joint, mean + amplitude * np.cos(2 * np.pi * cycles * phase))
    return angles


def _write_walk(handle: h5py.File, refs: _Refs, subject: str, trial: str, plan: _Plan,
                angles: dict[str, dict[str, np.ndarray]], settings: WalkSettings, ramped: bool) -> None:
    group = handle.require_group("Continuous").require_group(subject).create_group(trial)
    n_samples = plan.stop - plan.start + 1
    _write(group, "time", (np.arange(n_samples) / settings.sample_rate_hz)[:, None])
    _write_description(group, refs, plan.speed_mps[0], plan.incline_deg[0])
    for side in SIDES:
        for joint in JOINTS_WRITTEN:
            _write_sagittal(group, f"kinematics/jointangles/{side}/{joint}", angles[side][joint])
    # Heel strikes: the real file's under Gaitcycle; the ramps' in the stand-in's extension, beside the walk.
    cycles = group if ramped else handle[f"Gaitcycle/{subject}/{trial}"]
    for side in SIDES:
        strikes = plan.strikes[side]
        inside = strikes[(strikes >= plan.start) & (strikes <= plan.stop)] - plan.start
        _write(cycles, f"cycles/{side}/frame", _frames(inside).T)
    if ramped:
        _write(group, "speed", plan.speed_mps[:, None])
        _write(group, "incline", plan.incline_deg[:, None])


def _offset_tables(task_offsets: dict, subject: str, study: Study) -> dict[str, dict[str, np.ndarray]]:
    """side -> joint -> (speeds, inclines) the subject's offset at each grid task (drawn with its strides)."""
    return {side: {joint: np.array([[task_offsets[(subject, float(s), float(i), side, joint)]
                                     for i in study.inclines] for s in study.speeds])
                   for joint in study.joints} for side in SIDES}


def walk_tasks(study: Study, settings: WalkSettings, seed: int) -> dict[str, dict[str, list]]:
    """subject -> {"constant": [task, ...], "ramps": [(from, to), ...]}: distinct grid tasks per subject for its
    constant walks (all of them on a grid of fewer tasks than ``walks.constant``), dealt from one shuffled grid in
    turn so that every task is walked by some subject (when there are at least as many constant walks as tasks);
    two distinct tasks per ramp."""
    tasks = [task_key(s, i) for s in study.speeds for i in study.inclines]
    rng = np.random.default_rng([seed, settings.seed])
    order = rng.permutation(len(tasks))
    constant = min(settings.constant, len(tasks))
    plans = {}
    for k in range(int(study.synthetic["n_subjects"])):
        dealt = [tasks[order[(k * constant + j) % len(tasks)]] for j in range(constant)]
        ramps = [tuple(tasks[t] for t in rng.choice(len(tasks), 2, replace=False)) for _ in range(settings.ramps)]
        plans[subject_name(k + 1)] = {"constant": dealt, "ramps": ramps}
    return plans


def ramp_name(number: int, first: tuple[float, float], last: tuple[float, float]) -> str:
    """'ramp1_s0x8d10_s1x2i5': no trial name of the real file (those start with 's')."""
    return f"ramp{number}_{trial_name(*first)}_{trial_name(*last)}"


def write_walks(handle: h5py.File, study: Study, settings: WalkSettings, traits: dict[str, dict],
                task_offsets: dict[tuple[str, float, float, str, str], float], seed: int) -> None:
    """Write every subject's walks into ``handle`` (a stand-in whose Gaitcycle group is written).

    ``traits``: subject -> side -> joint -> its traits (``synth_curves.draw_subject_traits``); ``task_offsets``:
    (subject, speed, incline, side, joint) -> its offset at that task, both as its Gaitcycle strides drew them."""
    refs = _Refs(handle)
    handle.require_group("Continuous")
    populations: dict = {}  # (joint, task) -> the population-mean curve, shared by the walks at that task
    for number, (subject, plan) in enumerate(walk_tasks(study, settings, seed).items(), start=1):
        rng = np.random.default_rng([seed, settings.seed, number])
        cadence = 1 + rng.normal(0, settings.subject_stride_time_sd)
        offsets = _offset_tables(task_offsets, subject, study)
        walks = [(trial_name(*task), task, task, False) for task in plan["constant"]]
        walks += [(ramp_name(k, *ends), *ends, True) for k, ends in enumerate(plan["ramps"], start=1)]
        for trial, first, last, ramped in walks:
            timing = _plan(rng, settings, cadence, first, last)
            angles = {side: _walk_angles(rng, timing, side, traits[subject][side], offsets[side], study, settings,
                                         populations) for side in SIDES}
            _write_walk(handle, refs, subject, trial, timing, angles, settings, ramped)
