"""A NumPy-only gait controller: evaluate an exported gait model without TensorFlow or Keras.

This file imports only NumPy and the standard library, so a robot controller can vendor it
as it is. ``gaitlib.models.export`` writes the ``.npz`` files it reads (one file per model: weights,
trained and normalisation ranges, joint names, architecture)::

    from gaitlib.deploy import controller
    gait = controller.load("outputs/runs/case1/lstm_gru-proposed/seed1/controller.npz")
    gait(0.5, 0.0, 1.0)                        # (3,): hip, knee, ankle in degrees
    gait(np.linspace(0, 1, 150), 2.5, 1.1)     # (150, 3)
    gait(0.5, 0.0, 1.3)                        # ValueError: speed_mps ... outside the trained range
    gait(0.5, 0.0, 1.3, clamp=True)            # clamps speed to the trained range (1.2 m/s)
    gait(0.5, 0.0, 1.3, extrapolate=True)      # evaluated: inside the normalisation range
    gait.velocity(0.5, 0.0, 1.0)               # (3,): joint velocities in deg/s at 1 stride/s

Inputs: phase in [0, 1], incline in degrees, speed in m/s, scalars or arrays that broadcast.
A model trained with the periodic phase encoding (the file's ``phase_encoding``) is fed
sin 2 pi phase and cos 2 pi phase in place of phase; the call is the same.
A file holds two ranges per input, kept apart:

* the **trained range**: what the training tasks cover (the smallest and largest speed and
  incline of the case's training tasks; for both study cases the data's grid: 0.8-1.2 m/s and
  -10 to +10 deg on the Embry grid).
  By default a query outside it raises ``ValueError`` naming the input and the trained range;
  ``clamp=True`` clamps it to the trained range instead.
* the **normalisation range**: the fixed affine map of the inputs to [0, 1] the model was fed
  (``params/study.yaml`` ``normalisation``: -10 to +10 deg, 0.6-1.4 m/s). ``extrapolate=True``
  asks for answers outside the trained range explicitly: anything inside the normalisation
  range is evaluated, beyond it raises naming the normalisation range (or, with
  ``clamp=True``, is clamped to it). The model has never seen data there: use with care.

Phase is always [0, 1] (one gait cycle). NaN always raises (there is nothing sensible to clamp
it to). Files written before the trained range was recorded (version 1) still load: their
trained range is taken to be the normalisation range, and ``repr`` says so.

The recurrent models see one time step from a zero state, as they were trained, so each LSTM
layer is ``h = o * act(i * act(x Kc + bc))`` with ``i, o = sigmoid(x K + b)`` (Keras gate order
i, f, c, o; the forget gate and the recurrent kernel multiply the zero state and drop out),
and each GRU layer (Keras 3, ``reset_after=True``, gate order z, r, h, input and recurrent
bias) is ``h = (1 - z) * act(x Kh + bh + r * rbh)`` with ``z, r = sigmoid(x K + b + rb)``.
A bidirectional layer is the same computation with the backward weights, concatenated after
the forward output; here both directions share one matrix product.

Speed (one query is what a controller asks for): each layer is one matrix product of
``[x, 1]`` (bias as the kernel's last row) into a preallocated buffer plus a few in-place
operations; sigmoid(z) = (1 + tanh(z / 2)) / 2 with the exact power-of-two rescalings folded
into the weights at load time. Evaluation is in float32 by default (as trained; float64 on
request), the baselines always in float64.

The paper's three baselines export to the same format (``gaitlib.baselines.export``), so every run
folder of the study, learned or baseline, holds a ``controller.npz`` called the same way: ``kind``
``basis`` (Embry et al.'s basis model) or ``task_curves`` (the FSM and the interpolation baseline: the
training tasks' mean strides and the rule between them).
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import zipfile
import zlib
from pathlib import Path

import numpy as np

from . import personal as _personal

FORMAT = "gaitlib-controller"
VERSION = 2  # 2: trained and normalisation ranges kept apart (1: one "ranges", the normalisation)
INPUT_NAMES = ("phase", "incline_deg", "speed_mps")
PHASE_ENCODINGS = ("linear", "periodic")  # periodic: the model sees sin 2 pi phase, cos 2 pi phase
VELOCITY_STEP = 1e-5                      # cycles: the central difference's half step in velocity()
_TWO_PI = 2.0 * math.pi


def encode_phase(x):
    """(..., 3) normalised (phase, incline, speed) -> (..., 4) (sin 2 pi phase, cos 2 pi phase, incline, speed)."""
    angle = _TWO_PI * x[..., :1]
    return np.concatenate([np.sin(angle), np.cos(angle), x[..., 1:]], axis=-1)


def _sigmoid(z, out=None):
    """Logistic function via tanh: no overflow for any z, same values as 1 / (1 + exp(-z))."""
    out = np.multiply(z, 0.5, out=out)
    np.tanh(out, out=out)
    out *= 0.5
    out += 0.5
    return out


def _relu(z, out=None):
    return np.maximum(z, 0.0, out=out)


def _tanh(z, out=None):
    return np.tanh(z, out=out)


def _linear(z, out=None):
    if out is None:
        return z
    out[...] = z
    return out


ACTIVATIONS = {"relu": _relu, "sigmoid": _sigmoid, "tanh": _tanh, "linear": _linear}


def _activation(name: str):
    if name not in ACTIVATIONS:
        raise ValueError(f"activation {name!r} is not supported by the controller "
                         f"(supported: {', '.join(ACTIVATIONS)})")
    return ACTIVATIONS[name]


class _Dense:
    def __init__(self, kernel, bias, activation):
        self.kernel, self.bias = np.ascontiguousarray(kernel), bias
        self.linear = activation == "linear"
        self.act = _activation(activation)
        self.units = kernel.shape[1]

    def __call__(self, x):
        z = x @ self.kernel
        z += self.bias
        return z if self.linear else self.act(z, out=z)


class _LSTM:
    """Columns [i | o | c], each block forward units then backward units (if bidirectional)."""

    def __init__(self, directions, activation, recurrent_activation):
        kernels, biases = [], []
        for gate in (0, 3, 2):  # Keras order i, f, c, o: take i, o, c
            for d in directions:
                u = d["kernel"].shape[1] // 4
                kernels.append(d["kernel"][:, gate * u:(gate + 1) * u])
                biases.append(d["bias"][gate * u:(gate + 1) * u])
        self.kernel = np.ascontiguousarray(np.concatenate(kernels, axis=1))
        self.bias = np.concatenate(biases)
        self.units = self.kernel.shape[1] // 3
        self.act, self.ract = _activation(activation), _activation(recurrent_activation)
        # relu(c) = c when c = i * relu(.) >= 0 (i = sigmoid >= 0): one operation fewer, same values
        self.skip_output_act = activation == "relu" and recurrent_activation == "sigmoid"

    def __call__(self, x):
        u = self.units
        z = x @ self.kernel
        z += self.bias
        gates = self.ract(z[:, :2 * u], out=z[:, :2 * u])  # i, o
        c = self.act(z[:, 2 * u:], out=z[:, 2 * u:])
        c *= gates[:, :u]                                   # c = i * act(x Kc + bc) (c0 = 0)
        h = c if self.skip_output_act else self.act(c, out=c)
        h *= gates[:, u:]                                   # h = o * act(c)
        return h


class _GRU:
    """Columns [z | r | h], each block forward then backward units; recurrent bias folded in."""

    def __init__(self, directions, activation, recurrent_activation, reset_after):
        kernels, biases, rec_h = [], [], []
        for gate in (0, 1, 2):
            for d in directions:
                u = d["kernel"].shape[1] // 3
                cols = slice(gate * u, (gate + 1) * u)
                kernels.append(d["kernel"][:, cols])
                bias = np.asarray(d["bias"])
                if reset_after:  # (2, 3u): input bias, recurrent bias
                    b = bias[0, cols] + (bias[1, cols] if gate < 2 else 0.0)
                    if gate == 2:
                        rec_h.append(bias[1, cols])
                else:
                    b = bias[cols]
                    if gate == 2:
                        rec_h.append(np.zeros(u))  # h0 = 0: r * h0 contributes nothing
                biases.append(b)
        self.kernel = np.ascontiguousarray(np.concatenate(kernels, axis=1))
        self.bias = np.concatenate(biases)
        self.rec_h = np.concatenate(rec_h)
        self.units = self.kernel.shape[1] // 3
        self.act, self.ract = _activation(activation), _activation(recurrent_activation)

    def __call__(self, x):
        u = self.units
        z = x @ self.kernel
        z += self.bias
        gates = self.ract(z[:, :2 * u], out=z[:, :2 * u])  # z, r
        hh = z[:, 2 * u:]
        r = gates[:, u:]
        r *= self.rec_h
        hh += r
        hh = self.act(hh, out=hh)                           # act(x Kh + bh + r * rbh)
        update = gates[:, :u]
        np.subtract(1.0, update, out=update)
        hh *= update                                        # (1 - z) * hh (+ z * h0, h0 = 0)
        return hh


def _build_layer(spec, arrays, dtype):
    kind = spec["type"]
    directions = [{name: arrays[key].astype(dtype) for name, key in d.items()}
                  for d in spec["directions"]] if "directions" in spec else None
    if kind == "dense":
        return _Dense(arrays[spec["kernel"]].astype(dtype), arrays[spec["bias"]].astype(dtype),
                      spec["activation"])
    if kind == "lstm":
        return _LSTM(directions, spec["activation"], spec["recurrent_activation"])
    if kind == "gru":
        return _GRU(directions, spec["activation"], spec["recurrent_activation"], spec["reset_after"])
    raise ValueError(f"layer type {kind!r} is not supported by the controller")


class _Stage:
    """One layer of the fast engine: ``matmul([x, 1], K)`` then a few in-place operations.

    Exact rescalings by powers of two are folded into the weights at load time: the logistic
    gates are computed as ``sigmoid(z) = (1 + tanh(z / 2)) / 2`` with the halving in the
    kernel, and a layer's output is stored scaled by ``carry`` (4 for LSTM, 2 for GRU), which
    the next layer's kernel rows undo. The bias is the kernel's last row (input column of ones).
    """

    def __init__(self, kind, kernel, bias, units, activation="relu", rec_h=None):
        self.kind, self.units, self.activation = kind, units, activation
        self.kernel = np.ascontiguousarray(np.vstack([kernel, bias[None, :]]))
        self.rec_h = rec_h
        self.carry = {"dense": 1.0, "lstm": 4.0, "gru": 2.0}[kind]

    def scale_inputs(self, factor):
        self.kernel[:-1] *= factor

    def __call__(self, x, z, dest):
        np.matmul(x, self.kernel, out=z)
        u = self.units
        if self.kind == "dense":
            if self.activation == "relu":
                np.maximum(z, 0.0, out=dest)
            elif self.activation == "linear":
                if dest is not z:
                    np.copyto(dest, z)
            elif dest is not z:
                np.copyto(dest, ACTIVATIONS[self.activation](z, out=z))
            else:
                ACTIVATIONS[self.activation](z, out=z)
        elif self.kind == "lstm":
            g = z[:, :2 * u]
            np.tanh(g, out=g)
            g += 1.0                               # 2 i, 2 o
            c = z[:, 2 * u:]
            np.maximum(c, 0.0, out=c)
            c *= g[:, :u]                          # 2 c = 2 i relu(x Kc + bc)
            np.multiply(c, g[:, u:], out=dest)     # 4 h = 2 o * 2 c  (relu(c) = c as c >= 0)
        else:
            g = z[:, :2 * u]
            np.tanh(g, out=g)                      # tanh(a_z / 2), tanh(a_r / 2)
            t_r = g[:, u:]
            t_r *= self.rec_h                      # (r - 1/2) rbh
            hh = z[:, 2 * u:]
            hh += t_r                              # a_h + r rbh (the rbh / 2 is in the bias)
            np.maximum(hh, 0.0, out=hh)
            t_z = g[:, :u]
            np.subtract(1.0, t_z, out=t_z)         # 2 (1 - z)
            np.multiply(hh, t_z, out=dest)         # 2 h


def _fast_stages(layers_spec, arrays, dtype, weight):
    """The fast engine's stages of one member, or None if a layer needs the generic path."""
    stages = []
    for spec in layers_spec:
        kind = spec["type"]
        if kind == "dense":
            if spec["activation"] not in ACTIVATIONS:
                return None
            stages.append(_Stage("dense", arrays[spec["kernel"]].astype(np.float64),
                                 arrays[spec["bias"]].astype(np.float64), spec["units"], spec["activation"]))
            continue
        if kind not in ("lstm", "gru") or spec["activation"] != "relu" or spec["recurrent_activation"] != "sigmoid":
            return None
        kernels, biases, rec_h = [], [], []
        n_gates = 4 if kind == "lstm" else 3
        order = (0, 3, 2) if kind == "lstm" else (0, 1, 2)  # LSTM: i, o, c of i, f, c, o
        for position, gate in enumerate(order):
            for d in spec["directions"]:
                kernel = arrays[d["kernel"]].astype(np.float64)
                bias = np.asarray(arrays[d["bias"]], np.float64)
                u = kernel.shape[1] // n_gates
                cols = slice(gate * u, (gate + 1) * u)
                if kind == "lstm":
                    b = bias[cols]
                elif spec.get("reset_after", True) and bias.ndim == 2:
                    b = bias[0, cols] + (bias[1, cols] if gate < 2 else 0.5 * bias[1, cols])
                    if gate == 2:
                        rec_h.append(0.5 * bias[1, cols])
                else:
                    b = bias[cols]
                    if gate == 2:
                        rec_h.append(np.zeros(u))
                half = 0.5 if position < 2 else 1.0   # logistic gates get z / 2
                kernels.append(kernel[:, cols] * half)
                biases.append(b * half)
        units = kernels[0].shape[1] * len(spec["directions"])
        stages.append(_Stage(kind, np.concatenate(kernels, axis=1), np.concatenate(biases), units,
                             rec_h=np.concatenate(rec_h) if rec_h else None))
    for previous, stage in itertools.pairwise(stages):
        stage.scale_inputs(1.0 / previous.carry)
    last = stages[-1]
    if last.kind != "dense" or last.activation != "linear":
        return None
    last.kernel *= weight  # the ensemble mean's 1 / n_members (exact for 1/2)
    for stage in stages:
        stage.kernel = stage.kernel.astype(dtype)
        if stage.rec_h is not None:
            stage.rec_h = stage.rec_h.astype(dtype)
    return stages


class _Engine:
    """Preallocated buffers per batch size; evaluates all members into one output buffer."""

    def __init__(self, members, dtype, n_out, n_in=3):
        self.members, self.dtype, self.n_out, self.n_in = members, dtype, n_out, n_in
        self.buffers = {}

    def buffers_for(self, n):
        buffers = self.buffers.get(n)
        if buffers is None:
            if len(self.buffers) >= 8:
                self.buffers.clear()
            x = np.ones((n, self.n_in + 1), self.dtype)  # inputs, then the bias column of ones
            plans = []
            for stages in self.members:
                plan, inp = [], x
                for k, stage in enumerate(stages):
                    z = np.empty((n, stage.kernel.shape[1]), self.dtype)
                    if k == len(stages) - 1:
                        dest = z                     # linear output: the matmul result itself
                    else:
                        nxt = np.ones((n, stage.units + 1), self.dtype)
                        dest = nxt[:, :stage.units]
                    plan.append((stage, inp, z, dest))
                    inp = nxt if k < len(stages) - 1 else None
                plans.append(plan)
            total = plans[0][-1][3] if len(plans) == 1 else np.empty((n, self.n_out), self.dtype)
            buffers = self.buffers[n] = (x, plans, total)
        return buffers

    def run(self, buffers):
        _, plans, total = buffers
        for m, plan in enumerate(plans):
            for stage, inp, z, dest in plan:
                stage(inp, z, dest)
            if len(plans) > 1:
                if m == 0:
                    np.copyto(total, plan[-1][3])
                else:
                    total += plan[-1][3]
        return total


class _Basis:
    """Embry et al.'s basis model: Fourier(phase) x Bernstein(speed) x Bernstein(incline) @ coef."""

    def __init__(self, spec, arrays):
        self.order = int(spec["fourier_order"])
        self.speed_degree, self.incline_degree = int(spec["speed_degree"]), int(spec["incline_degree"])
        self.coef = arrays[spec["coef"]].astype(np.float64)
        self.k = 2 * np.pi * np.arange(1, self.order + 1)
        self.speed_binom = np.array([math.comb(self.speed_degree, k) for k in range(self.speed_degree + 1)], float)
        self.incline_binom = np.array([math.comb(self.incline_degree, k)
                                       for k in range(self.incline_degree + 1)], float)

    @staticmethod
    def _bernstein(x, degree, binom):
        k = np.arange(degree + 1)
        return binom * x[:, None] ** k * (1 - x[:, None]) ** (degree - k)

    def __call__(self, x):
        phase, incline, speed = x[:, 0], x[:, 1], x[:, 2]
        angle = phase[:, None] * self.k
        fourier = np.empty((len(x), 2 * self.order + 1))
        fourier[:, 0] = 1.0
        fourier[:, 1::2] = np.cos(angle)
        fourier[:, 2::2] = np.sin(angle)
        b_speed = self._bernstein(speed, self.speed_degree, self.speed_binom)
        b_incline = self._bernstein(incline, self.incline_degree, self.incline_binom)
        rows = fourier[:, :, None, None] * b_speed[:, None, :, None] * b_incline[:, None, None, :]
        return rows.reshape(len(x), -1) @ self.coef


class TaskCurves:
    """The FSM and interpolation baselines: one stride per training task, a rule between tasks, then linear
    interpolation in phase (periodic: phase wraps into [0, 1) outside the cycle).

    ``rule``: ``nearest`` (the FSM: the nearest training task in normalised (speed, incline), ties to the lower
    speed, then the lower incline) or ``linear`` (interpolation: barycentric on the stored Delaunay triangles of
    the training tasks, the nearest task outside them). The one implementation of both rules:
    ``gaitlib.baselines`` evaluates its fitted FSM and interpolation through it too.
    """

    INSIDE_TOL = 100 * np.finfo(float).eps  # how far outside a triangle a point may be and still be inside it

    def __init__(self, spec, arrays):
        self.rule = spec["rule"]
        if self.rule not in ("nearest", "linear"):
            raise ValueError(f"task_curves rule {self.rule!r}: expected 'nearest' or 'linear'")
        self.curves = np.asarray(arrays[spec["curves"]], dtype=np.float64)    # (T, P, J) degrees
        self.points = np.asarray(arrays[spec["points"]], dtype=np.float64)    # (T, 2) normalised speed, incline
        tasks = np.asarray(arrays[spec["tasks"]], dtype=np.float64)           # (T, 2) speed m/s, incline deg
        self.tie_order = np.lexsort((tasks[:, 1], tasks[:, 0]))              # lower speed, then incline, first
        self.simplices = np.asarray(arrays[spec["simplices"]], dtype=np.int64) if self.rule == "linear" else None
        self.transform = np.asarray(arrays[spec["transform"]], dtype=np.float64) if self.rule == "linear" else None

    def nearest(self, points):
        """(U,) index of the nearest training task to each of (U, 2) normalised (speed, incline) points."""
        distance = np.round(np.linalg.norm(points[:, None, :] - self.points[None, :, :], axis=-1), 9)
        return self.tie_order[np.argmin(distance[:, self.tie_order], axis=1)]  # argmin: the first of ties

    def task_curves(self, points):
        """(U, P, J) strides at (U, 2) normalised (speed, incline) points."""
        nearest = self.curves[self.nearest(points)]
        if self.rule == "nearest" or not len(self.simplices):
            return nearest
        offset = points[:, None, :] - self.transform[None, :, 2, :]                   # (U, K, 2)
        first_two = np.einsum("kij,ukj->uki", self.transform[:, :2, :], offset)       # (U, K, 2)
        weights = np.concatenate([first_two, 1.0 - first_two.sum(axis=-1, keepdims=True)], axis=-1)
        inside = (weights >= -self.INSIDE_TOL).all(axis=-1) & (weights <= 1 + self.INSIDE_TOL).all(axis=-1)
        found = inside.any(axis=1)
        simplex = np.argmax(inside, axis=1)
        rows = np.flatnonzero(found)
        vertices = self.simplices[simplex[rows]]                                       # (R, 3)
        w = weights[rows, simplex[rows]]                                               # (R, 3)
        out = nearest.copy()
        out[rows] = np.einsum("rv,rvpj->rpj", w, self.curves[vertices])
        return out

    def __call__(self, x):
        phase = np.asarray(x[:, 0], dtype=np.float64)
        tasks, inverse = np.unique(np.asarray(x[:, [2, 1]], dtype=np.float64), axis=0, return_inverse=True)
        curves = self.task_curves(tasks)
        phase = np.where((phase >= 0) & (phase <= 1), phase, np.mod(phase, 1.0))
        n_phase = curves.shape[1]
        position = phase * (n_phase - 1)
        snapped = np.rint(position)  # on-grid phases give the samples themselves, bit for bit
        position = np.where(np.abs(position - snapped) < 1e-9, snapped, position)
        left = np.clip(np.floor(position).astype(int), 0, n_phase - 2)
        frac = (position - left)[:, None]
        task = inverse.ravel()
        return (1 - frac) * curves[task, left] + frac * curves[task, left + 1]


_UNITS = {"phase": "", "incline_deg": " deg", "speed_mps": " m/s"}
_SPEC_KEYS = ("phase", "incline", "speed")  # the spec's names of the inputs, in INPUT_NAMES order


def _range_dict(ranges: dict) -> dict[str, tuple[float, float]]:
    return {name: (float(ranges[key][0]), float(ranges[key][1])) for name, key in zip(INPUT_NAMES, _SPEC_KEYS)}


def _interval(lo: float, hi: float, unit: str) -> str:
    return f"[{lo:g}, {hi:g}]{unit}"


class Controller:
    """``controller(phase, incline_deg, speed_mps)`` -> joint angles (..., 3) in degrees.

    ``trained_ranges`` (what the training tasks cover: queries are checked against it) and
    ``normalisation_ranges`` (the inputs' map to [0, 1]; the limit of ``extrapolate=True``)
    are dicts ``{input name: (low, high)}``; ``trained_range_known`` is False for files that
    predate the trained range (it is then the normalisation range).
    """

    def __init__(self, spec: dict, arrays, clamp: bool = False, source: str = "", dtype=np.float32,
                 fast: bool = True, extrapolate: bool = False):
        if spec.get("format") == FORMAT and isinstance(spec.get("version"), int) and spec["version"] > VERSION:
            raise ValueError(f"{source}: a {FORMAT} file of format version {spec['version']}, newer than this "
                             f"gaitlib reads (version <= {VERSION}); update gaitlib to read it")
        if spec.get("format") != FORMAT or int(spec.get("version", 0)) > VERSION:
            raise ValueError(f"{source}: not a {FORMAT} file of version <= {VERSION} "
                             f"(format {spec.get('format')!r}, version {spec.get('version')!r})")
        self.spec, self.clamp, self.extrapolate, self.source = spec, bool(clamp), bool(extrapolate), source
        # the baselines are evaluated in float64 always, as they were fitted
        self.dtype = np.dtype(np.float64 if spec.get("kind") in ("basis", "task_curves") else dtype)
        self.name, self.kind = spec["model"], spec["kind"]
        self.joints = tuple(spec["joints"])
        self.phase_encoding = spec.get("phase_encoding", "linear")
        if self.phase_encoding not in PHASE_ENCODINGS:
            raise ValueError(f"{source}: phase_encoding {self.phase_encoding!r} is not one of {PHASE_ENCODINGS}")
        self._periodic = self.phase_encoding == "periodic"
        self._spec_arrays, self._fast, self._twin = arrays, fast, None
        # version 1 files had one "ranges" entry: the normalisation range, also used as the check
        self.normalisation_ranges = _range_dict(spec.get("normalisation_ranges") or spec["ranges"])
        self.trained_range_known = spec.get("trained_ranges") is not None
        self.trained_ranges = (_range_dict(spec["trained_ranges"]) if self.trained_range_known
                               else dict(self.normalisation_ranges))
        self.train_tasks = tuple(tuple(map(float, t)) for t in spec.get("train_tasks") or ())
        self._i_lo, self._i_hi = self.normalisation_ranges["incline_deg"]
        self._s_lo, self._s_hi = self.normalisation_ranges["speed_mps"]
        self._i_scale = 1.0 / (self._i_hi - self._i_lo)
        self._s_scale = 1.0 / (self._s_hi - self._s_lo)
        # the bounds checked, by extrapolate flag: (phase, incline, speed) x (lo, hi), and what they are called
        phase = (0.0, 1.0)
        self._bounds = {
            False: (phase, self.trained_ranges["incline_deg"], self.trained_ranges["speed_mps"]),
            True: (phase, self.normalisation_ranges["incline_deg"], self.normalisation_ranges["speed_mps"]),
        }
        if self.kind == "basis":
            self.members = [[_Basis(spec["basis"], arrays)]]
        elif self.kind == "task_curves":
            self.members = [[TaskCurves(spec["task_curves"], arrays)]]
        elif self.kind == "keras":
            self.members = [[_build_layer(layer, arrays, self.dtype) for layer in member["layers"]]
                            for member in spec["members"]]
        else:
            raise ValueError(f"{source}: unknown model kind {self.kind!r}")
        self._weight = 1.0 / len(self.members)
        self._set_personal(spec, arrays)
        self.engine = None
        if self.kind == "keras" and fast:
            stages = [_fast_stages(member["layers"], arrays, self.dtype, self._weight) for member in spec["members"]]
            if all(s is not None for s in stages):
                self.engine = _Engine(stages, self.dtype, len(self.joints), 4 if self._periodic else 3)
                self._one = self.engine.buffers_for(1)

    def _set_personal(self, spec: dict, arrays) -> None:
        self.personal = spec.get("personal_for")  # set on a personalized controller: how it was made
        self._correction, self._grid_population = None, None
        if self.personal is not None:
            grid = _personal.TaskGrid(self._normalised_tasks(arrays["personal_tasks"]))
            self._correction = _personal.Correction(grid, arrays["personal_correction"])

    def _personalized_copy(self, spec: dict, arrays: dict, source: str) -> "Controller":
        """This controller with a personal correction: its layers shared (their weights are only read), its
        own buffers, so that personalizing never rebuilds the model."""
        clone = copy.copy(self)
        clone.spec, clone._spec_arrays, clone.source, clone._twin = spec, arrays, source, None
        clone._set_personal(spec, arrays)
        if self.engine is not None:
            clone.engine = _Engine(self.engine.members, self.engine.dtype, self.engine.n_out, self.engine.n_in)
            clone._one = clone.engine.buffers_for(1)
        return clone

    @property
    def ranges(self) -> dict[str, tuple[float, float]]:
        """The ranges queries are checked against by default: the trained ranges."""
        return self.trained_ranges

    def __repr__(self) -> str:
        t, n = self.trained_ranges, self.normalisation_ranges
        trained = (f"trained range: incline {t['incline_deg']} deg, speed {t['speed_mps']} m/s"
                   if self.trained_range_known else
                   "trained range unknown (not recorded in this file): taken as the normalisation range")
        return (f"Controller({self.name!r}, joints={self.joints}, {trained}; normalisation range: incline "
                f"{n['incline_deg']} deg, speed {n['speed_mps']} m/s; clamp={self.clamp}, "
                f"extrapolate={self.extrapolate})")

    # -- evaluation

    def predict_normalised(self, x) -> np.ndarray:
        """Angles (N, 3) for (N, 3) already normalised inputs (phase, incline, speed in [0, 1]); unchecked."""
        x = np.asarray(x, dtype=self.dtype).reshape(-1, 3)
        if self._correction is not None:  # a personalized controller: the population's angles plus the person's
            return self._population(x) + self._correction(x[:, 0], x[:, 2], x[:, 1]).astype(self.dtype)
        return self._population(x)

    def _population(self, x) -> np.ndarray:
        if self._periodic:
            x = encode_phase(x)
        if self.engine is not None:
            buffers = self.engine.buffers_for(len(x))
            buffers[0][:, :-1] = x
            return self.engine.run(buffers).copy()
        out = None
        for layers in self.members:
            h = x
            for layer in layers:
                h = layer(h)
            out = h if out is None else out + h
        if len(self.members) > 1:
            out = out * self._weight
        return out

    def _reject(self, name, value, lo, hi, extrapolate):
        where = self.source or "controller"
        unit = _UNITS[name]
        if name == "phase":
            raise ValueError(f"{where}: phase = {value!r} is outside {_interval(lo, hi, unit)} (one gait cycle); "
                             "pass clamp=True to clamp it")
        if extrapolate:
            raise ValueError(f"{where}: {name} = {value!r} is outside the normalisation range "
                             f"{_interval(lo, hi, unit)}, the limit of extrapolate=True; pass clamp=True to "
                             "clamp it to that range")
        note = "" if self.trained_range_known else (" (not recorded in this file, which predates it: taken as "
                                                    "the normalisation range)")
        n_lo, n_hi = self.normalisation_ranges[name]
        raise ValueError(f"{where}: {name} = {value!r} is outside the trained range {_interval(lo, hi, unit)}"
                         f"{note}; pass clamp=True to clamp it to the trained range, or extrapolate=True to "
                         f"evaluate the model up to the normalisation range {_interval(n_lo, n_hi, unit)}")

    def _scalar(self, value, name, bounds, clamp, extrapolate):
        if math.isnan(value):
            raise ValueError(f"{self.source or 'controller'}: {name} is NaN")
        lo, hi = bounds
        if value < lo or value > hi:
            if not clamp:
                self._reject(name, value, lo, hi, extrapolate)
            value = lo if value < lo else hi
        return value

    def _array(self, value, name, bounds, clamp, extrapolate):
        if np.isnan(value).any():
            raise ValueError(f"{self.source or 'controller'}: {name} contains NaN "
                             f"(at flat index {int(np.flatnonzero(np.isnan(value))[0])})")
        lo, hi = bounds
        if value.size and (value.min() < lo or value.max() > hi):
            if not clamp:
                bad = value[(value < lo) | (value > hi)].ravel()[0]
                self._reject(name, float(bad), lo, hi, extrapolate)
            value = np.clip(value, lo, hi)
        return value

    def __call__(self, phase, incline_deg, speed_mps, clamp: bool | None = None,
                 extrapolate: bool | None = None) -> np.ndarray:
        """Angles in degrees. ``clamp`` / ``extrapolate``: None takes the evaluator's own setting."""
        clamp = self.clamp if clamp is None else clamp
        extrapolate = self.extrapolate if extrapolate is None else bool(extrapolate)
        b_phase, b_incline, b_speed = self._bounds[extrapolate]
        if type(phase) in (float, int) and type(incline_deg) in (float, int) and type(speed_mps) in (float, int):
            p = self._scalar(float(phase), "phase", b_phase, clamp, extrapolate)
            i = self._scalar(float(incline_deg), "incline_deg", b_incline, clamp, extrapolate)
            s = self._scalar(float(speed_mps), "speed_mps", b_speed, clamp, extrapolate)
            i, s = (i - self._i_lo) * self._i_scale, (s - self._s_lo) * self._s_scale
            if self.engine is not None:
                x = self._one[0]
                if self._periodic:
                    angle = _TWO_PI * p
                    x[0, 0], x[0, 1], x[0, 2], x[0, 3] = math.sin(angle), math.cos(angle), i, s
                else:
                    x[0, 0], x[0, 1], x[0, 2] = p, i, s
                angles = self.engine.run(self._one)[0].copy()
                if self._correction is not None:
                    angles += self._correction.scalar(p, s, i)
                return angles
            return self.predict_normalised(np.array([[p, i, s]]))[0]
        x = self._normalised_inputs(phase, incline_deg, speed_mps, clamp, extrapolate, self.dtype)
        return self.predict_normalised(x.reshape(-1, 3)).reshape(x.shape[:-1] + (len(self.joints),))

    def _normalised_inputs(self, phase, incline_deg, speed_mps, clamp, extrapolate, dtype) -> np.ndarray:
        """(..., 3) checked (or clamped) inputs mapped to [0, 1]: phase, incline, speed."""
        b_phase, b_incline, b_speed = self._bounds[extrapolate]
        p, i, s = np.broadcast_arrays(np.asarray(phase, np.float64), np.asarray(incline_deg, np.float64),
                                      np.asarray(speed_mps, np.float64))
        p = self._array(p, "phase", b_phase, clamp, extrapolate)
        i = self._array(i, "incline_deg", b_incline, clamp, extrapolate)
        s = self._array(s, "speed_mps", b_speed, clamp, extrapolate)
        x = np.empty(p.shape + (3,), dtype)
        x[..., 0] = p
        x[..., 1] = (i - self._i_lo) * self._i_scale
        x[..., 2] = (s - self._s_lo) * self._s_scale
        return x

    def velocity(self, phase, incline_deg, speed_mps, phase_rate=1.0, clamp: bool | None = None,
                 extrapolate: bool | None = None, step: float = VELOCITY_STEP) -> np.ndarray:
        """Joint angular velocities (..., 3) in deg/s while walking at ``phase_rate`` strides per second.

        d angle / d phase by a central difference of the exact forward pass in float64 (``step`` in
        cycles), times ``phase_rate``; speed and incline are held fixed. The inputs are checked or
        clamped exactly as in ``__call__``; the two evaluation points may lie up to ``step`` past
        phase 0 or 1: a periodic model wraps there, a linear one is evaluated just beyond its cycle.
        """
        clamp = self.clamp if clamp is None else clamp
        extrapolate = self.extrapolate if extrapolate is None else bool(extrapolate)
        x = self._normalised_inputs(phase, incline_deg, speed_mps, clamp, extrapolate, np.float64)
        shape = x.shape[:-1]
        rate = np.asarray(phase_rate, np.float64)
        if np.isnan(rate).any():
            raise ValueError(f"{self.source or 'controller'}: phase_rate contains NaN")
        twin = self._float64()
        flat = x.reshape(-1, 3)
        ahead, behind = flat.copy(), flat.copy()
        ahead[:, 0] += step
        behind[:, 0] -= step
        slope = (twin.predict_normalised(ahead) - twin.predict_normalised(behind)) / (2.0 * step)
        return slope.reshape(shape + (len(self.joints),)) * rate[..., None]

    # -- personalization (docs/study.md 15)

    def _normalised_tasks(self, tasks) -> np.ndarray:
        """(T, 2) (speed m/s, incline deg) tasks as the model's normalised (speed, incline)."""
        tasks = np.asarray(tasks, dtype=float)
        return np.stack([(tasks[:, 0] - self._s_lo) * self._s_scale, (tasks[:, 1] - self._i_lo) * self._i_scale],
                        axis=1)

    def personalized(self, strides_deg, speed_mps: float, incline_deg: float,
                     method: str = "recommended") -> "Controller":
        """A controller for one person from a few of their strides at one task (docs/study.md 15).

        ``strides_deg``: (k, 150, J) (or one stride, (150, J)) joint angles in degrees, sample i at phase
        i/149, recorded at ``speed_mps`` and ``incline_deg`` (inside the trained range). ``method``: one of
        ``population``, ``offset``, ``deviation``, ``map``, ``recommended``. Needs a controller.npz that
        carries its training subjects' own curves (``personal_subjects``; the study's runs do). The result
        is evaluable like this one, anywhere in the trained range and continuous across it, equal to
        ``gaitlib.personalization.personalize`` at the grid tasks, and saves with ``save``.
        """
        where = self.source or "controller"
        if self.personal is not None:
            raise ValueError(f"{where}: already personalized ({self.personal['method']}); personalize the "
                             "population controller")
        if "personal_subjects" not in self._spec_arrays:
            raise ValueError(f"{where}: this controller.npz carries no training subjects' curves "
                             "(personal_subjects), which personalization needs; export it with them")
        if method not in _personal.CHOICES:
            raise ValueError(f"method={method!r}: expected one of {', '.join(_personal.CHOICES)}")
        strides = np.asarray(strides_deg, dtype=float)
        n_points, n_joints = len(self._spec_arrays["personal_subjects"][0, 0, 0]), len(self.joints)
        if strides.ndim == 2:
            strides = strides[None]
        if strides.ndim != 3 or strides.shape[1:] != (n_points, n_joints) or not len(strides):
            raise ValueError(f"{where}: strides_deg: expected (k, {n_points}, {n_joints}) angles (k strides, "
                             f"{n_points} phase samples, joints {', '.join(self.joints)}), got shape {strides.shape}")
        if not np.all(np.isfinite(strides)):
            raise ValueError(f"{where}: strides_deg contains NaN or inf")
        _, b_incline, b_speed = self._bounds[False]
        speed = self._scalar(float(speed_mps), "speed_mps", b_speed, False, False)
        incline = self._scalar(float(incline_deg), "incline_deg", b_incline, False, False)
        tasks = np.asarray(self._spec_arrays["personal_tasks"], dtype=float)
        subjects = np.asarray(self._spec_arrays["personal_subjects"], dtype=float)  # (S, T, J, P)
        grid = _personal.TaskGrid(tasks)
        phase = np.arange(n_points) / (n_points - 1)
        twin = self._float64()
        population = self.population_at_personal_tasks()                                      # (T, J, P)
        task = grid.find(speed, incline)
        if task is None:  # between grid tasks: the subjects' curves there by the grid's own interpolation
            at = np.transpose(twin(phase, incline, speed), (1, 0))[None]
            population = np.concatenate([population, at])
            subjects = np.concatenate([subjects, grid.at(np.moveaxis(subjects, 1, 0), speed, incline)[:, None]],
                                      axis=1)
            task = len(tasks)
        sd = self._spec_arrays.get("personal_stride_sd")
        person, method = _personal.personalize_and_choose(population, subjects, np.transpose(strides, (0, 2, 1)),
                                                          task, method, stride_sd=sd)
        correction = (person - population)[:len(tasks)]
        spec = {**self.spec, "personal_for": {"method": method, "n_strides": int(len(strides)),
                                              "calibration_task": [speed, incline]}}
        arrays = {**self._spec_arrays, "personal_correction": correction.astype(np.float64)}
        return self._personalized_copy(spec, arrays, f"{where} (personalized)")

    def population_at_personal_tasks(self) -> np.ndarray:
        """This model's curves (T, J, 150), float64 degrees, at the tasks of its training subjects' curves
        (``personal_tasks``): read from the file when the export stored them, else computed once."""
        if self._grid_population is None:
            stored = self._spec_arrays.get("personal_population")
            if stored is not None:
                self._grid_population = np.asarray(stored, dtype=np.float64)
            else:
                tasks = np.asarray(self._spec_arrays["personal_tasks"], dtype=float)
                points = self._spec_arrays["personal_subjects"].shape[-1]
                phase = np.arange(points) / (points - 1)
                curves = self._float64()(phase[None, :], tasks[:, 1:2], tasks[:, 0:1])       # (T, P, J)
                self._grid_population = np.transpose(curves, (0, 2, 1))
        return self._grid_population

    def save(self, path: Path | str) -> Path:
        """Write this controller (a personalized one included) as a controller.npz that ``load`` reads back."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as handle:
            np.savez(handle, **self._spec_arrays, spec=np.array(json.dumps(self.spec)))
        tmp.replace(path)
        return path

    def _float64(self) -> "Controller":
        """This model evaluated in float64 (velocity's differences need no rounding of their own)."""
        if self.dtype == np.float64:
            return self
        if self._twin is None:
            self._twin = Controller(self.spec, self._spec_arrays, source=self.source, dtype=np.float64,
                                    fast=self._fast)
        return self._twin


def read(path: Path | str) -> tuple[dict, dict]:
    """The architecture spec and the arrays of an exported controller file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: controller file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:  # e.g. a half-copied file
        raise ValueError(f"{path}: not a readable {FORMAT} file, truncated or damaged ({type(err).__name__}: "
                         f"{err}); copy it again, or rerun the batch, which rebuilds a run whose files "
                         "changed") from None
    if "spec" not in arrays:
        raise ValueError(f"{path}: not a {FORMAT} file (no 'spec' entry)")
    return json.loads(str(arrays.pop("spec"))), arrays


def load(path: Path | str, clamp: bool = False, dtype=np.float32, fast: bool = True,
         extrapolate: bool = False) -> Controller:
    """The evaluator of an exported model: ``load(path)(phase, incline_deg, speed_mps)``.

    ``clamp`` and ``extrapolate`` are the evaluator's defaults (each call may override them):
    queries are checked against the trained range, or with ``extrapolate=True`` against the
    normalisation range; out of range raises ``ValueError``, or with ``clamp=True`` is clamped.
    ``dtype``: float32 (default: the precision the model was trained in; half the memory
    traffic per query) or float64 (no rounding of its own; both match Keras to ~3e-5 deg, the
    size of Keras' own float32 rounding). ``fast=False`` uses the plain layer-by-layer
    evaluation (reference). An evaluator reuses its buffers: use one per thread.
    """
    spec, arrays = read(path)
    return Controller(spec, arrays, clamp=clamp, source=str(path), dtype=dtype, fast=fast, extrapolate=extrapolate)
