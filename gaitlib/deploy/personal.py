"""Personalization (docs/study.md section 15): a population model's curves turned into one person's, from a few
of their strides at one task. NumPy only, so the controller can do it on the device.

Every method adds a deviation to the population curves ``population`` (T, J, 150):

* ``population``: none.
* ``offset``: per joint, the phase-mean of (calibration mean - population at the calibration task).
* ``deviation``: that whole deviation curve, at every task.
* ``map``: learned from the training subjects' own curves ``subjects`` (S, T, J, 150): per task and joint, how
  much of a person's deviation at the calibration task carries over, ``b[t, j]``, by a least-squares fit
  over the training subjects and phase points of their deviation at t on their deviation at the calibration
  task, both centred on the training subjects' mean deviation. Shrunk toward the population twice: by the
  calibration mean's own noise (the stride-to-stride variance over k, added to the denominator, the
  errors-in-variables attenuation), and by a ridge factor chosen by leave-one-subject-out cross-validation
  over the training subjects. Noise-only strides (a person at the mean) give back the population.
* ``recommended``: whichever of the four has the lowest expected squared error by leave-one-subject-out
  cross-validation over the training subjects (with the calibration noise of this k), never the test person.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

METHODS = ("population", "offset", "deviation", "map")
CHOICES = (*METHODS, "recommended")
RIDGES = (0.0, 0.1, 0.3, 1.0, 3.0, 10.0)  # the map's shrinkage factors tried by cross-validation


def _array(value, name: str, ndim: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim} dimensions, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: contains NaN or inf")
    return array


def check_inputs(population, subjects, calibration, calibration_task: int, method: str,
                 n_strides: int | None, stride_sd) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray | None]:
    """The inputs as float arrays, each shape checked against the others; ValueError names the argument."""
    if method not in CHOICES:
        raise ValueError(f"method={method!r}: expected one of {', '.join(CHOICES)}")
    population = _array(population, "population", 3)
    tasks, joints, points = population.shape
    subjects = _array(subjects, "subjects", 4)
    if subjects.shape[1:] != population.shape or subjects.shape[0] < 2:
        raise ValueError(f"subjects: expected shape (S >= 2, {tasks}, {joints}, {points}) to match population, "
                         f"got {subjects.shape}")
    calibration = _array(calibration, "calibration", 3)
    if calibration.shape[1:] != (joints, points) or calibration.shape[0] < 1:
        raise ValueError(f"calibration: expected shape (k >= 1, {joints}, {points}), got {calibration.shape}")
    if isinstance(calibration_task, bool) or not isinstance(calibration_task, (int, np.integer)) or not (
            0 <= calibration_task < tasks):
        raise ValueError(f"calibration_task={calibration_task!r}: expected an index into the {tasks} tasks")
    k = calibration.shape[0]
    if n_strides is not None:
        if isinstance(n_strides, bool) or int(n_strides) != n_strides or n_strides < 1:
            raise ValueError(f"n_strides={n_strides!r}: expected an integer >= 1")
        if k > 1 and int(n_strides) != k:
            raise ValueError(f"n_strides={n_strides}: calibration holds {k} strides; give n_strides only with "
                             "their mean, shape (1, J, 150)")
        k = int(n_strides)
    if stride_sd is not None:
        stride_sd = _array(stride_sd, "stride_sd", 2)
        if stride_sd.shape != (joints, points) or np.any(stride_sd < 0):
            raise ValueError(f"stride_sd: expected non-negative values of shape ({joints}, {points}), "
                             f"got {stride_sd.shape}")
    return population, subjects, calibration, k, stride_sd


@dataclass
class PersonalMap:
    """The map's learned parts: the training subjects' mean deviation per task (T, J, P) and the carry-over
    coefficients per task and joint (T, J), for the calibration task and noise it was fitted for."""

    mean_deviation: np.ndarray
    coefficients: np.ndarray
    calibration_task: int
    ridge: float

    def predict(self, deviation_observed: np.ndarray) -> np.ndarray:
        """The deviation at every task (T, J, P) from the observed one at the calibration task (J, P)."""
        centred = deviation_observed - self.mean_deviation[self.calibration_task]
        return self.mean_deviation + self.coefficients[:, :, None] * centred[None]


def _moments(deviations: np.ndarray, task: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean deviation (T, J, P), covariance with the calibration task's (T, J), its variance (J,)) over these
    subjects (S, T, J, P) and phase points, both centred on the subjects' mean."""
    mean = deviations.mean(axis=0)
    x = deviations[:, task] - mean[task]                     # (S, J, P)
    y = deviations - mean[None]                              # (S, T, J, P)
    covariance = np.einsum("sjp,stjp->tj", x, y) / (x.shape[0] * x.shape[2])
    return mean, covariance, np.mean(x ** 2, axis=(0, 2))


def _slopes(covariance: np.ndarray, variance: np.ndarray, noise_var: np.ndarray, ridge: float) -> np.ndarray:
    """b (..., T, J) from the covariances (..., T, J) and the calibration task's variance (..., J)."""
    denominator = (variance * (1.0 + ridge) + noise_var)[..., None, :]  # noise: the calibration mean's own
    safe = np.where(denominator > 0, denominator, 1.0)
    return np.where(denominator > 0, covariance / safe, 0.0)


def _coefficients(deviations: np.ndarray, task: int, noise_var: np.ndarray, ridge: float) -> tuple:
    """(mean deviation (T, J, P), b (T, J)) fitted on these subjects' deviations (S, T, J, P)."""
    mean, covariance, variance = _moments(deviations, task)
    return mean, _slopes(covariance, variance, noise_var, ridge)


def _noise_var(stride_sd: np.ndarray | None, k: int, joints: int) -> np.ndarray:
    """Per joint, the variance of a k-stride mean at one phase point (averaged over phase)."""
    if stride_sd is None:
        return np.zeros(joints)
    return np.mean(stride_sd ** 2, axis=1) / k


def _loo_errors(deviations: np.ndarray, task: int, noise_var: np.ndarray) -> dict[str, float]:
    """Expected squared error at the other tasks of each method (and the map at each ridge), leaving each
    training subject out in turn: their own deviation at the calibration task stands for the calibration
    mean, and the noise a k-stride mean would add enters analytically. All held-out subjects at once: each
    one's fit on the others comes from the sums over all subjects less their own (as ``_moments`` per subject)."""
    n, tasks, _, points = deviations.shape
    others = [t for t in range(tasks) if t != task]
    mean = (deviations.sum(axis=0)[None] - deviations) / (n - 1)                 # (S, T, J, P): the others' mean
    cross = np.einsum("sjp,stjp->stj", deviations[:, task], deviations)          # (S, T, J)
    cross_others = cross.sum(axis=0)[None] - cross
    covariance = (cross_others - (n - 1) * np.einsum("sjp,stjp->stj", mean[:, task], mean)) / ((n - 1) * points)
    variance = covariance[:, task]                                               # (S, J)
    truth = deviations[:, others]                                                # (S, T-1, J, P)
    observed = deviations[:, task]                                               # (S, J, P)
    noise = float(np.mean(noise_var))
    offset = observed.mean(axis=2, keepdims=True)[:, None]
    scores = {"population": float(np.mean(truth ** 2)),
              "offset": float(np.mean((truth - offset) ** 2)) + noise,
              "deviation": float(np.mean((truth - observed[:, None]) ** 2)) + noise}
    # The map's error at every ridge from three sums over phase: (e - b d)^2 = e^2 - 2 b e d + b^2 d^2
    e = truth - mean[:, others]                                                  # (S, T-1, J, P)
    d = observed - mean[:, task]                                                 # (S, J, P)
    ee, ed, dd = (e ** 2).mean(axis=3), (e * d[:, None]).mean(axis=3), (d ** 2).mean(axis=2)[:, None]
    for ridge in RIDGES:
        b = _slopes(covariance, variance, noise_var, ridge)[:, others]           # (S, T-1, J)
        scores[f"map{ridge}"] = float(np.mean(ee - 2 * b * ed + b ** 2 * dd + b ** 2 * noise_var[None, None]))
    return scores


def _scores(population, subjects, calibration_task: int, stride_sd, n_strides: int) -> tuple:
    """(deviations (S, T, J, P), noise variance (J,), leave-one-subject-out scores) for this calibration."""
    population = np.asarray(population, dtype=float)
    deviations = np.asarray(subjects, dtype=float) - population[None]
    noise_var = _noise_var(None if stride_sd is None else np.asarray(stride_sd, float), n_strides,
                           population.shape[1])
    return deviations, noise_var, _loo_errors(deviations, calibration_task, noise_var)


def fit_map(population, subjects, calibration_task: int, stride_sd=None, n_strides: int = 1) -> PersonalMap:
    """The map of docs/study.md 15 for this calibration task and number of strides (its ridge by LOO-CV)."""
    deviations, noise_var, scores = _scores(population, subjects, calibration_task, stride_sd, n_strides)
    ridge = min(RIDGES, key=lambda r: scores[f"map{r}"])
    mean, b = _coefficients(deviations, calibration_task, noise_var, ridge)
    return PersonalMap(mean, b, int(calibration_task), float(ridge))


def recommended_method(population, subjects, calibration_task: int, stride_sd=None, n_strides: int = 1) -> str:
    """The method with the lowest leave-one-training-subject-out error for this k (ties: the simpler one)."""
    return _best_method(_scores(population, subjects, calibration_task, stride_sd, n_strides)[2])


def _best_method(scores: dict[str, float]) -> str:
    scores = {**scores, "map": min(scores[f"map{r}"] for r in RIDGES)}
    return min(METHODS, key=lambda m: (scores[m], METHODS.index(m)))


def personalize(population, subjects, calibration, calibration_task: int, method: str = "recommended",
                n_strides: int | None = None, stride_sd=None) -> np.ndarray:
    """One person's curves at the T tasks (T, J, 150), degrees (``personalize_and_choose``'s curves)."""
    return personalize_and_choose(population, subjects, calibration, calibration_task, method, n_strides,
                                  stride_sd)[0]


def personalize_and_choose(population, subjects, calibration, calibration_task: int, method: str = "recommended",
                           n_strides: int | None = None, stride_sd=None) -> tuple[np.ndarray, str]:
    """One person's curves at the T tasks (T, J, 150), degrees, from their calibration strides (docs/study.md 15),
    and the method used (``recommended``: the one it chose).

    ``population`` (T, J, 150): the population model's curves; ``subjects`` (S, T, J, 150): the training
    subjects' own mean curves; ``calibration`` (k, J, 150): the person's strides at task index
    ``calibration_task``, or (1, J, 150) their mean with ``n_strides``; ``stride_sd`` (J, 150): the
    stride-to-stride SD of one person at one task (None: estimated from the strides when k >= 2).
    """
    population, subjects, calibration, k, stride_sd = check_inputs(
        population, subjects, calibration, calibration_task, method, n_strides, stride_sd)
    if stride_sd is None and calibration.shape[0] >= 2:
        stride_sd = calibration.std(axis=0, ddof=1)
    deviations, noise_var, scores = (None, None, None) if method in ("population", "offset", "deviation") else (
        _scores(population, subjects, calibration_task, stride_sd, k))
    if method == "recommended":
        method = _best_method(scores)
    observed = calibration.mean(axis=0) - population[calibration_task]
    if method == "population":
        return population.copy(), method
    if method == "offset":
        return population + observed.mean(axis=1, keepdims=True)[None], method
    if method == "deviation":
        return population + observed[None], method
    ridge = min(RIDGES, key=lambda r: scores[f"map{r}"])
    mean, b = _coefficients(deviations, calibration_task, noise_var, ridge)
    return population + PersonalMap(mean, b, int(calibration_task), float(ridge)).predict(observed), method


# ---------------------------------------------------------------- on a grid of tasks, anywhere in it


class TaskGrid:
    """A full rectangular grid of tasks (every speed x every incline), for evaluating per-task tables
    anywhere inside it: linear in phase between the 150 samples, bilinear in (speed, incline)."""

    def __init__(self, tasks):
        tasks = np.asarray(tasks, dtype=float)
        if tasks.ndim != 2 or tasks.shape[1] != 2:
            raise ValueError(f"tasks: expected (T, 2) (speed m/s, incline deg) pairs, got shape {tasks.shape}")
        self.speeds, self.inclines = np.unique(tasks[:, 0]), np.unique(tasks[:, 1])
        if len(self.speeds) < 2 or len(self.inclines) < 2:
            raise ValueError("tasks: a grid needs at least 2 speeds and 2 inclines")
        self.index = {(float(s), float(i)): k for k, (s, i) in enumerate(tasks)}
        missing = [(float(s), float(i)) for s in self.speeds for i in self.inclines if (float(s), float(i))
                   not in self.index]
        if missing or len(self.index) != len(tasks):
            raise ValueError(f"tasks: not a full grid of distinct tasks (missing {missing[:3]})")
        self.order = np.array([[self.index[float(s), float(i)] for i in self.inclines] for s in self.speeds])

    def find(self, speed: float, incline: float) -> int | None:
        """The index of this grid task, or None when (speed, incline) is between grid tasks."""
        for (s, i), k in self.index.items():
            if abs(s - speed) < 1e-9 and abs(i - incline) < 1e-9:
                return k
        return None

    def weights(self, speed, incline) -> tuple[np.ndarray, np.ndarray]:
        """(task indices (..., 4), weights (..., 4)) of the bilinear interpolation at (speed, incline)."""
        speed, incline = np.broadcast_arrays(np.asarray(speed, float), np.asarray(incline, float))
        a = np.clip(np.searchsorted(self.speeds, speed, side="right") - 1, 0, len(self.speeds) - 2)
        b = np.clip(np.searchsorted(self.inclines, incline, side="right") - 1, 0, len(self.inclines) - 2)
        fa = np.clip((speed - self.speeds[a]) / (self.speeds[a + 1] - self.speeds[a]), 0.0, 1.0)
        fb = np.clip((incline - self.inclines[b]) / (self.inclines[b + 1] - self.inclines[b]), 0.0, 1.0)
        index = np.stack([self.order[a, b], self.order[a, b + 1], self.order[a + 1, b], self.order[a + 1, b + 1]],
                         axis=-1)
        weight = np.stack([(1 - fa) * (1 - fb), (1 - fa) * fb, fa * (1 - fb), fa * fb], axis=-1)
        return index, weight

    def at(self, table: np.ndarray, speed: float, incline: float) -> np.ndarray:
        """A per-task table (T, ...) at one (speed, incline), bilinear between the grid tasks."""
        index, weight = self.weights(speed, incline)
        return np.tensordot(weight, table[index], axes=(0, 0))


class Correction:
    """A personal correction (T, J, 150) at the grid tasks, evaluated at any (phase, speed, incline) in the
    grid: continuous, and exactly the table at the grid tasks' phase samples."""

    def __init__(self, grid: TaskGrid, table: np.ndarray):
        self.grid = grid
        self.table = np.ascontiguousarray(np.transpose(np.asarray(table, float), (0, 2, 1)))  # (T, P, J)
        self.points = self.table.shape[1]
        self._speeds, self._inclines = [float(v) for v in grid.speeds], [float(v) for v in grid.inclines]
        self._order, self._rows, self._joints = grid.order.tolist(), self.table.tolist(), self.table.shape[2]

    def scalar(self, phase: float, speed: float, incline: float) -> list[float]:
        """(J,) at one point: the same interpolation in plain Python floats (a controller query: for 8 table
        rows of 3 joints, NumPy's per-call overhead would cost more than the arithmetic)."""
        speeds, inclines, last = self._speeds, self._inclines, self.points - 1
        a = min(max(bisect.bisect_right(speeds, speed) - 1, 0), len(speeds) - 2)
        b = min(max(bisect.bisect_right(inclines, incline) - 1, 0), len(inclines) - 2)
        fa = min(max((speed - speeds[a]) / (speeds[a + 1] - speeds[a]), 0.0), 1.0)
        fb = min(max((incline - inclines[b]) / (inclines[b + 1] - inclines[b]), 0.0), 1.0)
        where = min(max(phase, 0.0), 1.0) * last
        low = min(int(where), last - 1)
        f = where - low
        order, rows = self._order, self._rows
        out = [0.0] * self._joints
        for task, corner in ((order[a][b], (1 - fa) * (1 - fb)), (order[a][b + 1], (1 - fa) * fb),
                             (order[a + 1][b], fa * (1 - fb)), (order[a + 1][b + 1], fa * fb)):
            below, above = rows[task][low], rows[task][low + 1]
            w_below, w_above = corner * (1 - f), corner * f
            for j in range(self._joints):
                out[j] += w_below * below[j] + w_above * above[j]
        return out

    def __call__(self, phase, speed, incline) -> np.ndarray:
        """(..., J) for phase, speed and incline arrays that broadcast."""
        phase, speed, incline = np.broadcast_arrays(np.asarray(phase, float), np.asarray(speed, float),
                                                    np.asarray(incline, float))
        where = np.clip(phase, 0.0, 1.0) * (self.points - 1)
        low = np.clip(np.floor(where).astype(int), 0, self.points - 2)
        frac = (where - low)[..., None]
        index, weight = self.grid.weights(speed, incline)
        rows = self.table[index]                               # (..., 4, P, J)
        at_low = np.take_along_axis(rows, low[..., None, None, None].repeat(4, -3), axis=-2)[..., 0, :]
        at_high = np.take_along_axis(rows, (low + 1)[..., None, None, None].repeat(4, -3), axis=-2)[..., 0, :]
        corners = at_low * (1 - frac[..., None, :]) + at_high * frac[..., None, :]    # (..., 4, J)
        return np.einsum("...k,...kj->...j", weight, corners)
