"""Relocking (gaitlib.deploy.relock): a filter lost on a wrong branch finds its gait again from its own window of
measurements, a filter that tracks is left alone, an outside reset forgets the window, and bad settings are named.
Walks are drawn from the measurement model's own controller (no training, no TensorFlow)."""

from __future__ import annotations

import numpy as np
import pytest
from test_estimator import P0, basis_controller, keras_controller

from gaitlib.deploy import estimator
from gaitlib.deploy.relock import RelockSettings

Q_SLOW = [1e-4, 1.44e-3, 1.6e-4, 0.4]   # the walks here keep their rate, speed and incline


def _walk(gait, n=1500, rate_hz=0.9, speed=0.9, incline=-6.0, seed=0, dt=0.01, lag_s=0.0):
    model = estimator.MeasurementModel(gait, ("hip",), velocity_lag_s=lag_s)
    truth = np.stack([(0.1 + rate_hz * dt * np.arange(n)) % 1.0, np.full(n, rate_hz), np.full(n, speed),
                      np.full(n, incline)], axis=1)
    noise = np.random.default_rng(seed).normal(0, 1, (n, 2)) * [1.0, 10.0]
    return model, truth, model(truth) + noise


def _filters(model, x0, relock: RelockSettings | None, p0=P0):
    return estimator.GaitEKF(model, Q_SLOW, [4.0, 400.0], x0, p0, (0.4, 1.6), 1e6, relock=relock)


# confidently wrong: half a cycle off, the phase rate at the floor, the incline at the wrong clip, a small covariance
LOST = [0.6, 0.4, 1.3, 10.0]
P_SMALL = np.diag([0.01, 0.01, 0.01, 0.1]) ** 2


def _recovered_at(states, truth, tolerance=0.03) -> int:
    """The first sample from which the phase stays within ``tolerance`` of the truth (len: never)."""
    bad = np.flatnonzero(np.abs(estimator.wrap_phase_error(states[:, 0], truth[:, 0])) > tolerance)
    return int(bad.max()) + 1 if len(bad) else 0


@pytest.mark.parametrize("kind", ["basis", "keras"])
def test_a_lost_filter_relocks_and_a_tracking_one_is_left_alone(kind):
    gait = basis_controller(seed=5) if kind == "basis" else keras_controller(("gru",), "periodic", seed=4)
    model, truth, z = _walk(gait, lag_s=0.03)
    x0 = np.array([LOST, truth[0]])  # filter 0 lost, filter 1 starts on the truth
    both = np.repeat(z[:, None], 2, axis=1)
    plain = _filters(model, x0, None, P_SMALL).run(both, 0.01)
    relocking = _filters(model, x0, RelockSettings(), P_SMALL)
    states = relocking.run(both, 0.01)
    found = _recovered_at(states[:, 0], truth)
    assert found <= 300 and relocking.relocks[0] >= 1, (found, relocking.relocks)   # within 3 s (3 strides)
    assert found < _recovered_at(plain[:, 0], truth)        # sooner than the filter finds its way alone
    if kind == "keras":
        assert _recovered_at(plain[:, 0], truth) == len(truth)  # which this one never does
    assert relocking.relocks[1] == 0                         # the tracking filter never moved by it
    np.testing.assert_array_equal(states[:, 1], plain[:, 1])
    assert "relocking" in repr(relocking)


def test_an_outside_reset_forgets_the_window():
    model, truth, z = _walk(keras_controller(("gru",), "periodic", seed=4))
    ekf = _filters(model, truth[0], RelockSettings())
    ekf.run(z[:300], 0.01)
    assert ekf.relock._filled[0] > 0 and ekf.relocks[0] == 0
    ekf.reset(np.array([True]), np.array(LOST), P_SMALL)
    assert ekf.relock._filled[0] == 0 and np.isnan(ekf.relock._z[:, 0]).all()
    # what follows is judged on what it measures after the reset: no relock before half a window is in
    ekf.run(z[300:340], 0.01)
    assert ekf.relocks[0] == 0
    states = ekf.run(z[340:900], 0.01)
    assert ekf.relocks[0] >= 1
    assert _recovered_at(states[:, 0], truth[340:900]) <= 200


def test_skipped_rows_never_enter_the_window():
    model, truth, z = _walk(basis_controller(seed=5), n=400)
    z[::3, 0] = np.nan
    z[1::7, 1] = 1e6  # outside the model's range
    ekf = _filters(model, truth[0], RelockSettings(decimate=1))
    ekf.run(z, 0.01)
    kept = ekf.relock._z[:, 0]
    assert np.isfinite(kept).any() and np.nanmax(np.abs(kept[:, 1])) < 1e5
    assert np.isfinite(ekf.x).all()


@pytest.mark.parametrize("bad, key", [({"window_s": 0}, "window_s"), ({"decimate": 0}, "decimate"),
                                      ({"phases": 4}, "phases"), ({"ratio": -1}, "ratio"),
                                      ({"sd": (0.1, 0.1)}, "sd")])
def test_settings_are_checked(bad, key):
    with pytest.raises(ValueError, match=f"relock.{key}"):
        RelockSettings(**bad)
