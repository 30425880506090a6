"""Online estimation scored (docs/estimation.md): any controller as the measurement model of the EKF
(``gaitlib.deploy.estimator``) run over continuous walks, against the walks' truth.

* **R** from the model's own residuals on its training strides: per joint, the mean square over the strides and
  their 150 phase points of stride angle minus the model's prediction at the stride's task (its variance about
  zero: a bias the model keeps on its own training data is error the filter must absorb as well), plus the IMU's
  angle noise variance; the velocity row the same on the strides' velocity at a nominal phase rate
  (``initial.state``'s) as the causal differentiator measures it, against the model's phase rate x d angle / d phase
  read where the measurement model reads it (at phase - rate x the differentiator's lag, ``CausalVelocity.lag_s``,
  with ``velocity_filter.lag_modelled``; else at the phase, the lag left in R), plus the IMU noise through the
  differentiator (``CausalVelocity.noise_gain``).
* **Q**: a random-walk state crosses its range in ``cross_s`` seconds at one SD, q = range^2 / cross_s (the phase
  rate's range from ``phase_rate_hz``, speed's and incline's the model's trained range); phase has its own q.
* **Offsets** (``offsets`` in params/estimation.yaml; absent: none): one more state per measured joint, the person's
  angle minus the model's (deg), starting at 0 with SD ``sd_deg``, clipped to +- ``limit_deg``, a random walk
  whose range is +- ``sd_deg`` (q = (2 sd_deg)^2 / ``cross_s``). A kidnap resets them to 0.
* **Measurements**: each joint's angle plus white IMU noise (``imu``: the same draw for every model, so models are
  compared on the same measurements), and its velocity from ``CausalVelocity`` on that noisy angle.
* **Metrics** over the samples from the walk's second heel strike to its last (the first stride is left out: the
  filter converges from its initial state there): phase RMSE in % of the gait cycle (the wrapped error), speed
  RMSE (m/s), incline RMSE (deg).
* **Kidnap** (the anchor's robustness test): in the walk's ``kidnap.stride``-th stride, at a uniform fraction
  ``kidnap.at`` of it, the state is reset to phase U(0, 1), phase rate U(``kidnap.phase_rate_hz``), speed and
  incline uniform over the model's trained range, its covariance to the initial one; it has recovered within k
  strides when every sample from the same fraction of the k-th stride after on, to the walk's last heel strike, is
  within ``phase_tolerance`` (cycles) in phase and ``incline_tolerance_deg`` in incline of the same filter's run
  without the reset.

Every walk of a subject and each of its kidnap trials is one filter of one batch (B = walks x (1 + trials)),
stepped in lockstep. NumPy and pandas only.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from gaitlib.common.params_files import load_yaml
from gaitlib.common.validation import ParamsError

PARAMS_FILE = "estimation.yaml"
METRICS = ("phase_rmse_pct", "speed_rmse_mps", "incline_rmse_deg")
N_PHASE = 150  # samples per stride of the data's strides (sample i at phase i / 149)


@dataclass(frozen=True)
class Kidnap:
    stride: int                       # the reset falls in this stride of the walk (1: the first)
    at: tuple[float, float]           # ... at a uniform fraction of it
    phase_rate_hz: tuple[float, float]
    recover_strides: tuple[int, ...]
    phase_tolerance: float            # cycles
    incline_tolerance_deg: float
    seed: int


@dataclass(frozen=True)
class Offsets:
    sd_deg: float                     # the offsets' initial SD
    limit_deg: float                  # clipped to +- this
    cross_s: float                    # q = (2 sd_deg)^2 / cross_s


@dataclass(frozen=True)
class Sizes:
    """How much of the part a profile runs (``profiles`` in params/estimation.yaml); None: all."""

    subjects: int | None
    walks: int | None
    kidnap_trials: int
    measurement_sets: tuple[str, ...]
    samples: int | None = None   # each walk cut to its first this many samples (its heel strikes before them)
    seeds: int | None = None     # a learned model's first this many seeds


@dataclass(frozen=True)
class Settings:
    """params/estimation.yaml, checked."""

    path: Path
    sample_rate_hz: float
    measurement_sets: dict[str, tuple[str, ...]]
    angle_noise_deg: float
    imu_seed: int
    cutoff_hz: float
    phase_rate_hz: tuple[float, float]
    phase_q: float
    cross_s: dict[str, float]
    initial_state: np.ndarray  # (4,) phase, phase rate (1/s), speed (m/s), incline (deg)
    initial_sd: np.ndarray     # (4,)
    divergence_trace: float
    kidnap: Kidnap
    profiles: dict[str, Sizes]
    offsets: Offsets | None = None   # an offset state per measured angle; None: none
    velocity_lag_modelled: bool = True  # the velocity rows read at phase - rate x the differentiator's lag
    relock: Any = None                  # gaitlib.deploy.relock.RelockSettings; None: no relocking

    def velocity_filter(self):
        """A fresh ``CausalVelocity``: how the walks' velocities are measured."""
        from gaitlib.deploy.estimator import CausalVelocity

        return CausalVelocity(self.sample_rate_hz, self.cutoff_hz)

    @property
    def velocity_lag_s(self) -> float:
        """The lag the measurement model gives the velocity rows: the differentiator's, or 0 when not modelled."""
        return self.velocity_filter().lag_s if self.velocity_lag_modelled else 0.0

    def sizes(self, profile: str) -> Sizes:
        if profile not in self.profiles:
            raise ParamsError(f"{self.path}: profiles: no entry for profile {profile!r} "
                              f"(entries: {', '.join(self.profiles)})")
        return self.profiles[profile]

    def record(self) -> dict[str, Any]:
        """What a result's params.yaml records of the settings (the file's content, as read)."""
        return load_yaml(self.path)


def _number(block: dict, key: str, where: str, positive: bool = True) -> float:
    value = block.get(key) if isinstance(block, dict) else None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (positive and not value > 0):
        raise ParamsError(f"{where}.{key}={value!r}: expected a {'positive ' if positive else ''}number")
    return float(value)


def _flag(block: dict, key: str, where: str) -> bool:
    value = (block or {}).get(key)
    if not isinstance(value, bool):
        raise ParamsError(f"{where}.{key}={value!r}: expected true or false")
    return value


def _integer(block: dict, key: str, where: str, low: int = 0) -> int:
    value = block.get(key) if isinstance(block, dict) else None
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ParamsError(f"{where}.{key}={value!r}: expected an integer >= {low}")
    return int(value)


def _pair(block: dict, key: str, where: str) -> tuple[float, float]:
    value = block.get(key) if isinstance(block, dict) else None
    if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)
            and value[0] < value[1]):
        raise ParamsError(f"{where}.{key}={value!r}: expected [low, high] with low < high")
    return float(value[0]), float(value[1])


def _count_or_all(block: dict, key: str, where: str) -> int | None:
    value = block.get(key)
    if value == "all":
        return None
    return _integer(block, key, where, low=1)


def load_settings(params_dir: Path | str) -> Settings:
    """params/estimation.yaml of this params folder; ParamsError naming the file and key at fault."""
    path = Path(params_dir) / PARAMS_FILE
    raw = load_yaml(path)
    where = str(path)
    sets = raw.get("measurement_sets")
    if not isinstance(sets, dict) or not sets or not all(isinstance(v, list) and v for v in sets.values()):
        raise ParamsError(f"{where}: measurement_sets={sets!r}: expected a mapping of names to lists of joints")
    imu, velocity, noise = raw.get("imu"), raw.get("velocity_filter"), raw.get("process_noise")
    initial, kidnap, profiles = raw.get("initial"), raw.get("kidnap"), raw.get("profiles")
    cross = (noise or {}).get("cross_s")
    if not isinstance(cross, dict) or set(cross) != {"phase_rate_hz", "speed_mps", "incline_deg"}:
        raise ParamsError(f"{where}: process_noise.cross_s={cross!r}: expected phase_rate_hz, speed_mps and "
                          "incline_deg")
    state, sd = (initial or {}).get("state"), (initial or {}).get("sd")
    for key, value in (("state", state), ("sd", sd)):
        if not (isinstance(value, list) and len(value) == 4):
            raise ParamsError(f"{where}: initial.{key}={value!r}: expected 4 numbers (phase, phase rate, speed, "
                              "incline)")
    recover = (kidnap or {}).get("recover_strides")
    if not (isinstance(recover, list) and recover and all(isinstance(k, int) and k >= 1 for k in recover)):
        raise ParamsError(f"{where}: kidnap.recover_strides={recover!r}: expected integers >= 1")
    if not isinstance(profiles, dict) or not profiles:
        raise ParamsError(f"{where}: profiles={profiles!r}: expected a mapping of profile names to sizes")
    sizes = {}
    for name, block in profiles.items():
        at = f"{where}: profiles.{name}"
        chosen = (block or {}).get("measurement_sets")
        if not (isinstance(chosen, list) and chosen and set(chosen) <= set(sets)):
            raise ParamsError(f"{at}.measurement_sets={chosen!r}: expected a list of {', '.join(sets)}")
        sizes[name] = Sizes(_count_or_all(block, "subjects", at), _count_or_all(block, "walks", at),
                            _integer(block, "kidnap_trials", at), tuple(chosen),
                            _count_or_all({"samples": "all", **block}, "samples", at),
                            _count_or_all({"seeds": "all", **block}, "seeds", at))
    k_at = f"{where}: kidnap"
    offsets = raw.get("offsets")
    if offsets is not None:
        o_at = f"{where}: offsets"
        offsets = Offsets(_number(offsets, "sd_deg", o_at), _number(offsets, "limit_deg", o_at),
                          _number(offsets, "cross_s", o_at))
    relock = raw.get("relock")
    if relock is not None:
        relock = _relock_settings(relock, f"{where}: relock")
    return Settings(
        path=path, sample_rate_hz=_number(raw, "sample_rate_hz", where),
        measurement_sets={name: tuple(joints) for name, joints in sets.items()},
        angle_noise_deg=_number(imu, "angle_noise_deg", f"{where}: imu", positive=False),
        imu_seed=_integer(imu, "seed", f"{where}: imu"),
        cutoff_hz=_number(velocity, "cutoff_hz", f"{where}: velocity_filter"),
        phase_rate_hz=_pair(raw, "phase_rate_hz", where),
        phase_q=_number(noise, "phase", f"{where}: process_noise"),
        cross_s={key: _number(cross, key, f"{where}: process_noise.cross_s") for key in cross},
        initial_state=np.asarray(state, dtype=float), initial_sd=np.asarray(sd, dtype=float),
        divergence_trace=_number(raw, "divergence_trace", where),
        kidnap=Kidnap(_integer(kidnap, "stride", k_at, low=1), _pair(kidnap, "at", k_at),
                      _pair(kidnap, "phase_rate_hz", k_at), tuple(recover),
                      _number(kidnap, "phase_tolerance", k_at), _number(kidnap, "incline_tolerance_deg", k_at),
                      _integer(kidnap, "seed", k_at)),
        profiles=sizes, offsets=offsets,
        velocity_lag_modelled=_flag(velocity, "lag_modelled", f"{where}: velocity_filter"), relock=relock)


def _relock_settings(block, where: str):
    """params' ``relock`` block as ``RelockSettings``; ParamsError naming the key at fault."""
    from dataclasses import fields

    from gaitlib.deploy.relock import RelockSettings

    known = {f.name for f in fields(RelockSettings)}
    if not isinstance(block, dict) or set(block) - known:
        unknown = sorted(set(block) - known) if isinstance(block, dict) else block
        raise ParamsError(f"{where}: {unknown!r}: expected a mapping of {', '.join(sorted(known))}")
    values = {**block, "sd": tuple(block["sd"])} if isinstance(block.get("sd"), list) else dict(block)
    try:
        return RelockSettings(**values)
    except (TypeError, ValueError) as err:
        raise ParamsError(f"{where}: {err}") from None


# -- R and Q


def trained_bounds(controller) -> dict[str, tuple[float, float]]:
    """The controller's trained range of speed (m/s) and incline (deg)."""
    ranges = controller.trained_ranges
    return {name: (float(ranges[name][0]), float(ranges[name][1])) for name in ("speed_mps", "incline_deg")}


def process_noise(controller, settings: Settings, joints: tuple[str, ...] = ()) -> np.ndarray:
    """Q's per-second variances by the rule q = range^2 / cross_s, phase's own q (module docstring): (4,), then
    one per joint of ``joints`` when the settings have offset states."""
    bounds = {"phase_rate_hz": settings.phase_rate_hz, **trained_bounds(controller)}
    q = [settings.phase_q] + [(bounds[key][1] - bounds[key][0]) ** 2 / settings.cross_s[key]
                              for key in ("phase_rate_hz", "speed_mps", "incline_deg")]
    if settings.offsets is not None:
        q += [(2.0 * settings.offsets.sd_deg) ** 2 / settings.offsets.cross_s] * len(joints)
    return np.asarray(q, dtype=float)


def measured_stride_velocity(strides: np.ndarray, settings: Settings, velocity_filter) -> np.ndarray:
    """(n, 150) strides' velocity (deg/s) as the walks measure it: each stride at the nominal phase rate, sampled at
    the walks' rate, three times end to end through a fresh causal differentiator (``velocity_filter()``), the middle
    copy read back at the 150 phase points. The differentiator's lag and its smoothing of the strides' own sample
    noise are then in R, as they are in the measurements."""
    phase = np.linspace(0.0, 1.0, N_PHASE)
    per_stride = max(int(round(settings.sample_rate_hz / settings.initial_state[1])), 2)
    at = (np.arange(3 * per_stride) % per_stride) / per_stride * (N_PHASE - 1)
    low = np.minimum(at.astype(int), N_PHASE - 2)
    weight = at - low
    strides = np.asarray(strides, dtype=float)
    sampled = strides[:, low] * (1.0 - weight) + strides[:, low + 1] * weight       # (n, 3 x per_stride)
    velocity = np.asarray(velocity_filter()(sampled.T), dtype=float).T[:, per_stride:2 * per_stride]
    middle = np.arange(per_stride) / per_stride
    return np.stack([np.interp(phase, middle, row, right=row[-1]) for row in velocity])


def stride_residuals(controller, strides: dict[tuple[float, float], dict[str, np.ndarray]],
                     joints: tuple[str, ...], settings: Settings, velocity_filter) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the mean square over strides and phase points of (stride - model): in angle (deg^2), and in
    velocity at the nominal phase rate ((deg/s)^2, the stride's as measured: ``measured_stride_velocity``).
    ``strides``: {(speed, incline): {joint: (n, 150)}}."""
    phase = np.linspace(0.0, 1.0, N_PHASE)
    rate = settings.initial_state[1]
    columns = [list(controller.joints).index(joint) for joint in joints]
    angle_sq, velocity_sq, count = np.zeros(len(joints)), np.zeros(len(joints)), 0
    if not strides:
        raise ValueError("no training strides to take the measurement noise R from")
    tasks = list(strides)
    # every task in one call of the model (one pass per layer, not one per task)
    at_phase = np.tile(phase, len(tasks))
    at_speed = np.repeat([t[0] for t in tasks], N_PHASE)
    at_incline = np.repeat([t[1] for t in tasks], N_PHASE)
    predicted_all = np.asarray(controller(at_phase, at_incline, at_speed, extrapolate=True), dtype=float)
    lagged_phase = np.mod(at_phase - rate * settings.velocity_lag_s, 1.0)  # as the measurement model reads it
    slope_all = np.asarray(controller.velocity(lagged_phase, at_incline, at_speed, rate, extrapolate=True),
                           dtype=float)
    for number, task in enumerate(tasks):
        angles = strides[task]
        rows = slice(number * N_PHASE, (number + 1) * N_PHASE)
        predicted, slope = predicted_all[rows][:, columns], slope_all[rows]
        for j, joint in enumerate(joints):
            data = np.asarray(angles[joint], dtype=float)
            angle_sq[j] += np.sum((data - predicted[:, j]) ** 2)
            measured = measured_stride_velocity(data, settings, velocity_filter)
            velocity_sq[j] += np.sum((measured - slope[:, columns[j]]) ** 2)
        count += next(iter(angles.values())).size
    if count == 0:
        raise ValueError("no training strides to take the measurement noise R from")
    return angle_sq / count, velocity_sq / count


def measurement_noise(controller, joints: tuple[str, ...], strides, settings: Settings, velocity_filter) -> np.ndarray:
    """R's variances in the measurement model's row order (per joint: angle, velocity): the residuals'
    (``stride_residuals``) plus the IMU's noise, through the causal differentiator for the velocity
    (``velocity_filter()``: a fresh ``CausalVelocity``, whose ``noise_gain()`` is its output variance per unit
    variance of white input noise)."""
    angle_sq, velocity_sq = stride_residuals(controller, strides, joints, settings, velocity_filter)
    imu = settings.angle_noise_deg ** 2
    gain = float(velocity_filter().noise_gain())
    return np.asarray([[angle_sq[j] + imu, velocity_sq[j] + imu * gain] for j in range(len(joints))]).ravel()


def training_strides(gait, subjects: list[str], tasks: list[tuple[float, float]],
                     joints: tuple[str, ...]) -> dict[tuple[float, float], dict[str, np.ndarray]]:
    """{task: {joint: (n, 150)}}: the strides (kept after stepsout) of ``subjects`` at ``tasks``, pooled."""
    from gaitlib.common.config import task_key

    wanted = {task_key(*t) for t in tasks}
    pooled: dict[tuple[float, float], dict[str, list[np.ndarray]]] = {}
    for (subject, speed, incline), angles in gait.strides.items():
        if subject in subjects and task_key(speed, incline) in wanted:
            for joint in joints:
                pooled.setdefault(task_key(speed, incline), {}).setdefault(joint, []).append(angles[joint])
    return {task: {joint: np.concatenate(parts) for joint, parts in by_joint.items()}
            for task, by_joint in sorted(pooled.items())}


# -- the measurements and the filters


def _walk_seed(*parts: object) -> int:
    """A stable integer from names (the same walk gets the same noise in every process and for every model)."""
    return zlib.crc32("/".join(map(str, parts)).encode())


def imu_angles(walk, joints: tuple[str, ...], settings: Settings) -> dict[str, np.ndarray]:
    """The walk's angles as the IMU measures them: plus white noise, one draw per walk and joint (whatever the
    model or measurement set, so every comparison is paired)."""
    found = {}
    for joint in joints:
        rng = np.random.default_rng([settings.imu_seed, _walk_seed(walk.subject, walk.trial, walk.side, joint)])
        angle = np.asarray(walk.angles_deg[joint], dtype=float)
        found[joint] = angle + rng.normal(0.0, settings.angle_noise_deg, angle.shape)
    return found


def measurements(walk, joints: tuple[str, ...], settings: Settings, velocity_filter) -> np.ndarray:
    """(N, 2 x joints): per joint its noisy angle, then that angle's causal velocity (deg/s)."""
    noisy = imu_angles(walk, joints, settings)
    columns = []
    for joint in joints:
        columns += [noisy[joint], np.asarray(velocity_filter(noisy[joint]), dtype=float)]
    return np.stack(columns, axis=-1)


@dataclass(frozen=True)
class KidnapTrial:
    walk: int            # index into the batch's walks
    number: int          # 0, 1, ... within the walk
    sample: int          # the reset happens before this sample is filtered
    fraction: float      # where in its stride
    state: np.ndarray    # (4,) the state it is reset to


def kidnap_trials(walk, number_of_walk: int, trials: int, bounds: dict[str, tuple[float, float]],
                  settings: Settings) -> list[KidnapTrial]:
    """The walk's kidnap trials (module docstring); [] when the walk has no such stride. The uniform draws are
    the same for every model (each model's trained range then scales its own speed and incline)."""
    kidnap = settings.kidnap
    strikes = np.asarray(walk.heel_strikes)
    if len(strikes) < kidnap.stride + 1:
        return []
    start, end = strikes[kidnap.stride - 1], strikes[kidnap.stride]
    found = []
    for number in range(trials):
        rng = np.random.default_rng([kidnap.seed, _walk_seed(walk.subject, walk.trial, walk.side), number])
        fraction, phase, rate, speed, incline = rng.uniform(size=5)
        fraction = kidnap.at[0] + fraction * (kidnap.at[1] - kidnap.at[0])
        low, high = kidnap.phase_rate_hz
        state = np.array([phase, low + rate * (high - low),
                          _scale(speed, bounds["speed_mps"]), _scale(incline, bounds["incline_deg"])])
        found.append(KidnapTrial(number_of_walk, number, int(start + np.floor(fraction * (end - start))),
                                 float(fraction), state))
    return found


def _scale(unit: float, bounds: tuple[float, float]) -> float:
    return bounds[0] + unit * (bounds[1] - bounds[0])


def initial_state(bounds: dict[str, tuple[float, float]], settings: Settings,
                  joints: tuple[str, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """(x0, P0): params' initial state, its speed and incline clipped to the trained range, and diag(sd^2); with
    offset states, one per joint of ``joints``, at 0 with SD ``offsets.sd_deg``."""
    x0 = settings.initial_state.copy()
    x0[2] = np.clip(x0[2], *bounds["speed_mps"])
    x0[3] = np.clip(x0[3], *bounds["incline_deg"])
    sd = settings.initial_sd
    if settings.offsets is not None and joints:
        x0 = np.concatenate([x0, np.zeros(len(joints))])
        sd = np.concatenate([sd, np.full(len(joints), settings.offsets.sd_deg)])
    return x0, np.diag(sd ** 2)


def measurement_model(controller, joints: tuple[str, ...], settings: Settings):
    """``MeasurementModel`` of ``controller`` measuring ``joints``, with offset states when the settings have them."""
    from gaitlib.deploy.estimator import MeasurementModel

    return MeasurementModel(controller, joints=tuple(joints), offsets=settings.offsets is not None,
                            velocity_lag_s=settings.velocity_lag_s)


def build_filter(controller, joints: tuple[str, ...], settings: Settings, measurement_r: np.ndarray, batch: int,
                 model=None):
    """B = ``batch`` filters (``GaitEKF``) with ``controller`` measuring ``joints`` (``model``: its
    ``measurement_model``, if already built), Q by the rule, the initial state, R given."""
    from gaitlib.deploy.estimator import GaitEKF

    joints = tuple(joints)
    offsets = settings.offsets
    model = model or measurement_model(controller, joints, settings)
    x0, p0 = initial_state(trained_bounds(controller), settings, joints)
    return GaitEKF(model, process_q=process_noise(controller, settings, joints), measurement_r=measurement_r,
                   x0=np.repeat(x0[None], batch, axis=0), p0=p0, phase_rate_range_hz=settings.phase_rate_hz,
                   divergence_trace=settings.divergence_trace,
                   offset_limit_deg=offsets.limit_deg if offsets is not None else float("inf"),
                   relock=settings.relock)


@dataclass
class FilterRun:
    """One batch of filters over a subject's walks: filter b = walk b // (1 + trials), trial b % (1 + trials) - 1
    (-1: the run without a reset)."""

    walks: list
    trials: list[KidnapTrial]
    per_walk: int                 # 1 + kidnap trials per walk (walks without a third stride: their slots unused)
    states: np.ndarray            # (N_max, B, n) after each sample's update (phase, rate, speed, incline, offsets)
    skipped: np.ndarray           # (B,) measurements skipped (NaN or outside the model's range), padding excluded
    resets: np.ndarray            # (B,) covariance resets
    relocks: np.ndarray           # (B,) relocks (gaitlib.deploy.relock; zeros without it)
    rows: tuple[str, ...]
    measurement_r: np.ndarray     # (m,) R's variances, in ``rows``' order
    process_q: np.ndarray         # (n,) Q's per-second variances

    def filter_of(self, walk: int, trial: int = -1) -> int:
        return walk * self.per_walk + trial + 1


def run_filters(controller, joints: tuple[str, ...], walks: list, strides, settings: Settings,
                trials: int) -> FilterRun:
    """Every walk (and its kidnap trials) through one batch of filters with ``controller`` as the measurement
    model measuring ``joints``; R from ``strides`` (``training_strides``), Q by the rule."""
    velocity = settings.velocity_filter
    r = measurement_noise(controller, tuple(joints), strides, settings, velocity)
    bounds = trained_bounds(controller)
    per_walk = 1 + trials
    n_max = max(len(walk.time_s) for walk in walks)
    batch = len(walks) * per_walk
    ekf = build_filter(controller, tuple(joints), settings, r, batch)
    model, p0 = ekf.model, ekf.p0
    z = np.full((n_max, batch, len(model.rows)), np.nan)
    kidnaps: list[KidnapTrial] = []
    for w, walk in enumerate(walks):
        mine = measurements(walk, tuple(joints), settings, velocity())
        z[:len(mine), w * per_walk:(w + 1) * per_walk] = mine[:, None, :]
        kidnaps += kidnap_trials(walk, w, trials, bounds, settings)
    dt_s = 1.0 / settings.sample_rate_hz
    states = np.empty((n_max, batch, ekf.dim))
    at = sorted({k.sample for k in kidnaps})
    start = 0
    for sample in [*at, n_max]:
        if sample > start:
            with threadpool_limits(limits=1, user_api="blas"):  # small products per step: more threads only wait
                states[start:sample] = ekf.run(z[start:sample], dt_s)
        start = sample
        due = [k for k in kidnaps if k.sample == sample]
        if due:
            mask = np.zeros(batch, dtype=bool)
            x = np.array(ekf.x, dtype=float, copy=True)
            for k in due:
                b = k.walk * per_walk + k.number + 1
                mask[b], x[b] = True, 0.0
                x[b, :len(k.state)] = k.state  # the offsets, if any, back to 0
            ekf.reset(mask, x, p0)
    padding = np.repeat([n_max - len(walk.time_s) for walk in walks], per_walk) * len(model.rows)
    skipped = np.asarray(ekf.skipped).sum(axis=1) - padding  # NaN padding past a short walk's end is skipped too
    return FilterRun(walks, kidnaps, per_walk, states, skipped, np.asarray(ekf.resets).copy(),
                     np.asarray(ekf.relocks).copy(), tuple(model.rows), r, ekf.q.copy())


# -- scores


def scored_samples(walk) -> slice:
    """The samples a walk is scored on: from its second heel strike (the first stride is the filter's
    convergence from its initial state) to its last."""
    strikes = np.asarray(walk.heel_strikes)
    if len(strikes) < 3:
        return slice(0, 0)
    return slice(int(strikes[1]), int(strikes[-1]) + 1)


def squared_errors(estimate: np.ndarray, truth: pd.DataFrame) -> dict[str, np.ndarray]:
    """Per metric, the squared error at each sample: phase wrapped, in % of the cycle; speed (m/s); incline (deg)."""
    from gaitlib.deploy.estimator import wrap_phase_error

    phase = 100.0 * np.asarray(wrap_phase_error(estimate[:, 0], truth["phase"].to_numpy()))
    return {"phase_rmse_pct": phase ** 2,
            "speed_rmse_mps": (estimate[:, 2] - truth["speed_mps"].to_numpy()) ** 2,
            "incline_rmse_deg": (estimate[:, 3] - truth["incline_deg"].to_numpy()) ** 2}


def walk_scores(walk, estimate: np.ndarray) -> dict[str, float]:
    """RMSEs of one walk's estimate (N, 4) over its scored samples, and how many samples they cover."""
    window = scored_samples(walk)
    truth = walk.truth().iloc[window]
    errors = squared_errors(estimate[window], truth)
    kept = np.all([np.isfinite(e) for e in errors.values()], axis=0) if len(truth) else np.zeros(0, bool)
    scores = {name: float(np.sqrt(np.mean(e[kept]))) if kept.any() else np.nan for name, e in errors.items()}
    return {**scores, "n_samples": int(kept.sum()),
            **{f"_sse_{name}": float(np.sum(e[kept])) for name, e in errors.items()}}


def stride_position(strikes: np.ndarray, sample: np.ndarray | float) -> np.ndarray:
    """Where a sample lies in strides: 0 at the first heel strike, 1 at the second, linear between."""
    return np.interp(sample, strikes, np.arange(len(strikes), dtype=float))


def recovery(walk, plain: np.ndarray, kidnapped: np.ndarray, trial: KidnapTrial,
             settings: Settings) -> dict[str, Any]:
    """Kidnap recovery of one trial (module docstring): the strides it took (inf: not by the walk's end), and per k
    of ``recover_strides`` whether it recovered within k strides (NaN when the walk ends before k strides more)."""
    from gaitlib.deploy.estimator import wrap_phase_error

    kidnap = settings.kidnap
    strikes = np.asarray(walk.heel_strikes)
    end = int(strikes[-1]) + 1
    after = slice(trial.sample, end)
    phase_off = np.abs(np.asarray(wrap_phase_error(kidnapped[after, 0], plain[after, 0])))
    incline_off = np.abs(kidnapped[after, 3] - plain[after, 3])
    close = (phase_off <= kidnap.phase_tolerance) & (incline_off <= kidnap.incline_tolerance_deg)
    far = np.flatnonzero(~close)
    first_good = trial.sample + (far[-1] + 1 if len(far) else 0)  # every sample from here on is close
    recovered_at = np.inf if first_good >= end else float(first_good)
    start = stride_position(strikes, trial.sample)
    found: dict[str, Any] = {"reset_sample": trial.sample, "at_fraction": trial.fraction,
                             "recovery_strides": (float(stride_position(strikes, recovered_at) - start)
                                                  if np.isfinite(recovered_at) else np.inf)}
    for k in kidnap.recover_strides:
        stride = kidnap.stride - 1 + k  # the same fraction of the k-th stride after the reset's
        if stride + 1 >= len(strikes):
            found[f"recovered_{k}"] = np.nan
            continue
        deadline = strikes[stride] + np.floor(trial.fraction * (strikes[stride + 1] - strikes[stride]))
        found[f"recovered_{k}"] = float(recovered_at <= deadline)
    return found


WALK_COLUMNS = ["subject", "trial", "ramped", "speed_mps", "incline_deg", "n_samples", *METRICS, "skipped",
                "resets", "kidnap_resets", "relocks", "kidnap_relocks"]


def score_run(run: FilterRun, settings: Settings) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(walks, kidnap trials): a row per walk (its RMSEs, skipped measurements, covariance resets and relocks, of its
    run without a reset and of its kidnap trials) and a row per kidnap trial."""
    walks, kidnaps = [], []
    for w, walk in enumerate(run.walks):
        n = len(walk.time_s)
        plain = run.states[:n, run.filter_of(w)]
        mine = [t for t in run.trials if t.walk == w]
        walks.append({"subject": walk.subject, "trial": walk.trial, "ramped": bool(walk.ramped),
                      "speed_mps": float(np.mean(walk.speed_mps)), "incline_deg": float(np.mean(walk.incline_deg)),
                      **walk_scores(walk, plain), "skipped": int(run.skipped[run.filter_of(w)]),
                      "resets": int(run.resets[run.filter_of(w)]),
                      "kidnap_resets": int(sum(run.resets[run.filter_of(w, t.number)] for t in mine)),
                      "relocks": int(run.relocks[run.filter_of(w)]),
                      "kidnap_relocks": int(sum(run.relocks[run.filter_of(w, t.number)] for t in mine))})
        for trial in mine:
            kidnapped = run.states[:n, run.filter_of(w, trial.number)]
            kidnaps.append({"subject": walk.subject, "trial": walk.trial, "kidnap": trial.number,
                            **recovery(walk, plain, kidnapped, trial, settings)})
    columns = kidnap_columns(settings)
    return pd.DataFrame(walks), pd.DataFrame(kidnaps, columns=columns)


def kidnap_columns(settings: Settings) -> list[str]:
    return ["subject", "trial", "kidnap", "reset_sample", "at_fraction", "recovery_strides",
            *(f"recovered_{k}" for k in settings.kidnap.recover_strides)]


def subject_scores(walks: pd.DataFrame, kidnaps: pd.DataFrame, settings: Settings,
                   keys: list[str]) -> pd.DataFrame:
    """Per subject (and ``keys``, columns of both frames): RMSEs over all its walks' scored samples pooled, its
    kidnap trials and how many recovered within each k (of those whose walk lasted k strides more), skipped
    measurements and resets. ``walks``: ``score_run``'s, with its ``_sse_`` columns."""
    by = [*keys, "subject"]
    if "seed" in keys:  # a baseline's seed is NaN, which neither groups nor matches: -1 while grouping
        walks, kidnaps = (frame.assign(seed=frame["seed"].fillna(-1)) for frame in (walks, kidnaps))
    trials = {_key(key): group for key, group in kidnaps.groupby(by, sort=False, dropna=False)} if len(kidnaps) else {}
    rows = []
    for key, group in walks.groupby(by, sort=False, dropna=False):  # a baseline's seed is NaN
        key = _key(key)
        n = group["n_samples"].sum()
        row = {**dict(zip(by, key)), "walks": len(group), "n_samples": int(n),
               **{name: float(np.sqrt(group[f"_sse_{name}"].sum() / n)) if n else np.nan for name in METRICS},
               "skipped": int(group["skipped"].sum()), "resets": int(group["resets"].sum()),
               "kidnap_resets": int(group["kidnap_resets"].sum()), "relocks": int(group["relocks"].sum()),
               "kidnap_relocks": int(group["kidnap_relocks"].sum())}
        mine = trials.get(key, pd.DataFrame(columns=kidnaps.columns))
        for k in settings.kidnap.recover_strides:
            done = pd.to_numeric(mine[f"recovered_{k}"]).dropna()
            row[f"kidnap_trials_{k}"], row[f"recovered_{k}"] = len(done), int(done.sum())
        rows.append(row)
    found = pd.DataFrame(rows, columns=subject_columns(settings, keys))
    return found.assign(seed=found["seed"].replace(-1, np.nan)) if "seed" in keys else found


def _key(key) -> tuple:
    return key if isinstance(key, tuple) else (key,)


def subject_columns(settings: Settings, keys: list[str]) -> list[str]:
    ks = settings.kidnap.recover_strides
    return [*keys, "subject", "walks", "n_samples", *METRICS, "skipped", "resets", "kidnap_resets", "relocks",
            "kidnap_relocks",
            *(c for k in ks for c in (f"kidnap_trials_{k}", f"recovered_{k}"))]


def trace_frame(run: FilterRun, walk_index: int) -> pd.DataFrame:
    """One walk's truth beside its estimate (the run without a reset), for the figure."""
    walk = run.walks[walk_index]
    n = len(walk.time_s)
    estimate = run.states[:n, run.filter_of(walk_index)]
    truth = walk.truth()
    return pd.DataFrame({"subject": walk.subject, "trial": walk.trial, "time_s": np.asarray(walk.time_s),
                         "phase": truth["phase"].to_numpy(), "phase_est": estimate[:, 0],
                         "speed_mps": truth["speed_mps"].to_numpy(), "speed_est_mps": estimate[:, 2],
                         "incline_deg": truth["incline_deg"].to_numpy(), "incline_est_deg": estimate[:, 3]})


TRACE_COLUMNS = ["subject", "trial", "time_s", "phase", "phase_est", "speed_mps", "speed_est_mps", "incline_deg",
                 "incline_est_deg"]


def shown_walk(walks: list) -> int:
    """The walk a figure shows: the first ramped one (speed and incline change), else the first."""
    return next((n for n, walk in enumerate(walks) if walk.ramped), 0)


def cut_walk(walk, samples: int | None):
    """The walk's first ``samples`` samples (None: all of it), with the heel strikes among them."""
    if samples is None or samples >= len(walk.time_s):
        return walk
    strikes = np.asarray(walk.heel_strikes)
    return dataclasses.replace(
        walk, time_s=np.asarray(walk.time_s)[:samples],
        angles_deg={joint: np.asarray(angle)[:samples] for joint, angle in walk.angles_deg.items()},
        heel_strikes=strikes[strikes < samples], speed_mps=np.asarray(walk.speed_mps)[:samples],
        incline_deg=np.asarray(walk.incline_deg)[:samples])


def interleaved(walks: list) -> list:
    """The walks, constant and ramped ones taking turns (a profile's first n then holds both kinds)."""
    constant = [w for w in walks if not w.ramped]
    ramped = [w for w in walks if w.ramped]
    order = []
    for n in range(max(len(constant), len(ramped))):
        order += [group[n] for group in (constant, ramped) if n < len(group)]
    return order
