"""Online estimation of phase, phase rate, speed and incline: an extended Kalman filter whose measurement model is
any exported gait model (a ``Controller``), NumPy only like the controller (docs/estimation.md)::

    from gaitlib.deploy import controller, estimator
    gait = controller.load("outputs/runs/case1/lstm_gru-proposed/seed1/controller.npz")
    model = estimator.MeasurementModel(gait, joints=("hip",))       # rows: hip_deg, hip_velocity_deg_s
    ekf = estimator.GaitEKF(model, process_q, measurement_r, x0, p0, phase_rate_range_hz=(0.4, 1.6),
                            divergence_trace=1e6)                   # settings: params/estimation.yaml
    states = ekf.run(measurements, dt_s=0.01)                       # (N, B, 4): phase, rate, speed, incline

**State** ``STATE_NAMES``: phase (cycles, wrapped into [0, 1)), phase rate (strides per second), speed (m/s) and
incline (deg); with ``MeasurementModel(..., offsets=True)`` also one offset per measured joint (deg: the person's
angle minus the model's, added to that joint's angle row; a person is not the average the model learned, and
without it a steady offset is explained by the incline). **Process model**: phase integrates its rate, the other
states are random walks. ``process_q`` are
per-second variances (spectral densities) of white noise on the phase and on each state's derivative; ``Q`` is
their exact discretisation over ``dt``: ``diag(q) dt`` plus, for the [phase, rate] pair, the rate noise
integrated into the phase (``Q_pp = q_p dt + q_r dt^3 / 3``, ``Q_pr = q_r dt^2 / 2``). After every predict and
update, speed and incline are clipped to the controller's trained range, the phase rate to
``phase_rate_range_hz`` and the offsets to ``offset_limit_deg``.

**Measurements** (``MeasurementModel``): for each joint its angle, the controller at (phase, incline, speed) with
speed and incline clamped to the trained range (``clamp=True, extrapolate=False``), and its velocity, phase rate x
d angle / d phase, in deg/s. With ``velocity_lag_s`` (the measured velocity's lag, ``CausalVelocity.lag_s``) the
velocity rows are the model's at phase - rate x lag: the velocity the differentiator gives now is the one the
leg had that long ago, and unmodelled that lag pulls the phase back by it.

**Jacobians.** For a ``keras`` controller (dense, one-step LSTM and GRU layers, bidirectional, ensembles, the
periodic phase encoding) the first derivatives are analytic: forward mode through the controller's own layers in
float64, tangents for phase, incline and speed (through sin / cos for the periodic encoding, and the
normalisation's scales). The velocity rows need d2 angle / d phase^2 and d2 angle / d phase d(incline, speed):
they are central differences, in phase with the half step ``second_step_cycles`` (``SECOND_STEP_CYCLES``), of the
analytic first derivatives at phase +- that step. A ReLU model's first derivative is a staircase of many small
kinks: that step is small against the gait's harmonics (its truncation error is ~ (2 pi k h)^2 / 6 of the k-th
harmonic's second derivative) and large enough to average over a few kinks. One step evaluates 12 rows per
filter (value and three tangents at phase and phase +- step) in one matrix product per layer, in the controller's
precision (float32 as trained; float64 for a controller loaded so, as the tests do); a ReLU layer's inactive units
are exactly zero in every row and their kernel rows are left out of the next product. Any other controller (``basis``,
``task_curves``, a personalized one) is differentiated by central differences of its forward pass in float64:
the velocity's d angle / d phase with the controller's ``VELOCITY_STEP`` (as ``Controller.velocity``), the
angle's other first derivatives with the same step (in normalised units), the second derivatives as above. On or
outside the trained range the Jacobian is the model's at the clamped point (from inside), so that a filter on
the range's edge can still leave it.

**Bad input.** A measurement that is NaN, or outside ``valid_range`` (the smallest and largest value each row takes
over a grid of phase x trained speed x trained incline x the phase-rate range, widened by ``VALID_MARGIN`` of that
span on each side, or by ``VALID_NOISE_SDS`` SDs of the row's noise, sqrt R, where that is wider), is skipped
for that filter and row: its Jacobian row and innovation are zeroed, so its gain
column is exactly zero and neither ``x`` nor ``P`` moves because of it; it is counted in ``skipped``. A covariance
that is not finite, or whose trace exceeds ``divergence_trace``, is reset to ``p0`` (and a non-finite state to
``x0``), counted in ``resets``, with one ``RuntimeWarning`` per call that reset any.

**Relocking** (``GaitEKF(..., relock=RelockSettings(...))``, ``gaitlib.deploy.relock``): every ``every_s`` each
filter's state is scored on its last second of measurements; one that a grid of states explains far better is
reset to the best of them (``relocks`` counts them). ``step`` and ``run`` feed it; ``reset`` empties its window.

``CausalVelocity`` is the measured velocity: a causal Butterworth low-pass (first or second order, bilinear
transform) of the backward difference times the sample rate, streaming; ``noise_gain()`` is what its output's
variance is per unit variance of white noise on the angle (for R), ``lag_s`` its group delay at low frequencies.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .controller import ACTIVATIONS, VELOCITY_STEP, Controller
from .relock import Relock, RelockSettings

STATE_NAMES = ("phase", "phase_rate_hz", "speed_mps", "incline_deg")
SECOND_STEP_CYCLES = 2e-3  # half step of the second derivatives' central differences (normalised units for i, s)
VALID_MARGIN = 0.25        # valid_range: the model's span of a row, widened by this fraction of it on each side,
VALID_NOISE_SDS = 5.0      # or (a filter's) by this many SDs of the row's measurement noise where that is wider
SPARSE_MIN_WIDTH = 64      # layers at least this wide skip the kernel rows of inputs that are 0 in every row ...
SPARSE_FRACTION = 0.8      # ... when fewer than this fraction of the inputs are used
VALID_GRID = (64, 3, 3)    # valid_range's grid: phases in [0, 1), trained speeds, trained inclines
_TWO_PI = 2.0 * math.pi
_NAMES = {fn: name for name, fn in ACTIVATIONS.items()}
_PHYSICAL = [0, 3, 2]  # the state columns of the controller's inputs (phase, incline, speed)


def wrap_phase(phase):
    """Phase in cycles wrapped into [0, 1) (also for tiny negatives, where ``x % 1`` rounds to 1.0)."""
    wrapped = np.mod(phase, 1.0)
    return np.where(wrapped >= 1.0, 0.0, wrapped)


def wrap_phase_error(a, b):
    """``a - b`` in cycles, wrapped into [-0.5, 0.5): the phase error across heel strike."""
    # (a - b) + 0.5 is never a negative smaller than 2^-53 in float64, so mod stays below 1
    return np.mod(np.asarray(a, dtype=float) - np.asarray(b, dtype=float) + 0.5, 1.0) - 0.5


def _activate(name: str, z):
    """(f(z), f'(z)) of a controller activation (f' None for the identity)."""
    if name == "relu":
        slope = z > 0
        return z * slope, slope
    if name == "sigmoid":
        y = np.tanh(0.5 * z)
        y *= 0.5
        y += 0.5
        return y, y * (1.0 - y)
    if name == "tanh":
        y = np.tanh(z)
        return y, 1.0 - y * y
    if name == "linear":
        return z, None
    raise ValueError(f"activation {name!r}: no derivative known to the estimator")


class _TangentNetwork:
    """Forward mode through a keras controller's own layers: values and tangents of the joints measured.

    ``(N, 3)`` normalised inputs and ``(k, 3)`` tangent directions (the same for every row) give values ``(N, J)``
    and tangents ``(N, k, J)``: each the directional derivative along its direction in normalised (phase, incline,
    speed). All rows go through each layer as one matrix product, the tangents beside their primal row.
    """

    def __init__(self, twin: Controller, columns: list[int], dtype):
        self.periodic = twin.phase_encoding == "periodic"
        self.dtype = np.dtype(dtype)
        self.weight = 1.0 / len(twin.members)
        self.members = []
        for layers in twin.members:
            plan = []
            for k, layer in enumerate(layers):
                kind = type(layer).__name__
                kernel, bias = np.asarray(layer.kernel, np.float64), np.asarray(layer.bias, np.float64)
                if k == len(layers) - 1:
                    if kind != "_Dense":
                        raise ValueError(f"{twin.source or 'controller'}: the last layer is {kind}, not dense")
                    kernel, bias = kernel[:, columns], bias[columns]  # only the joints measured
                entry = {"kind": kind, "kernel": np.ascontiguousarray(kernel, self.dtype),
                         "bias": bias.astype(self.dtype)}
                if kind == "_Dense":
                    entry["act"] = "linear" if layer.linear else _NAMES[layer.act]
                else:
                    entry.update(units=layer.units, act=_NAMES[layer.act], ract=_NAMES[layer.ract])
                    if kind == "_LSTM":
                        entry["skip"] = layer.skip_output_act
                    else:
                        entry["rec_h"] = np.asarray(layer.rec_h, self.dtype)
                plan.append(entry)
            self.members.append(plan)

    def _inputs(self, x, directions):
        """(N, 1 + k, n_in): the encoded inputs, then their tangents along each direction."""
        n, k = len(x), len(directions)
        if not self.periodic:
            out = np.empty((n, 1 + k, 3), self.dtype)
            out[:, 0] = x
            out[:, 1:] = directions[None]
            return out
        angle = _TWO_PI * x[:, 0]
        sin, cos = np.sin(angle), np.cos(angle)
        out = np.empty((n, 1 + k, 4), self.dtype)
        out[:, 0, 0], out[:, 0, 1], out[:, 0, 2:] = sin, cos, x[:, 1:]
        out[:, 1:, 0] = _TWO_PI * cos[:, None] * directions[None, :, 0]
        out[:, 1:, 1] = -_TWO_PI * sin[:, None] * directions[None, :, 0]
        out[:, 1:, 2:] = directions[None, :, 1:]
        return out

    @staticmethod
    def _layer(entry, y):
        n, rows, width = y.shape
        flat = y.reshape(n * rows, width)
        kernel = entry["kernel"]
        if width >= SPARSE_MIN_WIDTH:
            # a ReLU layer's inactive units are exactly 0 in every row (values and tangents): leave their kernel
            # rows out of the product (a gather costs far less than the multiply it saves)
            used = np.flatnonzero(flat.any(axis=0))
            if len(used) < SPARSE_FRACTION * width:
                flat, kernel = flat[:, used], kernel[used]
        z = (flat @ kernel).reshape(n, rows, -1)
        z[:, 0] += entry["bias"]
        kind, primal, tangent = entry["kind"], z[:, 0], z[:, 1:]
        if kind == "_Dense":
            if entry["act"] == "relu":
                z *= (primal > 0)[:, None]
            elif entry["act"] != "linear":
                value, slope = _activate(entry["act"], primal)
                tangent *= slope[:, None]
                primal[...] = value
            return z
        u = entry["units"]
        gates, gate_slope = _activate(entry["ract"], primal[:, :2 * u])
        d_gates = tangent[:, :, :2 * u]
        d_gates *= gate_slope[:, None]
        first, second = gates[:, :u], gates[:, u:]          # LSTM: i, o; GRU: z, r
        d_first, d_second = d_gates[:, :, :u], d_gates[:, :, u:]
        out = np.empty((n, rows, u), z.dtype)
        if kind == "_LSTM":
            cell_in, cell_slope = _activate(entry["act"], primal[:, 2 * u:])
            dc = tangent[:, :, 2 * u:]
            dc *= (first if cell_slope is None else first * cell_slope)[:, None]
            dc += d_first * cell_in[:, None]                 # dc = di act(a_c) + i act'(a_c) da_c
            c = first * cell_in
            if not entry["skip"]:  # else relu(c) = c for c = i * relu(.) >= 0, as the controller evaluates it
                c, out_slope = _activate(entry["act"], c)
                if out_slope is not None:
                    dc *= out_slope[:, None]
            np.multiply(second, c, out=out[:, 0])            # h = o act(c)
            np.multiply(d_second, c[:, None], out=out[:, 1:])
            dc *= second[:, None]
            out[:, 1:] += dc
            return out
        rec_h = entry["rec_h"]
        candidate, cand_slope = _activate(entry["act"], primal[:, 2 * u:] + second * rec_h)
        d_candidate = tangent[:, :, 2 * u:]
        d_candidate += d_second * rec_h                      # d(a_h + r rbh)
        keep = 1.0 - first
        d_candidate *= (keep if cand_slope is None else keep * cand_slope)[:, None]
        np.multiply(keep, candidate, out=out[:, 0])          # h = (1 - z) act(a_h + r rbh)
        np.multiply(d_first, candidate[:, None], out=out[:, 1:])
        np.subtract(d_candidate, out[:, 1:], out=out[:, 1:])
        return out

    def __call__(self, x, directions):
        start = self._inputs(np.asarray(x, np.float64), np.asarray(directions, np.float64))
        total = None
        for plan in self.members:
            y = start
            for entry in plan:
                y = self._layer(entry, y)
            total = y if total is None else total + y
        total = total.astype(np.float64)
        if len(self.members) > 1:
            total *= self.weight
        return total[:, 0], total[:, 1:]


class MeasurementModel:
    """The measurements a controller predicts at a state: per joint its angle (deg) and velocity (deg/s).

    ``rows`` names them (``hip_deg``, ``hip_velocity_deg_s``, ...); ``analytic`` is True when the Jacobian's first
    derivatives come from the controller's own layers; ``valid_range`` (m, 2) is each row's explainable range for
    ``phase_rate_range_hz`` (velocity rows unbounded when it is None; ``GaitEKF`` uses ``valid_range_for`` of its
    own rate range). The module docstring gives the maths.
    """

    def __init__(self, controller: Controller, joints=("hip",), *, phase_rate_range_hz=None,
                 second_step_cycles: float = SECOND_STEP_CYCLES, dtype=None, offsets: bool = False,
                 velocity_lag_s: float = 0.0):
        where = controller.source or "controller"
        joints = (joints,) if isinstance(joints, str) else tuple(joints)
        unknown = [j for j in joints if j not in controller.joints]
        if not joints or unknown:
            raise ValueError(f"{where}: joints={joints!r}: expected one or more of {', '.join(controller.joints)}")
        if not second_step_cycles > 0:
            raise ValueError(f"second_step_cycles={second_step_cycles!r}: expected a positive step")
        if not (math.isfinite(velocity_lag_s) and velocity_lag_s >= 0):
            raise ValueError(f"velocity_lag_s={velocity_lag_s!r}: expected a lag of 0 s or more")
        self.velocity_lag_s = float(velocity_lag_s)
        self.controller, self.joints = controller, joints
        self.rows = tuple(row for joint in joints for row in (f"{joint}_deg", f"{joint}_velocity_deg_s"))
        # with ``offsets``, one more state per joint: the person's angle minus the model's (deg), added to the
        # angle row (not the velocity's: a constant offset has no velocity)
        self.offsets = bool(offsets)
        self.state_names = STATE_NAMES + (tuple(f"{joint}_offset_deg" for joint in joints) if self.offsets else ())
        self.n_state = len(self.state_names)
        self.columns = [controller.joints.index(j) for j in joints]
        self.speed_range = tuple(map(float, controller.trained_ranges["speed_mps"]))
        self.incline_range = tuple(map(float, controller.trained_ranges["incline_deg"]))
        self.second_step = float(second_step_cycles)
        self.velocity_step = VELOCITY_STEP
        # d normalised / d physical: the chain rule's factors for the incline and speed columns
        self._i_lo, self._i_scale = controller._i_lo, controller._i_scale
        self._s_lo, self._s_scale = controller._s_lo, controller._s_scale
        self._input_low = np.array([self.incline_range[0], self.speed_range[0]])
        self._input_high = np.array([self.incline_range[1], self.speed_range[1]])
        self._input_offset = np.array([self._i_lo, self._s_lo])
        self._input_scale = np.array([self._i_scale, self._s_scale])
        self._chain = np.array([1.0, self._i_scale, self._s_scale])[None, :, None]
        self.analytic = controller.kind == "keras" and controller.personal is None
        self._twin = Controller(controller.spec, controller._spec_arrays, source=controller.source,
                                dtype=np.float64, fast=True)
        # the analytic pass in the controller's precision (float32 as trained, unless loaded as float64)
        self.dtype = np.dtype(controller.dtype if dtype is None else dtype)
        self._network = _TangentNetwork(self._twin, self.columns, self.dtype) if self.analytic else None
        self._extremes = self._grid_extremes()
        self.valid_range = self.valid_range_for(phase_rate_range_hz)

    def __repr__(self) -> str:
        lag = f", velocity lag {self.velocity_lag_s * 1e3:.1f} ms" if self.velocity_lag_s else ""
        return (f"MeasurementModel({self.controller.name!r}, rows={self.rows}, "
                f"{'analytic' if self.analytic else 'numeric'} Jacobian{lag})")

    # -- inputs

    def _normalised(self, states) -> np.ndarray:
        """(B, 3) normalised (phase, incline, speed) of (B, n) states: phase wrapped, the others clamped."""
        x = states[:, [0, 3, 2]]
        x[:, 0] = wrap_phase(x[:, 0])
        np.maximum(x[:, 1:], self._input_low, out=x[:, 1:])
        np.minimum(x[:, 1:], self._input_high, out=x[:, 1:])
        x[:, 1:] -= self._input_offset
        x[:, 1:] *= self._input_scale
        return x

    def _states(self, states) -> np.ndarray:
        states = np.asarray(states, dtype=np.float64)
        if states.ndim == 1:
            states = states[None]
        if states.ndim != 2 or states.shape[1] != self.n_state:
            raise ValueError(f"states: expected (B, {self.n_state}) ({', '.join(self.state_names)}), "
                             f"got shape {states.shape}")
        if not np.isfinite(states).all():
            raise ValueError("states contain NaN or inf")
        return states

    def _angles(self, x) -> np.ndarray:
        return self._twin.predict_normalised(x)[:, self.columns]

    def _lagged(self, x, states) -> np.ndarray:
        """(B, 3) the velocity rows' normalised inputs: ``x`` at phase - rate x lag."""
        lagged = x.copy()
        lagged[:, 0] = wrap_phase(x[:, 0] - states[:, 1] * self.velocity_lag_s)
        return lagged

    # -- evaluation

    def curves(self, phase, incline_deg, speed_mps) -> tuple[np.ndarray, np.ndarray]:
        """Angles (N, J) in deg and d angle / d phase (N, J) in deg per cycle of the measured joints at (N,)
        physical inputs (speed and incline clamped to the trained range, as the rows are)."""
        phase = np.asarray(phase, dtype=float).ravel()
        states = np.zeros((len(phase), self.n_state))
        states[:, 0], states[:, 2], states[:, 3] = phase, np.ravel(speed_mps), np.ravel(incline_deg)
        return self._angle_slope(self._normalised(states))

    def _angle_slope(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Angles (N, J) and d angle / d phase (N, J) in deg per cycle at normalised inputs."""
        if self.analytic:
            values, tangents = self._network(x, np.array([[1.0, 0.0, 0.0]]))
            return values, tangents[:, 0]
        h, n = self.velocity_step, len(x)
        points = np.concatenate([x, x, x])
        points[n:2 * n, 0] += h
        points[2 * n:, 0] -= h
        a = self._angles(points)
        return a[:n], (a[n:2 * n] - a[2 * n:]) / (2.0 * h)

    def __call__(self, states) -> np.ndarray:
        """(B, m) predicted measurements at (B, n_state) states."""
        states = self._states(states)
        x = self._normalised(states)
        if self.velocity_lag_s:
            n = len(x)
            angles, slope = self._angle_slope(np.concatenate([x, self._lagged(x, states)]))
            angles, slope = angles[:n], slope[n:]
        else:
            angles, slope = self._angle_slope(x)
        out = np.empty((len(states), 2 * len(self.joints)))
        out[:, 0::2] = angles + states[:, 4:] if self.offsets else angles
        out[:, 1::2] = states[:, 1:2] * slope
        return out

    def _derivatives(self, x, lagged=None):
        """Angles (B, J), first derivatives (B, 3, J) and d/d phase of those (B, 3, J), in normalised inputs
        (phase, incline, speed); with ``lagged`` (B, 3), the velocity rows' inputs, also the first derivatives there
        (B, 3, J), and the d/d phase of those there instead of at ``x``."""
        if lagged is not None and not self.analytic:
            angles, first, second = self._derivatives(np.concatenate([x, lagged]))
            n = len(x)
            return angles[:n], first[:n], first[n:], second[n:]
        n, step = len(x), self.second_step
        if self.analytic:
            # the angle rows need x's values and tangents; the velocity rows the tangents at their own point and
            # at phase +- step about it: x, then that point's +- step, then the point itself when it differs
            centre = x if lagged is None else lagged
            points = np.concatenate([x, centre, centre] if lagged is None else [x, centre, centre, centre])
            points[n:2 * n, 0] += step
            points[2 * n:3 * n, 0] -= step
            values, tangents = self._network(points, np.eye(3))
            # the distance the rounded inputs are apart (a linear phase input is rounded to the pass's dtype)
            apart = 2.0 * step if self._network.periodic else (
                points[n:2 * n, :1].astype(self.dtype).astype(np.float64) - points[2 * n:3 * n, :1].astype(self.dtype))
            second = (tangents[n:2 * n] - tangents[2 * n:3 * n]) / np.reshape(apart, (-1, 1, 1))
            if lagged is None:
                return values[:n], tangents[:n], second
            return values[:n], tangents[:n], tangents[3 * n:], second
        # numeric: a(phase +- h) for d/d phase at the centre and at phase +- step, a(incline +- h), a(speed +- h)
        h = self.velocity_step
        offsets = [(0.0, 0.0, 0.0)]
        for centre in (0.0, step, -step):
            offsets += [(centre + h, 0.0, 0.0), (centre - h, 0.0, 0.0)]
        offsets += [(0.0, h, 0.0), (0.0, -h, 0.0), (0.0, 0.0, h), (0.0, 0.0, -h)]
        for axis in (1, 2):  # d/d phase at incline (speed) +- step: the mixed second derivatives
            for sign in (1.0, -1.0):
                for phase in (h, -h):
                    offset = [phase, 0.0, 0.0]
                    offset[axis] = sign * step
                    offsets.append(tuple(offset))
        offsets = np.array(offsets)
        points = (x[None] + offsets[:, None]).reshape(-1, 3)
        a = self._angles(points).reshape(len(offsets), n, -1)

        def slope(k):  # d/d phase from the pair at offsets k, k + 1
            return (a[k] - a[k + 1]) / (2.0 * h)

        first = np.stack([slope(1), (a[7] - a[8]) / (2.0 * h), (a[9] - a[10]) / (2.0 * h)], axis=1)
        second = np.stack([(slope(3) - slope(5)) / (2.0 * step), (slope(11) - slope(13)) / (2.0 * step),
                           (slope(15) - slope(17)) / (2.0 * step)], axis=1)
        return a[0], first, second

    def jacobian(self, states) -> tuple[np.ndarray, np.ndarray]:
        """(values (B, m), H (B, m, n_state)): the predicted measurements and their derivatives by the state
        (``state_names`` order)."""
        return self._jacobian(self._states(states))

    def _jacobian(self, states):
        x = self._normalised(states)
        b = len(x)
        if self.velocity_lag_s:  # the angle rows at x, the velocity rows at the lagged phase, in one pass
            angles, first, lagged_first, second = self._derivatives(x, self._lagged(x, states))
            lagged_first *= self._chain
        else:
            angles, first, second = self._derivatives(x)
            lagged_first = first
        first *= self._chain          # d/d normalised (phase, incline, speed) -> d/d (phase, incline deg, speed m/s)
        second *= self._chain
        rate = states[:, 1:2]
        j = angles.shape[1]
        values = np.empty((b, j, 2))
        values[:, :, 0] = angles + states[:, 4:] if self.offsets else angles
        np.multiply(rate, lagged_first[:, 0], out=values[:, :, 1])
        jac = np.zeros((b, j, 2, self.n_state))
        if self.offsets:
            jac[:, np.arange(j), 0, 4 + np.arange(j)] = 1.0                # angle: d/d its own offset
        jac[:, :, 0, _PHYSICAL] = first.transpose(0, 2, 1)       # angle: d/d phase, incline, speed
        # velocity: d/d rate, the lag moving the phase it is read at by -lag per unit rate
        jac[:, :, 1, 1] = lagged_first[:, 0] - self.velocity_lag_s * rate * second[:, 0]
        second *= rate[:, :, None]
        jac[:, :, 1, _PHYSICAL] = second.transpose(0, 2, 1)      # velocity: rate x d/d phase of those
        return values.reshape(b, 2 * j), jac.reshape(b, 2 * j, self.n_state)

    # -- the range of measurements the model explains

    def _grid_extremes(self) -> np.ndarray:
        """(J, 4): per joint the smallest and largest angle and d angle / d phase over phase x trained speed x
        trained incline."""
        n_phase, n_speed, n_incline = VALID_GRID
        phase = np.arange(n_phase) / n_phase
        speed = (np.linspace(*self.speed_range, n_speed) - self._s_lo) * self._s_scale
        incline = (np.linspace(*self.incline_range, n_incline) - self._i_lo) * self._i_scale
        p, i, s = np.meshgrid(phase, incline, speed, indexing="ij")
        angles, slope = self._angle_slope(np.stack([p.ravel(), i.ravel(), s.ravel()], axis=1))
        return np.stack([angles.min(0), angles.max(0), slope.min(0), slope.max(0)], axis=1)

    def valid_range_for(self, phase_rate_range_hz=None, margin: float = VALID_MARGIN,
                        noise_sd=None) -> np.ndarray:
        """(m, 2) low and high of each row the model can explain at phase rates in ``phase_rate_range_hz``
        (velocity rows unbounded for None), each widened on both sides by ``margin`` of its span, or by
        ``VALID_NOISE_SDS`` x ``noise_sd`` (m,) (the row's measurement noise) where that is wider."""
        out = np.empty((len(self.rows), 2))
        for k, (a_lo, a_hi, s_lo, s_hi) in enumerate(self._extremes):
            out[2 * k] = a_lo, a_hi
            if phase_rate_range_hz is None:
                out[2 * k + 1] = -np.inf, np.inf
            else:
                r_lo, r_hi = _rate_range(phase_rate_range_hz)
                out[2 * k + 1] = min(r_lo * s_lo, r_hi * s_lo), max(r_lo * s_hi, r_hi * s_hi)
        span = out[:, 1] - out[:, 0]
        finite = np.isfinite(span)
        widen = margin * span[finite]
        if noise_sd is not None:
            widen = np.maximum(widen, VALID_NOISE_SDS * np.broadcast_to(noise_sd, span.shape)[finite])
        out[finite, 0] -= widen
        out[finite, 1] += widen
        return out


def _rate_range(phase_rate_range_hz) -> tuple[float, float]:
    values = np.asarray(phase_rate_range_hz, dtype=float).ravel()
    if values.shape != (2,) or not np.isfinite(values).all() or not 0 <= values[0] < values[1]:
        raise ValueError(f"phase_rate_range_hz={phase_rate_range_hz!r}: expected (low, high) with 0 <= low < high "
                         "(strides per second)")
    return float(values[0]), float(values[1])


class GaitEKF:
    """B independent extended Kalman filters over the model's ``state_names`` (``STATE_NAMES``, then an offset per
    joint when the model has them), stepped in lockstep (module docstring).

    ``process_q`` (n,): per-second variances of each state's noise; ``measurement_r`` (m,): each row's variance;
    ``x0`` (B, n) or (n,) and ``p0`` (n, n): the initial state and covariance (also what ``reset`` and a
    diverged covariance go back to); ``offset_limit_deg``: the offsets are clipped to +- this. Each ``step``
    predicts by ``dt_s`` then updates with the measurements.
    """

    def __init__(self, model: MeasurementModel, process_q, measurement_r, x0, p0, phase_rate_range_hz,
                 divergence_trace: float, offset_limit_deg: float = math.inf, relock: RelockSettings | None = None):
        self.model = model
        m, d = len(model.rows), model.n_state
        self.dim = d
        names = ", ".join(model.state_names)
        self.q = np.asarray(process_q, dtype=float).ravel()
        if self.q.shape != (d,) or not np.isfinite(self.q).all() or (self.q < 0).any():
            raise ValueError(f"process_q: expected {d} non-negative variances per second ({names}), "
                             f"got {process_q!r}")
        self.r = np.asarray(measurement_r, dtype=float).ravel()
        if self.r.shape != (m,) or not np.isfinite(self.r).all() or (self.r <= 0).any():
            raise ValueError(f"measurement_r: expected {m} positive variances ({', '.join(model.rows)}), "
                             f"got {measurement_r!r}")
        x0 = np.asarray(x0, dtype=float)
        x0 = x0[None] if x0.ndim == 1 else x0
        if x0.ndim != 2 or x0.shape[1] != d or not np.isfinite(x0).all():
            raise ValueError(f"x0: expected finite (B, {d}) or ({d},) states ({names}), got shape {x0.shape}")
        self.p0 = np.asarray(p0, dtype=float)
        if self.p0.shape != (d, d) or not np.isfinite(self.p0).all() or not np.allclose(self.p0, self.p0.T):
            raise ValueError(f"p0: expected a finite symmetric ({d}, {d}) covariance, got shape {self.p0.shape}")
        if not offset_limit_deg > 0:
            raise ValueError(f"offset_limit_deg={offset_limit_deg!r}: expected a positive bound")
        self.phase_rate_range_hz = _rate_range(phase_rate_range_hz)
        self.divergence_trace = float(divergence_trace)
        if not self.divergence_trace > 0:
            raise ValueError(f"divergence_trace={divergence_trace!r}: expected a positive trace")
        offsets = d - len(STATE_NAMES)
        self._low = np.array([-np.inf, self.phase_rate_range_hz[0], model.speed_range[0], model.incline_range[0],
                              *[-offset_limit_deg] * offsets])
        self._high = np.array([np.inf, self.phase_rate_range_hz[1], model.speed_range[1], model.incline_range[1],
                               *[offset_limit_deg] * offsets])
        self.valid_range = model.valid_range_for(self.phase_rate_range_hz, noise_sd=np.sqrt(self.r))
        self._valid_low, self._valid_high = self.valid_range[:, 0].copy(), self.valid_range[:, 1].copy()
        self._last_dt = None
        self.n = len(x0)
        self.x0 = self._bounded(x0.copy())
        self.x = self.x0.copy()
        self.P = np.broadcast_to(self.p0, (self.n, d, d)).copy()
        self.skipped = np.zeros((self.n, m), dtype=np.int64)
        self.resets = np.zeros(self.n, dtype=np.int64)
        self._r_diag = np.diag(self.r)
        self._eye = np.eye(d)
        # relocking (gaitlib.deploy.relock): a filter whose window a grid state explains far better goes there,
        # with covariance p_relock (p0, its first four SDs relock's)
        self.relock = None if relock is None else Relock(model, relock, self.r, self.phase_rate_range_hz, self.n)
        self.p_relock = self.p0.copy()
        if relock is not None:
            self.p_relock[:4, :] = self.p_relock[:, :4] = 0.0
            self.p_relock[:4, :4] = np.diag(np.square(relock.sd))

    def __repr__(self) -> str:
        return f"GaitEKF({self.model!r}, B={self.n}{', relocking' if self.relock else ''})"

    @property
    def relocks(self) -> np.ndarray:
        """(B,) how many times each filter was relocked (zeros without ``relock``)."""
        return self.relock.relocks if self.relock is not None else np.zeros(self.n, dtype=np.int64)

    def _relock(self, z, dt_s) -> None:
        """Hand the sample's measurements (out-of-range rows as NaN) to the relock; reset where it says."""
        with np.errstate(invalid="ignore"):
            kept = np.where((z >= self._valid_low) & (z <= self._valid_high), z, np.nan)
        self.relock.observe(kept, dt_s)
        if self.relock.due():
            mask, new = self.relock.check(self.x)
            if mask.any():
                self.x[mask] = new[mask]
                self.P[mask] = self.p_relock
                self._bounded(self.x)

    def _bounded(self, x):
        phase = x[:, 0]
        phase -= np.floor(phase)
        phase[phase >= 1.0] = 0.0  # x - floor(x) rounds to 1.0 for tiny negative x
        np.maximum(x[:, 1:], self._low[1:], out=x[:, 1:])
        np.minimum(x[:, 1:], self._high[1:], out=x[:, 1:])
        return x

    def process_noise(self, dt_s) -> np.ndarray:
        """Q (B, n, n) over ``dt_s`` (scalar or (B,)): the exact discretisation of the white-noise model (every state
        after the phase rate a random walk)."""
        dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (self.n,))
        q_phase, q_rate = self.q[:2]
        out = np.zeros((self.n, self.dim, self.dim))
        out[:, 0, 0] = q_phase * dt + q_rate * dt ** 3 / 3.0
        out[:, 0, 1] = out[:, 1, 0] = q_rate * dt ** 2 / 2.0
        out[:, 1, 1] = q_rate * dt
        for k in range(2, self.dim):
            out[:, k, k] = self.q[k] * dt
        return out

    # -- the steps (the public ones warn once per call that reset any covariance)

    def _guard(self) -> int:
        """Reset diverged covariances (and non-finite states); the number of filters reset."""
        trace = np.trace(self.P, axis1=1, axis2=2)
        if np.isfinite(self.P.sum() + self.x.sum()) and trace.max() <= self.divergence_trace:
            return 0
        bad_x = ~np.isfinite(self.x).all(axis=1)
        bad = ~np.isfinite(self.P).all(axis=(1, 2)) | ~(trace <= self.divergence_trace) | bad_x
        self.P[bad] = self.p0
        self.x[bad_x] = self.x0[bad_x]
        self.resets[bad] += 1
        return int(bad.sum())

    def _warn(self, reset: int, where: str) -> None:
        if reset:
            warnings.warn(f"GaitEKF.{where}: {reset} covariance reset(s) to p0 (not finite, or trace above "
                          f"divergence_trace={self.divergence_trace:g}); counted in resets", RuntimeWarning,
                          stacklevel=3)

    def _predict(self, dt_s) -> int:
        key = float(dt_s) if isinstance(dt_s, (float, int)) else None
        if key is None or key != self._last_dt:  # Q of the last dt, reused (a stream's dt is one number)
            dt = np.asarray(dt_s, dtype=float)
            if not np.isfinite(dt).all() or (dt < 0).any() or dt.ndim > 1 or dt.size not in (1, self.n):
                raise ValueError(f"dt_s={dt_s!r}: expected finite non-negative seconds, a number or one per filter")
            self._dt = np.broadcast_to(dt.reshape(-1), (self.n,))[:, None]
            self._q_dt = self.process_noise(self._dt[:, 0])
            self._last_dt = key
        dt, x, p = self._dt, self.x, self.P
        x[:, :1] += x[:, 1:2] * dt
        p[:, 0, :] += dt * p[:, 1, :]   # F P F^T with F = I + dt e_0 e_1^T
        p[:, :, 0] += dt * p[:, :, 1]
        p += self._q_dt
        self._bounded(x)
        return self._guard()

    def _update(self, z) -> int:
        m = len(self.model.rows)
        z = np.asarray(z, dtype=float)
        if z.ndim == 1 and self.n == 1:
            z = z[None]
        if z.shape != (self.n, m):
            raise ValueError(f"z: expected ({self.n}, {m}) measurements ({', '.join(self.model.rows)}), "
                             f"got shape {z.shape}")
        with np.errstate(invalid="ignore"):
            ok = (z >= self._valid_low) & (z <= self._valid_high)  # False for NaN
        every = ok.all()
        if not every:
            self.skipped += ~ok
            if not ok.any():
                return self._guard()
        values, jac = self.model._jacobian(self.x)
        innovation = z - values
        if not every:  # a skipped row: H = 0 and no innovation, so its gain column is exactly 0
            innovation[~ok] = 0.0
            jac *= ok[:, :, None]
        jac_t = jac.transpose(0, 2, 1)
        pht = self.P @ jac_t                                     # (B, 4, m)
        s = jac @ pht
        s += self._r_diag                                        # (B, m, m)
        gain = np.linalg.solve(s, pht.transpose(0, 2, 1)).transpose(0, 2, 1)  # P H^T S^-1 (S symmetric)
        self.x += (gain @ innovation[:, :, None])[:, :, 0]
        ikh = self._eye - gain @ jac                             # Joseph form: stays symmetric positive
        p = ikh @ self.P @ ikh.transpose(0, 2, 1) + (gain * self.r) @ gain.transpose(0, 2, 1)
        p += p.transpose(0, 2, 1)
        p *= 0.5
        self.P = p
        self._bounded(self.x)
        return self._guard()

    def predict(self, dt_s) -> None:
        """Advance every filter by ``dt_s`` seconds (scalar or (B,))."""
        self._warn(self._predict(dt_s), "predict")

    def update(self, z) -> None:
        """Correct every filter with its (m,) measurements, z (B, m); NaN or out-of-range rows are skipped. (The
        relock sees measurements through ``step`` and ``run``, which know the time between them.)"""
        self._warn(self._update(z), "update")

    def _step(self, z, dt_s) -> int:
        reset = self._predict(dt_s) + self._update(z)
        if self.relock is not None:
            self._relock(np.asarray(z, dtype=float).reshape(self.n, -1), float(np.ravel(dt_s)[0]))
        return reset

    def step(self, z, dt_s) -> np.ndarray:
        """Predict by ``dt_s``, update with ``z`` (B, m), relock where due; the (B, n) states after it."""
        self._warn(self._step(z, dt_s), "step")
        return self.x.copy()

    def run(self, z, dt_s) -> np.ndarray:
        """``step`` over (N, B, m) measurements ((N, m) for B = 1); the (N, B, n) states after each update."""
        z = np.asarray(z, dtype=float)
        if z.ndim == 2 and self.n == 1:
            z = z[:, None]
        out = np.empty((len(z), self.n, self.dim))
        reset = 0
        for k in range(len(z)):
            reset += self._step(z[k], dt_s)
            out[k] = self.x
        self._warn(reset, "run")
        return out

    def reset(self, mask, x=None, p=None) -> None:
        """Set the filters of ``mask`` (B,) to state ``x`` ((n,), (B, n) or one row per filter reset) and
        covariance ``p`` ((n, n), (B, n, n) or one per filter reset); None: x0 and p0. Counters are kept."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n,):
            raise ValueError(f"mask: expected ({self.n},) booleans, got shape {mask.shape}")
        chosen = int(mask.sum())
        x = self.x0[mask] if x is None else np.asarray(x, dtype=float)
        x = x[mask] if x.ndim == 2 and len(x) == self.n and chosen != self.n else x
        p = self.p0 if p is None else np.asarray(p, dtype=float)
        p = p[mask] if p.ndim == 3 and len(p) == self.n and chosen != self.n else p
        self.x[mask] = np.broadcast_to(x, (chosen, self.dim))
        self.P[mask] = np.broadcast_to(p, (chosen, self.dim, self.dim))
        self._bounded(self.x)
        if self.relock is not None:
            self.relock.forget(mask)


class CausalVelocity:
    """A streaming causal differentiator: a Butterworth low-pass (``order`` 1 or 2, bilinear transform with the
    cutoff prewarped) of the backward difference times the sample rate. ``__call__`` continues from the last
    sample it saw (the first sample's difference is taken as 0); ``reset()`` starts afresh."""

    def __init__(self, sample_rate_hz: float, cutoff_hz: float, order: int = 2):
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz={sample_rate_hz!r}: expected a positive rate")
        if not 0 < cutoff_hz < sample_rate_hz / 2:
            raise ValueError(f"cutoff_hz={cutoff_hz!r}: expected 0 < cutoff < {sample_rate_hz / 2:g} Hz (Nyquist)")
        if order not in (1, 2):
            raise ValueError(f"order={order!r}: expected 1 or 2")
        self.sample_rate_hz, self.cutoff_hz, self.order = float(sample_rate_hz), float(cutoff_hz), order
        k = math.tan(math.pi * cutoff_hz / sample_rate_hz)
        if order == 1:
            self.b = np.array([k, k]) / (1.0 + k)
            self.a = np.array([1.0, (k - 1.0) / (k + 1.0)])
        else:
            norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
            b0 = k * k * norm
            self.b = np.array([b0, 2.0 * b0, b0])
            self.a = np.array([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm])
        self.reset()

    def reset(self) -> None:
        self._last = None   # the previous angle sample
        self._state = None  # the filter's delay line (transposed direct form II)

    def __call__(self, angles) -> np.ndarray:
        """Velocities (N, ...) in units per second of angles (N, ...) sampled at ``sample_rate_hz``."""
        angles = np.asarray(angles, dtype=float)
        if angles.ndim == 0:
            raise ValueError("angles: expected (N, ...) samples")
        if not len(angles):
            return angles.copy()
        if self._last is None:
            self._last = angles[0].copy()
            self._state = np.zeros((self.order,) + angles.shape[1:])
        out = np.empty_like(angles)
        b, a, state, fs = self.b, self.a, self._state, self.sample_rate_hz
        last = self._last
        for n in range(len(angles)):
            x = (angles[n] - last) * fs
            last = angles[n]
            y = b[0] * x + state[0]
            if self.order == 1:
                state[0] = b[1] * x - a[1] * y
            else:
                state[0] = b[1] * x - a[1] * y + state[1]
                state[1] = b[2] * x - a[2] * y
            out[n] = y
        self._last = np.array(last, copy=True)
        return out

    def impulse_response(self, n: int | None = None) -> np.ndarray:
        """The differentiator's response (per second) to a unit impulse on the angle, ``n`` samples (default:
        until it has decayed below 1e-15 of its peak)."""
        if n is None:
            poles = np.roots(self.a)
            radius = float(np.max(np.abs(poles)))
            n = int(min(1_000_000, 64 + math.ceil(math.log(1e-15) / math.log(max(radius, 1e-12)))))
        impulse = np.zeros(n)
        impulse[0] = 1.0
        twin = CausalVelocity(self.sample_rate_hz, self.cutoff_hz, self.order)
        return twin(np.concatenate([[0.0], impulse]))[1:]

    @property
    def lag_s(self) -> float:
        """The differentiator's group delay at zero frequency (s): half a sample for the backward difference plus
        the low-pass's, sum(k b_k) / sum(b_k) - sum(k a_k) / sum(a_k) samples. A gait's harmonics lie far below
        the cutoff, where the delay is nearly this."""
        k_b, k_a = np.arange(len(self.b)), np.arange(len(self.a))
        samples = 0.5 + k_b @ self.b / self.b.sum() - k_a @ self.a / self.a.sum()
        return float(samples / self.sample_rate_hz)

    def noise_gain(self) -> float:
        """Output variance per unit variance of white noise on the angle: the sum of the squared impulse
        response (units: 1 / s^2)."""
        return float(np.sum(self.impulse_response() ** 2))
