"""Embry et al.'s basis model (docs/study.md section 8): Fourier series in phase x Bernstein polynomials in speed
and incline, fitted by weighted least squares, with its orders chosen by leave-one-task-out CV on the
case's training tasks within the grid in params/baselines.yaml."""

from __future__ import annotations

import itertools
import time
import warnings
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np
import pandas as pd
from scipy.linalg import LinAlgError, cho_factor, cho_solve, eigh, lstsq
from scipy.special import comb
from threadpoolctl import threadpool_limits

from gaitlib.common.config import ParamsError, Study, Task, load_baseline_params, task_key
from gaitlib.data.preprocess import Targets, normalise

RCOND = 1e-10              # relative singular-value cut-off of the basis least squares
EIG_RCOND = 1e-12          # relative eigenvalue cut-off of the CV's normal equations (numerical rank)
ORDER_KEYS = ("fourier_order", "speed_degree", "incline_degree")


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

    def controller_block(self) -> tuple[str, dict, dict[str, np.ndarray]]:
        """What its controller.npz holds of it (``baselines.export``): kind, spec block, arrays."""
        coef = getattr(self, "coef", None)
        if coef is None:
            raise ValueError("basis model is not fitted (no coef)")
        block = {"fourier_order": self.fourier_order, "speed_degree": self.speed_degree,
                 "incline_degree": self.incline_degree, "coef": "coef",
                 "design": "row-wise Kronecker product fourier(phase) x bernstein(speed) x bernstein(incline), "
                           "incline index fastest; fourier columns 1, cos(2 pi k phase), sin(2 pi k phase)"}
        return "basis", block, {"coef": np.asarray(coef, dtype=np.float64)}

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


