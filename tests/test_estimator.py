"""The NumPy-only gait EKF (gaitlib.deploy.estimator): Jacobians against finite differences, phase wrap, whole steps
against filterpy's ExtendedKalmanFilter, bad input, a synthetic walk it must track, and the causal differentiator.
Every controller here is built from a spec dict and random arrays: no training, no TensorFlow."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gaitlib.deploy import controller, estimator
from gaitlib.deploy.controller_files import add_trained, header

NORMALISATION = {"incline": {"low": -10.0, "high": 10.0}, "speed": {"low": 0.6, "high": 1.4}}
TASKS = [[s, i] for s in (0.8, 1.0, 1.2) for i in (-10.0, 0.0, 10.0)]
JOINTS = ("hip", "knee", "ankle")
HIDDEN = (8, 12, 4)
Q = [1e-4, 0.144, 0.016, 40.0]
P0 = np.diag([0.3, 0.3, 0.2, 5.0]) ** 2


def _member(kind: str, n_in: int, rng, arrays: dict, activation: str, hidden=HIDDEN) -> dict:
    def add(value):
        key = f"w{len(arrays)}"
        arrays[key] = np.asarray(value, np.float32)
        return key

    layers, width = [], n_in
    bidirectional = kind.startswith("bi")
    rtype = kind[2:] if bidirectional else kind
    for units in hidden:
        if kind == "dnn":
            layers.append({"type": "dense", "units": units, "activation": activation,
                           "kernel": add(rng.normal(0, 1.5 / np.sqrt(width), (width, units))),
                           "bias": add(rng.normal(0, 0.3, units))})
            width = units
            continue
        gates = 4 if rtype == "lstm" else 3
        directions = [{"kernel": add(rng.normal(0, 1.5 / np.sqrt(width), (width, gates * units))),
                       "bias": add(rng.normal(0, 0.3, (2, gates * units) if rtype == "gru" else gates * units))}
                      for _ in range(2 if bidirectional else 1)]
        layer = {"type": rtype, "units": units, "bidirectional": bidirectional, "activation": activation,
                 "recurrent_activation": "sigmoid", "directions": directions}
        if rtype == "gru":
            layer["reset_after"] = True
        layers.append(layer)
        width = units * (2 if bidirectional else 1)
    layers.append({"type": "dense", "units": 3, "activation": "linear",
                   "kernel": add(rng.normal(0, 30 / np.sqrt(width), (width, 3))), "bias": add(rng.normal(0, 5, 3))})
    return {"name": kind, "kind": kind, "layers": layers}


def keras_controller(kinds=("lstm",), encoding="linear", activation="tanh", seed=0, dtype=np.float64,
                     hidden=HIDDEN) -> controller.Controller:
    """A keras-kind controller (an ensemble for several kinds) with random weights, without Keras."""
    rng = np.random.default_rng(seed)
    arrays: dict = {}
    members = [_member(k, 4 if encoding == "periodic" else 3, rng, arrays, activation, hidden) for k in kinds]
    spec = add_trained(header("+".join(kinds), "keras", JOINTS, NORMALISATION), TASKS)
    spec.update(phase_encoding=encoding, members=members, combine="mean",
                architecture=members[0]["kind"] if len(members) == 1 else "ensemble")
    return controller.Controller(spec, arrays, dtype=dtype)


def basis_controller(seed=0, order=4) -> controller.Controller:
    """Embry's basis model with coefficients of a gait-like hip (a strong first harmonic) and random others."""
    rng = np.random.default_rng(seed)
    rows = (2 * order + 1) * 3 * 3
    coef = rng.normal(0, 2.0, (rows, 3)) / np.arange(1, 2 * order + 2).repeat(9)[:, None]
    coef[9:18] += 25.0  # cos 2 pi phase, every speed and incline basis: the hip swings +-25 deg
    spec = add_trained(header("basis", "basis", JOINTS, NORMALISATION), TASKS)
    spec["basis"] = {"fourier_order": order, "speed_degree": 2, "incline_degree": 2, "coef": "coef"}
    return controller.Controller(spec, {"coef": coef})


def random_states(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.02, 0.98, n), rng.uniform(0.6, 1.5, n), rng.uniform(0.82, 1.18, n),
                     rng.uniform(-9.5, 9.5, n)], axis=1)


def finite_difference_jacobian(model, states, steps=(1e-6, 1e-6, 1e-6, 1e-5)) -> np.ndarray:
    out = np.empty((len(states), len(model.rows), 4))
    for k, step in enumerate(steps):
        d = np.zeros(4)
        d[k] = step
        out[:, :, k] = (model(states + d) - model(states - d)) / (2 * step)
    return out


CASES = {"dense": (("dnn",), "linear"), "lstm": (("lstm",), "linear"), "gru": (("gru",), "linear"),
         "bilstm": (("bilstm",), "linear"), "bigru": (("bigru",), "linear"),
         "ensemble": (("lstm", "gru"), "linear"), "periodic": (("bilstm", "dnn"), "periodic")}


@pytest.mark.parametrize("case", list(CASES))
def test_analytic_jacobian_matches_finite_differences(case):
    kinds, encoding = CASES[case]
    gait = keras_controller(kinds, encoding, seed=len(case))
    model = estimator.MeasurementModel(gait, JOINTS, second_step_cycles=2e-5)
    assert model.analytic and model.rows == ("hip_deg", "hip_velocity_deg_s", "knee_deg", "knee_velocity_deg_s",
                                             "ankle_deg", "ankle_velocity_deg_s")
    states = random_states(16)
    values, jac = model.jacobian(states)
    expected = finite_difference_jacobian(model, states)
    np.testing.assert_allclose(values, model(states), rtol=1e-12, atol=1e-10)
    scale = np.abs(expected).max(axis=(0, 2), keepdims=True)  # per row: its own units
    np.testing.assert_allclose(jac / scale, expected / scale, atol=2e-6)
    # the angle is the controller's, clamped; the velocity the controller's own d angle / d phase x rate
    s = states[0]
    np.testing.assert_allclose(values[0, ::2], gait(s[0], s[3], s[2], clamp=True), rtol=1e-9)
    np.testing.assert_allclose(values[0, 1::2], gait.velocity(s[0], s[3], s[2], phase_rate=s[1]), rtol=1e-5)


@pytest.mark.parametrize("kind", ["keras", "basis"])
def test_lagged_velocity_rows_and_their_jacobian(kind):
    """With a velocity lag the velocity rows are the model's at phase - rate x lag (the angle rows unchanged), and
    the Jacobian, analytic or numeric, still matches finite differences (d/d rate now moves that phase too)."""
    gait = keras_controller(("lstm", "gru"), "periodic", seed=9) if kind == "keras" else basis_controller(seed=3)
    step = 2e-5 if kind == "keras" else 1e-4
    plain = estimator.MeasurementModel(gait, JOINTS, second_step_cycles=step)
    lagged = estimator.MeasurementModel(gait, JOINTS, second_step_cycles=step, velocity_lag_s=0.0325)
    assert lagged.analytic == (kind == "keras") and "32.5 ms" in repr(lagged)
    states = random_states(16, seed=6)
    earlier = states.copy()
    earlier[:, 0] = estimator.wrap_phase(states[:, 0] - states[:, 1] * 0.0325)
    np.testing.assert_allclose(lagged(states)[:, ::2], plain(states)[:, ::2], rtol=1e-12)
    np.testing.assert_allclose(lagged(states)[:, 1::2], plain(earlier)[:, 1::2], rtol=1e-10, atol=1e-10)
    assert np.abs(lagged(states)[:, 1::2] - plain(states)[:, 1::2]).max() > 1.0  # deg/s: the lag matters
    values, jac = lagged.jacobian(states)
    fd_steps = (1e-6, 1e-6, 1e-6, 1e-5) if kind == "keras" else (1e-5, 1e-5, 1e-5, 1e-4)
    expected = finite_difference_jacobian(lagged, states, steps=fd_steps)
    np.testing.assert_allclose(values, lagged(states), rtol=1e-12, atol=1e-10)
    scale = np.abs(expected).max(axis=(0, 2), keepdims=True)
    np.testing.assert_allclose(jac / scale, expected / scale, atol=2e-6 if kind == "keras" else 1e-5)
    with pytest.raises(ValueError, match="velocity_lag_s"):
        estimator.MeasurementModel(gait, JOINTS, velocity_lag_s=-0.01)


@pytest.mark.parametrize("kinds", [("dnn",), ("bilstm",), ("bigru",)])
def test_relu_first_derivatives_are_exact(kinds):
    """The study's ReLU layers: wherever the model is smooth around the state (both one-sided differences agree),
    the analytic first derivatives equal the finite differences, and ReLU's zeros are left out of the products
    without changing anything."""
    gait = keras_controller(kinds, "periodic", activation="relu", seed=3, hidden=(32, 96, 8))
    model = estimator.MeasurementModel(gait, ("hip", "knee"))
    states = random_states(40, seed=4)
    _, jac = model.jacobian(states)
    step = 1e-7
    for k in (0, 2, 3):
        d = np.zeros(4)
        d[k] = step
        ahead, here, behind = model(states + d), model(states), model(states - d)
        right, left = (ahead - here) / step, (here - behind) / step
        smooth = np.abs(right - left) <= 1e-5 * (1 + np.abs(right))
        angle = smooth[:, ::2]
        assert angle.mean() > 0.8
        np.testing.assert_allclose(jac[:, ::2, k][angle], ((right + left) / 2)[:, ::2][angle], rtol=1e-5, atol=1e-6)
    dense = estimator.SPARSE_MIN_WIDTH
    try:
        estimator.SPARSE_MIN_WIDTH = 10 ** 9  # every product whole
        whole = estimator.MeasurementModel(gait, ("hip", "knee")).jacobian(states)
    finally:
        estimator.SPARSE_MIN_WIDTH = dense
    np.testing.assert_allclose(model.jacobian(states)[1], whole[1], rtol=1e-9, atol=1e-9)


def test_numeric_jacobian_of_the_basis_model():
    gait = basis_controller()
    model = estimator.MeasurementModel(gait, ("hip", "ankle"), second_step_cycles=1e-4)
    assert not model.analytic
    states = random_states(16, seed=2)
    values, jac = model.jacobian(states)
    expected = finite_difference_jacobian(model, states, steps=(1e-5, 1e-5, 1e-5, 1e-4))
    np.testing.assert_allclose(values, model(states), rtol=1e-12)
    scale = np.abs(expected).max(axis=(0, 2), keepdims=True)
    np.testing.assert_allclose(jac / scale, expected / scale, atol=1e-5)
    s = states[3]
    np.testing.assert_allclose(values[3, 1], gait.velocity(s[0], s[3], s[2], phase_rate=s[1])[0], rtol=1e-9)


def test_float32_pass_agrees_with_float64():
    states = random_states(8, seed=5)
    single = estimator.MeasurementModel(keras_controller(("bilstm",), "periodic", dtype=np.float32), JOINTS)
    double = estimator.MeasurementModel(keras_controller(("bilstm",), "periodic", dtype=np.float64), JOINTS)
    assert single.dtype == np.float32 and double.dtype == np.float64
    (v32, h32), (v64, h64) = single.jacobian(states), double.jacobian(states)
    np.testing.assert_allclose(v32, v64, rtol=1e-4, atol=1e-3)
    scale = np.abs(h64).max(axis=(0, 2), keepdims=True)
    np.testing.assert_allclose(h32 / scale, h64 / scale, atol=1e-4)


def test_clamped_states_use_the_models_derivative_from_inside():
    model = estimator.MeasurementModel(keras_controller(("gru",)), ("hip",))
    inside = np.array([[0.4, 1.0, 1.2, 10.0]])
    outside = np.array([[0.4, 1.0, 1.3, 14.0]])  # beyond the trained range: evaluated at its edge
    np.testing.assert_array_equal(model(outside), model(inside))
    np.testing.assert_array_equal(model.jacobian(outside)[1], model.jacobian(inside)[1])


def test_wrap_phase_error():
    assert estimator.wrap_phase_error(0.02, 0.98) == pytest.approx(0.04)
    assert estimator.wrap_phase_error(0.98, 0.02) == pytest.approx(-0.04)
    errors = estimator.wrap_phase_error(np.random.default_rng(0).uniform(-3, 3, 10000), 0.0)
    assert errors.min() >= -0.5 and errors.max() < 0.5
    assert estimator.wrap_phase_error(0.75, 0.25) == -0.5  # the half-open interval: +0.5 maps to -0.5
    assert estimator.wrap_phase_error(-1e-18, 0.0) < 0.5
    assert estimator.wrap_phase(-1e-18) == 0.0  # -1e-18 % 1 rounds to 1.0


def _filter(model, x0, r=None, rate=(0.4, 1.6), trace=1e6):
    r = np.tile([1.0, 400.0], len(model.joints)) if r is None else r
    return estimator.GaitEKF(model, Q, r, x0, P0, rate, trace)


def _walk(gait, joints, n=600, rate_hz=1.05, speed=1.1, incline=3.0, start=0.0, seed=0, dt=0.01):
    """Truth (n, 4) and noisy measurements (n, m) of a walk that ``gait`` itself generates."""
    model = estimator.MeasurementModel(gait, joints)
    truth = np.stack([(start + rate_hz * dt * np.arange(n)) % 1.0, np.full(n, rate_hz), np.full(n, speed),
                      np.full(n, incline)], axis=1)
    noise = np.random.default_rng(seed).normal(0, 1, (n, len(model.rows))) * np.tile([1.0, 20.0], len(joints))
    return truth, model(truth) + noise


def test_phase_stays_in_a_cycle_and_tracking_crosses_heel_strike():
    gait = basis_controller()
    truth, z = _walk(gait, ("hip",), n=500, start=0.5)
    model = estimator.MeasurementModel(gait, ("hip",))
    ekf = _filter(model, truth[0])
    states = ekf.run(z, 0.01)
    assert states[:, :, 0].min() >= 0.0 and states[:, :, 0].max() < 1.0
    error = estimator.wrap_phase_error(states[:, 0, 0], truth[:, 0])
    crossings = np.flatnonzero(np.diff(truth[:, 0]) < 0) + 1
    assert len(crossings) >= 4
    assert np.abs(error).max() < 0.05                  # tracking all along, heel strikes included
    assert np.abs(np.diff(error)).max() < 0.02          # no jump of about a cycle in the error at the wrap


def test_filter_converges_on_a_synthetic_walk():
    """Measurements generated by a known controller (with noise): from a state 0.3 cycles off, the filter's
    phase is within a few % of the cycle after two strides (RMS), its phase rate within 10 %."""
    for gait, joints in ((basis_controller(seed=1), ("hip",)),
                         (keras_controller(("gru",), "periodic", seed=2), JOINTS)):
        truth, z = _walk(gait, joints, n=800, rate_hz=0.95, speed=1.05, incline=-4.0, seed=3)
        model = estimator.MeasurementModel(gait, joints)
        ekf = _filter(model, [0.3, 1.0, 1.0, 0.0])
        states = ekf.run(z, 0.01)[:, 0]
        later = slice(250, None)
        error = estimator.wrap_phase_error(states[later, 0], truth[later, 0])
        assert np.sqrt(np.mean(error ** 2)) < 0.03, (gait.name, np.sqrt(np.mean(error ** 2)))
        assert np.abs(states[later, 1] - 0.95).mean() < 0.1
        assert ekf.resets.sum() == 0 and ekf.skipped.sum() == 0


def _step_beside_filterpy(filterpy, ekf, z, dt=0.01) -> None:
    """Every step of ``ekf`` (B = 1) against filterpy's ExtendedKalmanFilter from the same x0, P0, Q, R and model."""
    model, d = ekf.model, ekf.dim
    theirs = filterpy.ExtendedKalmanFilter(dim_x=d, dim_z=len(model.rows))
    theirs.x, theirs.P, theirs.R = ekf.x[0][:, None].copy(), ekf.P[0].copy(), np.diag(ekf.r)
    theirs.F = np.eye(d)
    theirs.F[0, 1] = dt  # the phase integrates its rate
    theirs.Q = ekf.process_noise(dt)[0]
    for k in range(len(z)):
        ekf.step(z[k], dt)
        theirs.predict()
        theirs.update(z[k][:, None], lambda x: model.jacobian(x[:, 0])[1][0], lambda x: model(x[:, 0])[0][:, None])
        np.testing.assert_allclose(ekf.x[0], theirs.x[:, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ekf.P[0], theirs.P, rtol=1e-9, atol=1e-14)


def test_steps_equal_filterpy():
    """B = 1, no clipping active: predict and Joseph-form update as filterpy's ExtendedKalmanFilter on the same
    model, Q, R and measurements."""
    filterpy = pytest.importorskip("filterpy.kalman")
    gait = keras_controller(("lstm", "gru"), "periodic", seed=7)
    joints = ("hip", "knee")
    truth, z = _walk(gait, joints, n=12, rate_hz=1.0, speed=1.0, incline=0.0, start=0.1, seed=4)
    model = estimator.MeasurementModel(gait, joints)
    r = np.array([1.0, 300.0, 2.0, 500.0])
    x0 = np.array([0.12, 1.02, 1.01, 0.5])
    ekf = estimator.GaitEKF(model, Q, r, x0, P0, (0.4, 1.6), 1e6)
    _step_beside_filterpy(filterpy, ekf, z)
    assert 0.1 < ekf.x[0, 0] < 0.3  # no wrap, and inside every clip range (else the comparison proves less)


def test_bad_rows_are_skipped_counted_and_never_propagated():
    gait = basis_controller(seed=4)
    truth, z = _walk(gait, JOINTS, n=40, seed=5)
    everything = estimator.MeasurementModel(gait, JOINTS)
    hip = estimator.MeasurementModel(gait, ("hip",))
    r = np.tile([1.0, 400.0], 3)
    both = estimator.GaitEKF(everything, Q, np.tile(r, 1), np.repeat(truth[:1], 2, axis=0), P0, (0.4, 1.6), 1e6)
    alone = estimator.GaitEKF(hip, Q, r[:2], truth[0], P0, (0.4, 1.6), 1e6)
    bad = np.repeat(z[:, None], 2, axis=1)
    bad[::2, 0, 2] = np.nan                                           # knee angle NaN on even samples
    bad[::2, 0, 3] = everything.valid_range[3, 1] + 1.0               # knee velocity above the model's range
    bad[1::2, 0, 2:] = [np.inf, -np.inf, np.nan, 1e9]                 # the other samples: all knee and ankle bad
    bad[::2, 0, 4:] = np.nan
    assert np.all(everything.valid_range[:, 0] < everything.valid_range[:, 1])
    for k in range(len(z)):
        both.step(bad[k], 0.01)
        alone.step(z[k, :2], 0.01)
        np.testing.assert_allclose(both.x[0], alone.x[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(both.P[0], alone.P[0], rtol=1e-12, atol=1e-15)
    assert both.skipped[0].tolist() == [0, 0, 40, 40, 40, 40] and both.skipped[1].sum() == 0
    assert np.isfinite(both.x).all() and np.isfinite(both.P).all()
    # every row bad: the update leaves x and P as the prediction made them
    x, p = both.x.copy(), both.P.copy()
    both.update(np.full((2, 6), np.nan))
    np.testing.assert_array_equal(both.x, x)
    np.testing.assert_array_equal(both.P, p)
    assert both.skipped[1].tolist() == [1] * 6


def test_a_diverging_covariance_resets_with_one_warning():
    model = estimator.MeasurementModel(basis_controller(), ("hip",))
    ekf = estimator.GaitEKF(model, [1e-4, 1e5, 0.016, 40.0], [1.0, 400.0], np.zeros((3, 4)) + [0.2, 1, 1, 0],
                            P0, (0.4, 1.6), divergence_trace=float(np.trace(P0)) + 50.0)
    with pytest.warns(RuntimeWarning, match="covariance reset") as caught:
        ekf.run(np.full((5, 3, 2), np.nan), 0.01)  # the rate's huge Q blows the trace up at once
    assert len(caught) == 1
    assert ekf.resets.tolist() == [5, 5, 5]
    assert np.trace(ekf.P, axis1=1, axis2=2).max() <= ekf.divergence_trace
    ekf = _filter(model, [0.2, 1, 1, 0])
    ekf.P[0, 0, 0] = np.inf
    with pytest.warns(RuntimeWarning):
        ekf.update(model(ekf.x))
    np.testing.assert_array_equal(ekf.P[0], P0)
    assert ekf.resets.tolist() == [1]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ekf.step(model(ekf.x), 0.01)  # a healthy step warns nothing
    assert ekf.resets.tolist() == [1]


def test_reset_sets_the_chosen_filters_only():
    model = estimator.MeasurementModel(basis_controller(), ("hip",))
    ekf = _filter(model, np.array([[0.1, 1, 1, 0], [0.2, 1, 1, 0], [0.3, 1, 1, 0]], float))
    ekf.P *= 0.5
    ekf.reset(np.array([False, True, False]), np.array([0.7, 5.0, 2.0, -30.0]), P0 * 2)
    np.testing.assert_allclose(ekf.x[1], [0.7, 1.6, 1.2, -10.0])   # clipped to the rate and trained ranges
    np.testing.assert_array_equal(ekf.P[1], P0 * 2)
    np.testing.assert_array_equal(ekf.P[0], P0 * 0.5)
    assert ekf.x[0, 0] == 0.1 and ekf.resets.sum() == 0
    ekf.reset(np.array([True, False, False]), np.array([-1e-18, 1.0, 1.0, 0.0]))  # -1e-18 % 1 rounds to 1.0
    assert 0.0 <= ekf.x[0, 0] < 1.0
    np.testing.assert_array_equal(ekf.P[0], P0)


def test_process_noise_is_the_exact_discretisation():
    """Q = integral over dt of F(t) Qc F(t)^T, F(t) the phase integrating its rate, by quadrature."""
    model = estimator.MeasurementModel(basis_controller(), ("hip",))
    ekf = _filter(model, [0.1, 1, 1, 0])
    dt = 0.25
    t = (np.arange(20000) + 0.5) / 20000 * dt
    flow = np.zeros((len(t), 4, 4))
    flow[:] = np.eye(4)
    flow[:, 0, 1] = t
    expected = np.einsum("tij,jk,tlk->il", flow, np.diag(Q), flow) * (dt / len(t))
    np.testing.assert_allclose(ekf.process_noise(dt)[0], expected, rtol=1e-6, atol=1e-12)


def test_settings_are_checked():
    model = estimator.MeasurementModel(basis_controller(), ("hip",))
    with pytest.raises(ValueError, match="measurement_r"):
        estimator.GaitEKF(model, Q, [1.0], [0, 1, 1, 0], P0, (0.4, 1.6), 1e6)
    with pytest.raises(ValueError, match="phase_rate_range_hz"):
        estimator.GaitEKF(model, Q, [1.0, 1.0], [0, 1, 1, 0], P0, (1.6, 0.4), 1e6)
    with pytest.raises(ValueError, match="joints"):
        estimator.MeasurementModel(basis_controller(), ("elbow",))
    with pytest.raises(ValueError, match=r"z: expected \(1, 2\)"):
        _filter(model, [0, 1, 1, 0]).update(np.zeros(3))


def test_valid_range_holds_what_the_model_predicts():
    model = estimator.MeasurementModel(keras_controller(("bigru",), "periodic"), JOINTS, phase_rate_range_hz=(0.4, 1.6))
    predicted = model(random_states(500, seed=8) * [1, 1, 1, 1])
    inside = (predicted >= model.valid_range[:, 0]) & (predicted <= model.valid_range[:, 1])
    assert inside.all()
    assert np.isinf(estimator.MeasurementModel(basis_controller(), ("hip",)).valid_range[1]).all()


def test_causal_velocity():
    fs, cutoff = 100.0, 8.0
    t = np.arange(3000) / fs
    angle = 30 * np.sin(2 * np.pi * t)
    for order in (1, 2):
        differentiator = estimator.CausalVelocity(fs, cutoff, order)
        velocity = differentiator(angle)
        # at 1 Hz (far under the cutoff) it is the derivative
        assert np.abs(velocity[500:]).max() == pytest.approx(60 * np.pi, rel=0.02)
        # streaming: two calls give what one call does; reset starts afresh
        differentiator.reset()
        np.testing.assert_array_equal(np.concatenate([differentiator(angle[:777]), differentiator(angle[777:])]),
                                      velocity)
        differentiator.reset()
        np.testing.assert_array_equal(differentiator(angle[:50]), velocity[:50])
        # causal: a change at sample k moves nothing before k
        bumped = angle.copy()
        bumped[1500] += 5.0
        changed = np.flatnonzero(estimator.CausalVelocity(fs, cutoff, order)(bumped) != velocity)
        assert changed.min() == 1500
        # noise gain: the output variance per unit input variance
        noise = np.random.default_rng(order).normal(0, 1, 400_000)
        measured = np.var(estimator.CausalVelocity(fs, cutoff, order)(noise)[200:])
        assert differentiator.noise_gain() == pytest.approx(measured, rel=0.02)
        # its lag: the velocity at 1 Hz is the derivative lag_s earlier, to 1 % of its amplitude (10 % without)
        derivative = 60 * np.pi * np.cos(2 * np.pi * (t - differentiator.lag_s))
        assert np.abs(velocity[500:] - derivative[500:]).max() < 0.01 * 60 * np.pi
        assert np.abs(velocity[500:] - 60 * np.pi * np.cos(2 * np.pi * t[500:])).max() > 0.1 * 60 * np.pi
    assert estimator.CausalVelocity(fs, 4.0).noise_gain() < estimator.CausalVelocity(fs, 8.0).noise_gain()
    with pytest.raises(ValueError, match="cutoff_hz"):
        estimator.CausalVelocity(fs, 60.0)


def test_imports_nothing_but_numpy():
    import ast
    from pathlib import Path

    tree = ast.parse(Path(estimator.__file__).read_text())
    names = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
             for alias in node.names}
    names |= {node.module.split(".")[0] for node in ast.walk(tree)
              if isinstance(node, ast.ImportFrom) and node.module and node.level == 0}
    assert names <= {"numpy", "math", "warnings", "__future__"}, names


def test_offset_states_enter_only_their_own_angle_row():
    """With offsets, state k >= 4 is joint k - 4's offset: it adds to that angle row, nothing else (its Jacobian
    column is exactly 1 there and 0 elsewhere); the rest is the model without offsets."""
    gait = keras_controller(("gru",), "periodic", seed=5)
    plain = estimator.MeasurementModel(gait, ("hip", "knee"))
    model = estimator.MeasurementModel(gait, ("hip", "knee"), offsets=True)
    assert model.state_names[4:] == ("hip_offset_deg", "knee_offset_deg") and model.n_state == 6
    states = random_states(8)
    offsets = np.random.default_rng(2).normal(0, 5, (8, 2))
    with_offsets = np.concatenate([states, offsets], axis=1)
    values, jac = model.jacobian(with_offsets)
    plain_values, plain_jac = plain.jacobian(states)
    np.testing.assert_allclose(values[:, ::2], plain_values[:, ::2] + offsets, rtol=1e-12)
    np.testing.assert_allclose(values[:, 1::2], plain_values[:, 1::2], rtol=1e-12)
    np.testing.assert_array_equal(jac[:, :, :4], plain_jac)
    np.testing.assert_array_equal(jac[:, :, 4:], np.broadcast_to([[1, 0], [0, 0], [0, 1], [0, 0]], (8, 4, 2)))
    with pytest.raises(ValueError, match=r"expected \(B, 6\)"):
        model(states)


def test_steps_with_offsets_equal_filterpy():
    filterpy = pytest.importorskip("filterpy.kalman")
    gait = keras_controller(("bigru",), "linear", seed=8)
    model = estimator.MeasurementModel(gait, ("hip",), offsets=True)
    truth, z = _walk(gait, ("hip",), n=12, rate_hz=1.0, speed=1.0, incline=0.0, start=0.1, seed=6)
    z[:, 0] += 4.0                                               # the person's hip: 4 deg above the model's
    q = np.array([*Q, 0.5])
    p0 = np.diag([0.3, 0.3, 0.2, 5.0, 5.0]) ** 2
    x0 = np.array([0.12, 1.02, 1.01, 0.5, 0.0])
    ekf = estimator.GaitEKF(model, q, [1.0, 300.0], x0, p0, (0.4, 1.6), 1e6, offset_limit_deg=20.0)
    _step_beside_filterpy(filterpy, ekf, z)
    assert ekf.x[0, 4] > 0.5  # the offset state took up part of the 4 deg


def test_an_offset_state_keeps_phase_where_a_person_differs_by_a_constant():
    """A walk the model generates, its hip 6 deg higher: with an offset state the phase is tracked and the offset
    found; without one the filter must explain the 6 deg with the incline and phase, and the offset clip holds."""
    gait = basis_controller(seed=1)
    truth, z = _walk(gait, ("hip",), n=900, rate_hz=0.95, speed=1.05, incline=-4.0, seed=3)
    z[:, 0] += 6.0
    plain = _filter(estimator.MeasurementModel(gait, ("hip",)), [0.3, 1.0, 1.0, 0.0])
    model = estimator.MeasurementModel(gait, ("hip",), offsets=True)
    p0 = np.diag([0.3, 0.3, 0.2, 5.0, 5.0]) ** 2
    offset = estimator.GaitEKF(model, [*Q, 0.4], [1.0, 400.0], [0.3, 1.0, 1.0, 0.0, 0.0], p0, (0.4, 1.6), 1e6,
                               offset_limit_deg=10.0)
    later = slice(300, None)
    errors = {}
    for name, ekf in (("plain", plain), ("offset", offset)):
        states = ekf.run(z, 0.01)[:, 0]
        error = estimator.wrap_phase_error(states[later, 0], truth[later, 0])
        errors[name] = float(np.sqrt(np.mean(error ** 2)))
        assert np.all(np.abs(states[:, 4:]) <= 10.0)
    assert errors["offset"] < 0.03 and errors["offset"] < errors["plain"], errors
    assert abs(states[later, 4].mean() - 6.0) < 2.0
