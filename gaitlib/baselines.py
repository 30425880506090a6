"""The paper's baselines (STUDY.md section 8): basis model, FSM and linear interpolation.

NumPy/SciPy only, so they run (and can be exported to a controller) without TensorFlow.
Every baseline is fitted on a case's training tasks only and predicts arbitrary
(phase in [0, 1], incline deg, speed m/s) points; ``predict_targets`` gives the
(tasks, 150, joints) array that ``metrics`` scores.

The basis model's orders are chosen on the data at hand in every run (STUDY.md section 8):
``select_basis_orders`` cross-validates them leave-one-task-out over the case's training
tasks within the grid in params/baselines.yaml, and ``run_baselines`` writes the CV table
(``cv.csv``) and the choice (``orders.yaml``) beside the basis model's outputs.
"""

from __future__ import annotations

import itertools
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd
from scipy.interpolate import LinearNDInterpolator
from scipy.linalg import LinAlgError, cho_factor, cho_solve, eigh, lstsq
from scipy.spatial import QhullError
from scipy.special import comb
from threadpoolctl import threadpool_limits

from .config import ParamsError, Study, Task, load_case, load_yaml, task_key
from .metrics import continuity_frame, errors_frame, predictions_frame
from .preprocess import Targets, normalise, surface_frame
from .runs import Staging, baseline_dir, load_targets, write_csv, write_yaml

BASELINE_NAMES = ("basis", "fsm", "interp")
RCOND = 1e-10              # relative singular-value cut-off of the basis least squares
EIG_RCOND = 1e-12          # relative eigenvalue cut-off of the CV's normal equations (numerical rank)
ORDER_KEYS = ("fourier_order", "speed_degree", "incline_degree")


# --------------------------------------------------------------------------- basis model

def fourier_features(phase: np.ndarray, order: int) -> np.ndarray:
    """(N, 2*order+1): 1, cos(2 pi k phase), sin(2 pi k phase) for k = 1..order, in that order."""
    phase = np.asarray(phase, dtype=float).ravel()
    columns = [np.ones_like(phase)]
    for k in range(1, order + 1):
        columns += [np.cos(2 * np.pi * k * phase), np.sin(2 * np.pi * k * phase)]
    return np.stack(columns, axis=1)


def bernstein_features(x: np.ndarray, degree: int) -> np.ndarray:
    """(N, degree+1): Bernstein polynomials b_{k,degree}(x), k = 0..degree, of x in [0, 1]."""
    x = np.asarray(x, dtype=float).ravel()[:, None]
    k = np.arange(degree + 1)[None, :]
    return comb(degree, k) * x ** k * (1 - x) ** (degree - k)


def basis_design(phase: np.ndarray, speed_norm: np.ndarray, incline_norm: np.ndarray,
                 fourier_order: int, speed_degree: int, incline_degree: int) -> np.ndarray:
    """(N, F) row-wise Kronecker product fourier(phase) x bernstein(speed) x bernstein(incline).

    F = (2*fourier_order+1) * (speed_degree+1) * (incline_degree+1). Column
    ``(f * (speed_degree+1) + s) * (incline_degree+1) + i`` is the product of
    Fourier term f (0: constant, 2k-1: cos(2 pi k phase), 2k: sin(2 pi k phase)),
    speed Bernstein term s and incline Bernstein term i; the incline index runs
    fastest. Inputs broadcast against each other; speed and incline are normalised.
    """
    phase, speed_norm, incline_norm = (a.ravel() for a in np.broadcast_arrays(
        np.asarray(phase, float), np.asarray(speed_norm, float), np.asarray(incline_norm, float)))
    fourier = fourier_features(phase, fourier_order)
    speed = bernstein_features(speed_norm, speed_degree)
    incline = bernstein_features(incline_norm, incline_degree)
    rows = fourier[:, :, None, None] * speed[:, None, :, None] * incline[:, None, None, :]
    return rows.reshape(len(phase), -1)


def _task_points(targets: Targets, tasks: list[Task], study: Study) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flattened (phase, normalised speed, normalised incline) of every phase point of the tasks."""
    speed, incline = np.array(tasks, dtype=float).reshape(-1, 2).T
    phase = np.broadcast_to(targets.phase[None, :], (len(tasks), len(targets.phase)))
    return (phase.ravel(), np.repeat(normalise(speed, "speed", study), len(targets.phase)),
            np.repeat(normalise(incline, "incline", study), len(targets.phase)))


class BasisModel:
    """Embry et al.'s basis model: per joint, weighted least squares on ``basis_design`` features.

    After ``fit``: ``coef`` (n_features, n_joints) in ``basis_design``'s column
    order, ``joints``, and the normalisation ranges ``speed_range`` and
    ``incline_range`` as (low, high), so that a controller needs nothing else:
    ``pred = basis_design(phase, (v - lo_v) / (hi_v - lo_v), (deg - lo_i) / (hi_i - lo_i), ...) @ coef``.
    """

    name = "basis"
    selection: "BasisSelection | None" = None  # set by fit_baseline when the orders were cross-validated

    def __init__(self, fourier_order: int = 10, speed_degree: int = 1, incline_degree: int = 3):
        self.fourier_order = int(fourier_order)
        self.speed_degree = int(speed_degree)
        self.incline_degree = int(incline_degree)

    @property
    def n_features(self) -> int:
        return (2 * self.fourier_order + 1) * (self.speed_degree + 1) * (self.incline_degree + 1)

    def design(self, phase: np.ndarray, incline: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Features of raw (phase, incline deg, speed m/s) points, normalised with the fitted ranges."""
        speed_norm = (np.asarray(speed, float) - self.speed_range[0]) / (self.speed_range[1] - self.speed_range[0])
        incline_norm = ((np.asarray(incline, float) - self.incline_range[0])
                        / (self.incline_range[1] - self.incline_range[0]))
        return basis_design(phase, speed_norm, incline_norm,
                            self.fourier_order, self.speed_degree, self.incline_degree)

    def fit(self, targets: Targets, train_tasks: list[Task], study: Study) -> "BasisModel":
        """Least squares per joint, each row weighted by 1/SE (i.e. 1/SE^2 on squares), as eq. 11."""
        self.joints = tuple(targets.joints)
        self.speed_range = (study.normalisation["speed"]["low"], study.normalisation["speed"]["high"])
        self.incline_range = (study.normalisation["incline"]["low"], study.normalisation["incline"]["high"])
        subset = targets.select(train_tasks)
        design = basis_design(*_task_points(targets, train_tasks, study),
                              self.fourier_order, self.speed_degree, self.incline_degree)
        mean = subset.mean.reshape(-1, len(self.joints))
        weight = 1.0 / subset.se.reshape(-1, len(self.joints))
        self.coef = np.zeros((design.shape[1], len(self.joints)))
        self.rank_ = design.shape[1]
        with threadpool_limits(limits=1, user_api="blas"):  # small SVDs: extra BLAS threads only contend
            self._solve(design, mean, weight)
        if self.rank_ < design.shape[1]:
            warnings.warn(f"basis model (fourier {self.fourier_order}, speed {self.speed_degree}, incline "
                          f"{self.incline_degree}): design has rank {self.rank_} < {design.shape[1]} features "
                          f"on the {len(train_tasks)} training tasks; the coefficients are not unique",
                          RuntimeWarning, stacklevel=2)
        return self

    def _solve(self, design: np.ndarray, mean: np.ndarray, weight: np.ndarray) -> None:
        for j in range(len(self.joints)):
            # Scaling rows by sqrt(1/SE^2) and solving by SVD avoids the squared condition
            # number of the normal equations; singular values below RCOND (relative) are cut,
            # so a rank-deficient design gets the minimum-norm solution, not huge coefficients.
            coef, _, rank, _ = lstsq(design * weight[:, j:j + 1], mean[:, j] * weight[:, j],
                                     cond=RCOND, lapack_driver="gelsd")
            self.coef[:, j] = coef
            self.rank_ = min(self.rank_, int(rank))

    def predict(self, phase: np.ndarray, incline: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Predictions (..., joints) at broadcast (phase, incline deg, speed m/s) points."""
        shape = np.broadcast_shapes(np.shape(phase), np.shape(incline), np.shape(speed))
        return (self.design(phase, incline, speed) @ self.coef).reshape(*shape, len(self.joints))

    def get_params(self) -> dict[str, Any]:
        return {"fourier_order": self.fourier_order, "speed_degree": self.speed_degree,
                "incline_degree": self.incline_degree}


# --------------------------------------------------------------------------- FSM and interpolation

def interp_phase(curves: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Linear interpolation of (M, n_phase, J) curves sampled at i/(n_phase-1), one phase per curve -> (M, J).

    Phases in [0, 1] use the samples as they are (both 0 and 1 are samples, so the
    grid is reproduced exactly); any other phase is wrapped into [0, 1) first, so
    f(phase + 1) = f(phase): the periodic extension of the stride.
    """
    phase = np.asarray(phase, dtype=float)
    phase = np.where((phase >= 0) & (phase <= 1), phase, np.mod(phase, 1.0))
    n_phase = curves.shape[1]
    position = phase * (n_phase - 1)
    # i / (n_phase - 1) * (n_phase - 1) is not always exactly i in floating point; snap it,
    # so that on-grid phases return the samples themselves, bit for bit.
    nearest = np.rint(position)
    position = np.where(np.abs(position - nearest) < 1e-9, nearest, position)
    left = np.clip(np.floor(position).astype(int), 0, n_phase - 2)
    frac = (position - left)[:, None]
    rows = np.arange(len(curves))
    return (1 - frac) * curves[rows, left] + frac * curves[rows, left + 1]


class _TaskCurveModel:
    """Shared machinery: a trajectory per (speed, incline) task, then periodic interpolation in phase."""

    name = ""

    def fit(self, targets: Targets, train_tasks: list[Task], study: Study) -> "_TaskCurveModel":
        subset = targets.select(train_tasks)
        self.joints = tuple(targets.joints)
        self.train_tasks = list(subset.tasks)
        self.curves = subset.mean.copy()  # (train tasks, n_phase, joints)
        self.study = study
        self.points = self._normalised(*np.array(self.train_tasks, dtype=float).T)
        return self

    def _normalised(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """(N, 2) normalised (speed, incline): the space in which task distances are measured."""
        return np.stack([normalise(speed, "speed", self.study), normalise(incline, "incline", self.study)], axis=-1)

    def task_curves(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """(N, n_phase, joints) trajectories at N (speed, incline) tasks."""
        raise NotImplementedError

    def predict(self, phase: np.ndarray, incline: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Predictions (..., joints) at broadcast (phase, incline deg, speed m/s) points."""
        phase, incline, speed = np.broadcast_arrays(np.asarray(phase, float), np.asarray(incline, float),
                                                    np.asarray(speed, float))
        shape = phase.shape
        # Few distinct tasks are asked for at once (27 tasks, 150 surface inclines), so build
        # each task's curve once rather than once per phase point.
        tasks, inverse = np.unique(np.stack([speed.ravel(), incline.ravel()], axis=1), axis=0,
                                   return_inverse=True)
        curves = self.task_curves(tasks[:, 0], tasks[:, 1])
        values = np.empty((phase.size, len(self.joints)))
        inverse = inverse.ravel()
        for t in range(len(tasks)):
            rows = np.flatnonzero(inverse == t)
            values[rows] = interp_phase(np.broadcast_to(curves[t], (len(rows),) + curves.shape[1:]),
                                        phase.ravel()[rows])
        return values.reshape(*shape, len(self.joints))

    def _nearest(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """Index of the nearest trained task in normalised (speed, incline), ties to the lowest (speed, incline).

        Distances are rounded to 1e-9 so that ties (e.g. 1.0 m/s, 0 deg sits midway between
        -2.5 and +2.5 deg) are exact ties; among tied tasks the one with the lower speed, then
        the lower incline, wins, whatever order the training tasks were listed in.
        """
        query = self._normalised(np.asarray(speed, float), np.asarray(incline, float)).reshape(-1, 2)
        distance = np.round(np.linalg.norm(query[:, None, :] - self.points[None, :, :], axis=-1), 9)
        speeds, inclines = np.array(self.train_tasks, dtype=float).T
        # lexsort sorts by the last key first: distance, then speed, then incline.
        order = np.lexsort((np.broadcast_to(inclines, distance.shape), np.broadcast_to(speeds, distance.shape),
                            distance), axis=1)
        return order[:, 0]


class FSMModel(_TaskCurveModel):
    """Finite-state machine: discrete modes, each task gets the trained trajectory of the nearest trained task."""

    name = "fsm"

    def task_curves(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        return self.curves[self._nearest(speed, incline)]

    def get_params(self) -> dict[str, Any]:
        return {"distance": "euclidean in normalised (speed, incline)",
                "tie_break": "lower speed, then lower incline"}


class InterpModel(_TaskCurveModel):
    """Linear interpolation between neighbouring trained tasks (Delaunay in normalised (speed, incline)).

    Outside the trained tasks' convex hull, where it would extrapolate, it falls back
    to the nearest trained task (as the FSM does, with the same tie-break).
    """

    name = "interp"

    def fit(self, targets: Targets, train_tasks: list[Task], study: Study) -> "InterpModel":
        super().fit(targets, train_tasks, study)
        flat = self.curves.reshape(len(self.curves), -1)
        # Qhull needs at least 3 non-collinear points; with fewer, every query falls back to nearest.
        try:
            self.interpolator = LinearNDInterpolator(self.points, flat, fill_value=np.nan)
        except (QhullError, ValueError):
            self.interpolator = None
        return self

    def task_curves(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        speed, incline = np.atleast_1d(speed), np.atleast_1d(incline)
        nearest = self.curves[self._nearest(speed, incline)]
        if self.interpolator is None:
            return nearest
        inside = self.interpolator(self._normalised(speed, incline)).reshape(nearest.shape)
        outside = np.isnan(inside).any(axis=(1, 2))
        inside[outside] = nearest[outside]
        return inside

    def get_params(self) -> dict[str, Any]:
        return {"interpolation": "linear on the Delaunay triangulation of normalised (speed, incline)",
                "outside_hull": "nearest trained task"}


# --------------------------------------------------------------------------- factory, params

Baseline = BasisModel | FSMModel | InterpModel
_CLASSES = {"basis": BasisModel, "fsm": FSMModel, "interp": InterpModel}


def load_baseline_params(study: Study) -> dict[str, Any]:
    """params/baselines.yaml of the study's params folder."""
    return load_yaml(study.params_dir / "baselines.yaml")


def _check_name(name: str) -> None:
    if name not in _CLASSES:
        raise ValueError(f"unknown baseline {name!r}; valid names: {', '.join(BASELINE_NAMES)}")


def fit_baseline(name: str, targets: Targets, train_tasks: list[Task], study: Study,
                 params: dict[str, Any] | None = None) -> Baseline:
    """Fit baseline ``name`` (basis, fsm or interp) on the training tasks.

    For the basis model, ``params`` is baselines.yaml's content (the default): the orders
    are then chosen by ``select_basis_orders`` on these training tasks, and the fitted model
    carries that choice as ``model.selection``. A ``basis`` mapping of orders in ``params``
    (``{"basis": {"fourier_order": 3, "speed_degree": 1, "incline_degree": 3}}``) fits those
    orders as given, without cross-validation (``model.selection`` is then None).
    """
    _check_name(name)
    if name == "basis":
        params = load_baseline_params(study) if params is None else params
        if "basis" in params:
            settings = params["basis"] or {}
            unknown = set(settings) - set(ORDER_KEYS)
            if unknown:
                raise ParamsError(f"baseline params 'basis': unknown keys {sorted(unknown)} "
                                  f"(expected {', '.join(ORDER_KEYS)})")
            return BasisModel(**settings).fit(targets, train_tasks, study)
        selection = select_basis_orders(targets, train_tasks, study, params)
        model = BasisModel(**selection.orders).fit(targets, train_tasks, study)
        model.selection = selection
        return model
    return _CLASSES[name]().fit(targets, train_tasks, study)


def predict_targets(model: Baseline, targets: Targets) -> np.ndarray:
    """The model's predictions for every task and phase point of the targets: (tasks, n_phase, joints)."""
    speed, incline = np.array(targets.tasks, dtype=float).T
    return model.predict(targets.phase[None, :], incline[:, None], speed[:, None])


# --------------------------------------------------------------------------- cross-validation

SELECTION_RULE = ("leave-one-task-out CV over the case's training tasks only (score: g, eq. 13, of each "
                  "held-out task and joint; g_mean = mean over held-out tasks and joints); among the "
                  "combinations whose design has full rank in every fold, the fewest features whose "
                  "g_mean is within `tolerance` (relative) of the best g_mean; ties to the lower g_mean")


def default_cv_grid(params: dict[str, Any]) -> dict[str, list[int]]:
    """The order grid from baselines.yaml's ``cv`` section: non-empty lists of distinct integers >= 0."""
    cv = params.get("cv")
    if not isinstance(cv, dict):
        raise ParamsError("baseline params: missing section 'cv' (the basis-model order grid: "
                          f"{', '.join(ORDER_KEYS)}, tolerance)")
    missing = set(ORDER_KEYS) - set(cv)
    if missing:
        raise ParamsError(f"baseline params 'cv': missing keys {sorted(missing)}")
    grid = {}
    for key in ORDER_KEYS:
        values = cv[key]
        if (not isinstance(values, list) or not values or len(set(values)) != len(values)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()
                           and v >= 0 for v in values)):
            raise ParamsError(f"baseline params 'cv.{key}': expected a non-empty list of distinct integers "
                              f">= 0, got {values!r}")
        grid[key] = [int(v) for v in values]
    return grid


def cv_tolerance(params: dict[str, Any]) -> float:
    """baselines.yaml's ``cv.tolerance``: how far (relative) above the best CV g_mean a smaller model may be."""
    cv = params.get("cv") or {}
    if "tolerance" not in cv:
        raise ParamsError("baseline params 'cv': missing key 'tolerance' (e.g. 0.005: the smallest model "
                          "within 0.5 % of the best CV score is chosen)")
    try:
        tolerance = float(cv["tolerance"])
    except (TypeError, ValueError):
        tolerance = float("nan")
    if not 0 <= tolerance < 1:
        raise ParamsError(f"baseline params 'cv.tolerance': expected a fraction in [0, 1), got {cv['tolerance']!r}")
    return tolerance


def _fold_solve(matrix: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, int]:
    """Solve one fold's (full-rank) weighted normal equations by Cholesky; return the solution and its rank.

    Should Cholesky fail numerically, the eigendecomposition gives the pseudo-inverse solution
    on the numerical rank instead (eigenvalues of the normal equations are squared singular
    values of the weighted design: none below EIG_RCOND of the largest are kept).
    """
    try:
        return cho_solve(cho_factor(matrix, lower=True, check_finite=False), rhs, check_finite=False), len(matrix)
    except LinAlgError:
        values, vectors = eigh(matrix, check_finite=False)
        keep = values > EIG_RCOND * max(values[-1], 0.0)
        return vectors[:, keep] @ ((vectors[:, keep].T @ rhs) / values[keep]), int(keep.sum())


def cross_validate_basis(targets: Targets, train_tasks: list[Task], study: Study,
                         grid: dict[str, Iterable[int]]) -> pd.DataFrame:
    """Leave-one-task-out CV of the basis model over an order grid, on the training tasks only.

    One row per grid combination, in grid order (Fourier order slowest, incline degree
    fastest): the orders, ``n_features``, ``g_mean`` and ``g_max`` (mean and max of g,
    eq. 13, over held-out tasks and joints), ``g_mean_<joint>``, ``rank_deficient`` (the
    design lacks full rank in some fold, so the least-squares coefficients are not unique
    there) and ``min_rank`` (the lowest fold rank). Only the training tasks' targets are read.
    Each fold's fit is the one ``BasisModel.fit`` gives on the other training tasks (the
    minimum-norm solution where the design is rank deficient).

    Fast by construction: a task's design is fourier(phase) x z_task, z_task =
    bernstein(speed) x bernstein(incline) being constant within the task, so each task's
    1/SE^2-weighted normal equations are kron(Phi' W Phi, z z') and kron(Phi' W y, z). The
    per-task Fourier Gram matrices are computed once (for the largest order; smaller orders
    are leading blocks), the normal equations summed over tasks once per combination, and
    each fold subtracts the held-out task's part before solving by Cholesky. The design's
    rank is rank(Phi) * rank(Z), Z being the stacked z of the fold's tasks; when Z lacks
    full rank, the fold is solved on Z's row space (an orthonormal basis Q from its SVD:
    z -> Q'z), which is where the minimum-norm solution lies.
    """
    train_tasks = [task_key(*t) for t in train_tasks]
    if len(set(train_tasks)) != len(train_tasks):
        raise ValueError(f"cross_validate_basis: training tasks listed twice in {train_tasks}")
    if len(train_tasks) < 2:
        raise ValueError(f"cross_validate_basis: leave-one-task-out needs at least 2 training tasks, "
                         f"got {len(train_tasks)}")
    grid = {key: [int(v) for v in grid[key]] for key in ORDER_KEYS}
    # Thousands of small (<= a few hundred) Cholesky solves: one BLAS thread is many times faster
    # than several contending for shared cores, and makes the result independent of the thread count.
    with threadpool_limits(limits=1, user_api="blas"):
        return _cross_validate(targets, train_tasks, study, grid)


def _cross_validate(targets: Targets, train_tasks: list[Task], study: Study,
                    grid: dict[str, list[int]]) -> pd.DataFrame:
    subset = targets.select(train_tasks)
    n_tasks, n_joints = len(train_tasks), len(targets.joints)
    weight = 1.0 / subset.se ** 2                                            # (T, n_phase, J)
    fourier = fourier_features(targets.phase, max(grid["fourier_order"]))   # (n_phase, Fmax)
    if np.linalg.matrix_rank(fourier) < fourier.shape[1]:
        raise ValueError(f"cross_validate_basis: Fourier order {max(grid['fourier_order'])} is too high for "
                         f"{len(targets.phase)} phase points")
    weighted = np.moveaxis(weight, 1, 2)[..., None] * fourier                # (T, J, n_phase, Fmax)
    gram = np.einsum("tjpa,pb->tjab", weighted, fourier)                     # Phi' W Phi per task, joint
    moment = np.einsum("tjpa,tpj->tja", weighted, subset.mean)              # Phi' W y per task, joint
    speed_norm = normalise(np.array([t[0] for t in train_tasks]), "speed", study)
    incline_norm = normalise(np.array([t[1] for t in train_tasks]), "incline", study)
    folds = [np.delete(np.arange(n_tasks), k) for k in range(n_tasks)]

    def normal_equations(gram_part, moment_part, z_part):
        """sum_t kron(G_tj, z_t z_t'), sum_t kron(m_tj, z_t) per joint; row/column f * P + p."""
        size = gram_part.shape[-1] * z_part.shape[1]
        matrix = np.einsum("tjab,tc,td->jacbd", gram_part, z_part, z_part, optimize=True)
        return (matrix.reshape(n_joints, size, size),
                np.einsum("tja,tc->jac", moment_part, z_part).reshape(n_joints, size))

    rows = []
    for fourier_order, speed_degree, incline_degree in itertools.product(*(grid[key] for key in ORDER_KEYS)):
        n_fourier = 2 * fourier_order + 1
        z = (bernstein_features(speed_norm, speed_degree)[:, :, None]
             * bernstein_features(incline_norm, incline_degree)[:, None, :]).reshape(n_tasks, -1)  # (T, P)
        n_features = n_fourier * z.shape[1]
        g_fourier, m_fourier = gram[:, :, :n_fourier, :n_fourier], moment[:, :, :n_fourier]
        total, total_rhs = normal_equations(g_fourier, m_fourier, z)
        g = np.zeros((n_tasks, n_joints))
        ranks = []
        for k, rest in enumerate(folds):
            singular = np.linalg.svd(z[rest], compute_uv=False)
            z_rank = int(np.sum(singular > RCOND * singular[0]))
            if z_rank == z.shape[1]:
                # Full rank: the sums over all training tasks, less the held-out task's part.
                matrices = total - np.kron(g_fourier[k], z[k][:, None] * z[k][None, :])
                rhs = total_rhs - np.kron(m_fourier[k], z[k])
                z_held = z[k]
            else:
                # Rank deficient: z -> Q'z on the row space of the fold's Z, then solve there.
                q = np.linalg.svd(z[rest])[2][:z_rank].T
                matrices, rhs = normal_equations(g_fourier[rest], m_fourier[rest], z[rest] @ q)
                z_held = q.T @ z[k]
            used = []
            for j in range(n_joints):
                coef, rank = _fold_solve(matrices[j], rhs[j])
                used.append(rank)
                pred = fourier[:, :n_fourier] @ (coef.reshape(n_fourier, -1) @ z_held)
                g[k, j] = np.max(np.abs(subset.mean[k, :, j] - pred) / subset.se[k, :, j])
            ranks.append(min(used))
        row = {"fourier_order": fourier_order, "speed_degree": speed_degree, "incline_degree": incline_degree,
               "n_features": n_features, "g_mean": g.mean(), "g_max": g.max()}
        row.update({f"g_mean_{joint}": g[:, j].mean() for j, joint in enumerate(targets.joints)})
        row.update(rank_deficient=min(ranks) < n_features, min_rank=min(ranks))
        rows.append(row)
    return pd.DataFrame(rows)


def choose_basis_orders(table: pd.DataFrame, tolerance: float) -> int:
    """Index (in ``table``) of the chosen row: the rule of ``SELECTION_RULE``."""
    eligible = table[~table["rank_deficient"].astype(bool)]
    if eligible.empty:
        raise ValueError("basis model: every order combination of the CV grid is rank deficient on the "
                         "training tasks; lower the speed and incline degrees in params/baselines.yaml")
    best = eligible["g_mean"].min()
    within = eligible[eligible["g_mean"] <= best * (1 + tolerance)]
    return int(within.sort_values(["n_features", "g_mean"], kind="stable").index[0])


@dataclass
class BasisSelection:
    """The basis model's orders chosen by CV on one case's training tasks, and the CV table behind them.

    ``table``: cross_validate_basis's table plus a ``chosen`` column (exactly one True);
    ``orders``: {fourier_order, speed_degree, incline_degree}; ``seconds``: time the CV took.
    """

    table: pd.DataFrame
    orders: dict[str, int]
    tolerance: float
    train_tasks: list[Task]
    seconds: float = 0.0

    @property
    def chosen(self) -> pd.Series:
        return self.table[self.table["chosen"]].iloc[0]

    def summary(self) -> dict[str, Any]:
        """What orders.yaml holds (deterministic: no timings)."""
        eligible = self.table[~self.table["rank_deficient"].astype(bool)]
        best = eligible.loc[eligible["g_mean"].idxmin()]
        chosen = self.chosen
        return {**self.orders, "n_features": int(chosen["n_features"]), "cv_g_mean": float(chosen["g_mean"]),
                "best": {**{key: int(best[key]) for key in ORDER_KEYS}, "n_features": int(best["n_features"]),
                         "cv_g_mean": float(best["g_mean"])},
                "tolerance": float(self.tolerance), "rule": SELECTION_RULE,
                "n_combinations": int(len(self.table)), "n_rank_deficient": int(self.table["rank_deficient"].sum()),
                "cv_tasks": [list(t) for t in self.train_tasks]}


def select_basis_orders(targets: Targets, train_tasks: list[Task], study: Study,
                        params: dict[str, Any] | None = None) -> BasisSelection:
    """Cross-validate the basis orders over params' ``cv`` grid on the training tasks and choose by the rule."""
    params = load_baseline_params(study) if params is None else params
    grid, tolerance = default_cv_grid(params), cv_tolerance(params)
    start = time.perf_counter()
    table = cross_validate_basis(targets, train_tasks, study, grid)
    pick = choose_basis_orders(table, tolerance)
    table["chosen"] = table.index == pick
    orders = {key: int(table.loc[pick, key]) for key in ORDER_KEYS}
    return BasisSelection(table, orders, tolerance, [task_key(*t) for t in train_tasks],
                          time.perf_counter() - start)


# --------------------------------------------------------------------------- runs

class BaselineResults(dict):
    """What ``run_baselines`` returns: ``{name: errors frame}`` (as before), plus the basis model's CV.

    ``selection``: the BasisSelection (None when the basis model was not run); ``cv``: its
    table (as written to cv.csv); ``orders``: the chosen orders (as in orders.yaml).
    """

    def __init__(self, errors: dict[str, pd.DataFrame], selection: BasisSelection | None = None):
        super().__init__(errors)
        self.selection = selection

    @property
    def cv(self) -> pd.DataFrame | None:
        return None if self.selection is None else self.selection.table

    @property
    def orders(self) -> dict[str, Any] | None:
        return None if self.selection is None else self.selection.summary()


def run_baselines(output_dir: Path | str, case: int | str, study: Study,
                  names: Iterable[str] = BASELINE_NAMES, params: dict[str, Any] | None = None,
                  targets: Targets | None = None) -> BaselineResults:
    """Fit each baseline on the case's training tasks; write baselines/case<k>/<name>/; return errors frames.

    The basis model's orders are cross-validated on this case's training tasks within
    params' ``cv`` grid in every run (``select_basis_orders``); its folder also gets
    ``cv.csv`` (the CV table, ``chosen`` marking the pick) and ``orders.yaml``. Each folder
    is written through a scratch folder that replaces the old one only when complete.
    """
    names = list(names)
    for name in names:
        _check_name(name)  # fail before writing anything
    params = load_baseline_params(study) if params is None else params
    if "basis" in names:
        if "basis" in params:
            raise ParamsError("baseline params: fixed 'basis' orders are no longer read; the orders are chosen "
                              "by cross-validation in every run within the 'cv' grid (give one value per "
                              "list there to fix them)")
        default_cv_grid(params)  # fail on a bad grid or tolerance before writing anything
        cv_tolerance(params)
    targets = load_targets(output_dir, study) if targets is None else targets
    train_tasks = load_case(case, study)
    errors, selection = {}, None
    for name in names:
        model = fit_baseline(name, targets, train_tasks, study, params)
        predictions = predict_targets(model, targets)
        errors[name] = errors_frame(targets, predictions, train_tasks)
        final = baseline_dir(output_dir, case, name)
        final.parent.mkdir(parents=True, exist_ok=True)
        with Staging(final) as tmp:
            write_csv(predictions_frame(targets, predictions), tmp / "predictions.csv")
            write_csv(errors[name], tmp / "errors.csv")
            write_csv(continuity_frame(targets, predictions, train_tasks), tmp / "continuity.csv")
            write_csv(surface_frame(model.predict, study), tmp / "surface.csv")
            run_params = model.get_params()
            if isinstance(model, BasisModel):
                # Imported here: gaitlib.export needs Keras, this module otherwise does not.
                from .export import export_basis

                selection = model.selection
                export_basis(model, tmp / "controller.npz", study, train_tasks=train_tasks)
                write_csv(selection.table, tmp / "cv.csv")
                write_yaml(selection.summary(), tmp / "orders.yaml")
                run_params = {**run_params, "orders": "chosen by cross-validation: cv.csv, orders.yaml"}
            write_yaml({"baseline": name, "case": str(case), "synthetic": bool(targets.synthetic),
                        "train_tasks": [list(t) for t in train_tasks], "params": run_params},
                       tmp / "params.yaml")
    return BaselineResults(errors, selection)


def load_basis_selection(output_dir: Path | str, case: int | str) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A finished run's basis-model CV: (cv.csv as a frame, orders.yaml as a dict)."""
    folder = baseline_dir(output_dir, case, "basis")
    for name in ("cv.csv", "orders.yaml"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: not found; run notebooks/03_baselines.ipynb "
                                    f"with output_dir={str(output_dir)!r}, case={case!r} first")
    return pd.read_csv(folder / "cv.csv"), load_yaml(folder / "orders.yaml")
