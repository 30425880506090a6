"""The walk tab's online estimate: phase, phase rate, speed and incline estimated along a walk by the EKF of
``gaitlib.deploy.estimator`` with the chosen controller as its measurement model, against the walk's truth.

The walk is the synthetic ramp walk through the controller itself (its truth exact), or a recorded walk of the
study's data file (``gaitlib.data.continuous``; its truth from the heel strikes). The filter sees what a sensor
gives: the walk's angles plus the IMU noise of params/estimation.yaml, and velocities from the causal filter there.
Q follows params' rule; R is the IMU noise plus the model's residuals on its training tasks, by the study part's
rule (``study_residuals``, from ``gaitlib.evaluation.estimation``) or, without the strides, on the targets' means
(``model_residuals``). The RMSEs cover what the study scores: the 2nd heel strike to the last.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from gaitlib.deploy import estimator
from gaitlib.deploy.walking import continuous_walk, walk_inputs
from gaitlib.evaluation.estimation import (
    Settings,
    build_filter,
    load_settings,
    measurement_model,
    stride_residuals,
    training_strides,
)

TRUTH_COLUMNS = ("phase", "phase_rate_hz", "speed_mps", "incline_deg")  # the filter's state, in its order


def model_residuals(controller, targets) -> tuple[np.ndarray, np.ndarray]:
    """The controller's RMS residuals per joint on its own training tasks (against the targets' inter-subject
    mean): angles (J,) in deg, and velocities (J,) in deg/s at one stride per second."""
    phase = targets.phase
    angle_sq, velocity_sq = [], []
    for speed, incline in controller.train_tasks:
        mean = targets.mean[targets.index((speed, incline))]
        angle_sq.append((controller(phase, incline, speed) - mean) ** 2)
        data_velocity = np.gradient(mean, phase, axis=0)
        velocity_sq.append((controller.velocity(phase, incline, speed) - data_velocity) ** 2)
    if not angle_sq:
        raise ValueError(f"{controller.source}: no training task recorded: its residuals cannot be measured")
    return np.sqrt(np.mean(angle_sq, axis=(0, 1))), np.sqrt(np.mean(velocity_sq, axis=(0, 1)))


def study_residuals(controller, gait, params_dir: Path | str) -> tuple[np.ndarray, np.ndarray] | None:
    """The study part's residuals (``gaitlib.evaluation.estimation.stride_residuals``: the controller against
    every subject's strides at its training tasks, the velocity as the causal filter measures it, its lag
    included), as RMS per joint: angles (J,) in deg, velocities (J,) in deg/s."""
    settings = load_settings(params_dir)
    joints = tuple(controller.joints)
    strides = training_strides(gait, list(gait.subjects), list(controller.train_tasks), joints)
    angle_sq, velocity_sq = stride_residuals(controller, strides, joints, settings, settings.velocity_filter)
    return np.sqrt(angle_sq), np.sqrt(velocity_sq)


def measurement_r(rows: tuple[str, ...], settings: Settings, joints: tuple[str, ...],
                  residuals: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(m,) variances of ``rows`` (``MeasurementModel.rows``): the IMU's noise (through the causal velocity
    filter for a velocity) plus the model's own squared RMS residual on its training tasks (``study_residuals``,
    the study's rule, else ``model_residuals``)."""
    angle_rms, velocity_rms = residuals
    noise_sq = settings.angle_noise_deg ** 2
    gain = settings.velocity_filter().noise_gain()
    variances = []
    for row in rows:
        joint, _, kind = row.partition("_")
        if joint not in joints or kind not in ("deg", "velocity_deg_s"):
            raise ValueError(f"measurement row {row!r}: expected <joint>_deg or <joint>_velocity_deg_s of "
                             f"{', '.join(joints)}")
        j = joints.index(joint)
        variances.append(noise_sq + angle_rms[j] ** 2 if kind == "deg" else noise_sq * gain + velocity_rms[j] ** 2)
    return np.array(variances)


@dataclass
class WalkTruth:
    """A walk as the filter meets it: each joint's angle (without the sensor's noise) and the true state."""

    label: str
    time_s: np.ndarray                  # (N,)
    angles_deg: dict[str, np.ndarray]   # joint -> (N,)
    truth: pd.DataFrame                 # time_s and TRUTH_COLUMNS (NaN where unknown: a recording's ends)
    heel_strikes: np.ndarray            # (K,) sample indices
    synthetic: bool


def synthetic_walk(controller, strides: int, sample_rate_hz: float) -> WalkTruth:
    """F7's ramp walk (speed and incline over the trained range and back, one stride per second) through the
    controller itself, sampled as the sensor is: the truth is exact."""
    inputs = walk_inputs(strides, samples_per_stride=int(round(sample_rate_hz)),
                         speed_mps=controller.trained_ranges["speed_mps"],
                         incline_deg=controller.trained_ranges["incline_deg"])
    walk = continuous_walk(controller, inputs)
    truth = inputs[["time_s", "phase", "stride_rate_hz", "speed_mps", "incline_deg"]].rename(
        columns={"stride_rate_hz": "phase_rate_hz"})
    strikes = np.concatenate([[0], np.flatnonzero(np.diff(inputs["stride"].to_numpy())) + 1])  # it starts on one
    return WalkTruth("synthetic ramp walk", inputs["time_s"].to_numpy(),
                     {joint: walk[joint].to_numpy() for joint in controller.joints}, truth, strikes, True)


def recorded_walk(walk) -> WalkTruth:
    """A recorded walk (``gaitlib.data.continuous.Walk``): its angles, and its truth from its heel strikes."""
    truth = walk.truth()
    return WalkTruth(walk_label(walk), np.asarray(walk.time_s, float),
                     {joint: np.asarray(values, float) for joint, values in walk.angles_deg.items()},
                     truth, np.asarray(walk.heel_strikes, int), False)


def walk_label(walk) -> str:
    kind = "ramped" if walk.ramped else "constant"
    return f"{walk.subject} {walk.trial} ({kind}, {walk.side} side)"


@dataclass
class Estimate:
    """The filter's run along one walk, its truth and its errors."""

    walk: WalkTruth
    measurement_set: str
    rows: tuple[str, ...]
    measured: dict[str, np.ndarray]      # row -> (N,) what the filter saw (angles with noise, causal velocities)
    states: np.ndarray                   # (N, n) after each update: TRUTH_COLUMNS' order, then any offsets
    phase_error: np.ndarray              # (N,) cycles, wrapped; NaN where the truth is unknown
    scored: slice                        # the samples the RMSEs cover (``scored_samples``)
    rmse: dict[str, float]               # phase_pct (of the cycle), speed_mps, incline_deg
    skipped: np.ndarray                  # (m,) measurements skipped (NaN or outside the model's range)
    resets: int                          # covariance resets
    measurement_r: np.ndarray            # (m,) the variances used
    process_q: np.ndarray                # (4,)
    filter_seconds: float
    analytic: bool
    r_source: str = ""                   # where R's residuals came from, for the caption

    def truth_states(self) -> np.ndarray:
        return self.walk.truth[list(TRUTH_COLUMNS)].to_numpy(dtype=float)

    def caption(self) -> str:
        """Two lines: the RMSEs, then the filter's cost, anything skipped or reset, and where R came from."""
        r = self.rmse
        skipped = int(self.skipped.sum())
        extra = (f"; {skipped} measurement(s) skipped" if skipped else "") + (
            f"; {self.resets} covariance reset(s)" if self.resets else "") + (
            f"; R: IMU noise + residuals on {self.r_source}" if self.r_source else "")
        joints = ", ".join(dict.fromkeys(row.partition("_")[0] for row in self.rows))
        return (f"EKF measuring {joints} (angle and causal velocity each): RMSE phase {r['phase_pct']:.1f} % of "
                f"the cycle, speed {r['speed_mps']:.3f} m/s, incline {r['incline_deg']:.2f} deg (2nd heel strike to "
                f"the last, shaded)\n{len(self.states)} filter steps in {self.filter_seconds * 1e3:.0f} ms{extra}")


def scored_samples(heel_strikes: np.ndarray) -> slice:
    """The samples a walk's RMSEs cover, as the study part scores them: from its second heel strike (the first
    stride is the filter's convergence from its initial state) to its last; none with fewer than three."""
    strikes = np.asarray(heel_strikes, dtype=int)
    return slice(int(strikes[1]), int(strikes[-1]) + 1) if len(strikes) >= 3 else slice(0, 0)


def _rms(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite ** 2))) if finite.size else float("nan")


def estimate_walk(controller, walk: WalkTruth, measurement_set: str, settings: Settings,
                  residuals: tuple[np.ndarray, np.ndarray], r_source: str = "") -> Estimate:
    """Run the EKF along ``walk`` with ``controller`` as measurement model, measuring the joints of
    ``measurement_set`` (params/estimation.yaml ``measurement_sets``)."""
    if measurement_set not in settings.measurement_sets:
        raise ValueError(f"{settings.path}: no measurement set {measurement_set!r} (measurement_sets: "
                         f"{', '.join(settings.measurement_sets)})")
    joints = tuple(controller.joints)
    measured_joints = settings.measurement_sets[measurement_set]
    missing = [j for j in measured_joints if j not in joints or j not in walk.angles_deg]
    if missing:
        raise ValueError(f"{settings.path}: measurement set {measurement_set!r} measures {missing}, which the "
                         f"model ({', '.join(joints)}) or the walk ({', '.join(walk.angles_deg)}) lacks")
    n = len(walk.time_s)
    # one draw for every joint the model has, whatever is measured: the hip's noise is the same in either set
    noise = np.random.default_rng(settings.imu_seed).normal(0.0, settings.angle_noise_deg, (n, len(joints)))
    angles = np.stack([walk.angles_deg[j] for j in joints], axis=1) + noise
    velocities = settings.velocity_filter()(angles)
    series = {f"{j}_deg": angles[:, k] for k, j in enumerate(joints)}
    series |= {f"{j}_velocity_deg_s": velocities[:, k] for k, j in enumerate(joints)}
    model = measurement_model(controller, measured_joints, settings)
    unknown = [row for row in model.rows if row not in series]
    if unknown:
        raise ValueError(f"MeasurementModel rows {unknown}: not <joint>_deg or <joint>_velocity_deg_s")
    z = np.stack([series[row] for row in model.rows], axis=1)[:, None, :]  # (N, 1, m): one filter
    r = measurement_r(model.rows, settings, joints, residuals)
    ekf = build_filter(controller, measured_joints, settings, r, batch=1, model=model)
    q = ekf.q
    dt_s = float(np.median(np.diff(walk.time_s))) if n > 1 else 1.0 / settings.sample_rate_hz
    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):  # one filter's small products: more BLAS threads only wait
        states = np.asarray(ekf.run(z, dt_s))[:, 0, :]
    seconds = time.perf_counter() - start
    truth = walk.truth[list(TRUTH_COLUMNS)].to_numpy(dtype=float)
    phase_error = np.asarray(estimator.wrap_phase_error(states[:, 0], truth[:, 0]), dtype=float)
    phase_error[~np.isfinite(truth[:, 0])] = np.nan
    scored = scored_samples(walk.heel_strikes)
    rmse = {"phase_pct": 100.0 * _rms(phase_error[scored]), "speed_mps": _rms((states[:, 2] - truth[:, 2])[scored]),
            "incline_deg": _rms((states[:, 3] - truth[:, 3])[scored])}
    return Estimate(walk, measurement_set, tuple(model.rows), {row: series[row] for row in model.rows}, states,
                    phase_error, scored, rmse, np.asarray(ekf.skipped)[0], int(np.asarray(ekf.resets)[0]), r, q,
                    seconds, bool(model.analytic), r_source)
