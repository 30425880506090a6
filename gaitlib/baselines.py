"""The paper's baselines (STUDY.md section 8): basis model, FSM and linear interpolation.

NumPy/SciPy only, so they run (and can be exported to a controller) without TensorFlow.
Every baseline is fitted on a case's training tasks only and predicts arbitrary
(phase in [0, 1], incline deg, speed m/s) points; ``predict_targets`` gives the
(tasks, 150, joints) array that ``metrics`` scores.
"""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd
from scipy.interpolate import LinearNDInterpolator
from scipy.linalg import lstsq
from scipy.spatial import QhullError
from scipy.special import comb

from .config import ParamsError, Study, Task, load_case, load_yaml, task_key
from .metrics import errors_frame, g_per_task, predictions_frame
from .preprocess import Targets, normalise, surface_frame
from .runs import Staging, baseline_dir, load_targets, write_csv, write_yaml

BASELINE_NAMES = ("basis", "fsm", "interp")
RCOND = 1e-10              # relative singular-value cut-off of the basis least squares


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
        for j in range(len(self.joints)):
            # Scaling rows by sqrt(1/SE^2) and solving by SVD avoids the squared condition
            # number of the normal equations; singular values below RCOND (relative) are cut,
            # so a rank-deficient design gets the minimum-norm solution, not huge coefficients.
            coef, _, rank, _ = lstsq(design * weight[:, j:j + 1], mean[:, j] * weight[:, j],
                                     cond=RCOND, lapack_driver="gelsd")
            self.coef[:, j] = coef
            self.rank_ = min(self.rank_, int(rank))
        if self.rank_ < design.shape[1]:
            warnings.warn(f"basis model (fourier {self.fourier_order}, speed {self.speed_degree}, incline "
                          f"{self.incline_degree}): design has rank {self.rank_} < {design.shape[1]} features "
                          f"on the {len(train_tasks)} training tasks; the coefficients are not unique",
                          RuntimeWarning, stacklevel=2)
        return self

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
    """Fit baseline ``name`` (basis, fsm or interp) on the training tasks; params as in baselines.yaml."""
    _check_name(name)
    if name == "basis":
        params = load_baseline_params(study) if params is None else params
        settings = params.get("basis", {})
        unknown = set(settings) - {"fourier_order", "speed_degree", "incline_degree"}
        if unknown:
            raise ParamsError(f"baseline params 'basis': unknown keys {sorted(unknown)} "
                              "(expected fourier_order, speed_degree, incline_degree)")
        return BasisModel(**settings).fit(targets, train_tasks, study)
    return _CLASSES[name]().fit(targets, train_tasks, study)


def predict_targets(model: Baseline, targets: Targets) -> np.ndarray:
    """The model's predictions for every task and phase point of the targets: (tasks, n_phase, joints)."""
    speed, incline = np.array(targets.tasks, dtype=float).T
    return model.predict(targets.phase[None, :], incline[:, None], speed[:, None])


# --------------------------------------------------------------------------- cross-validation

def default_cv_grid(params: dict[str, Any]) -> dict[str, list[int]]:
    """The order grid from baselines.yaml's ``cv`` section."""
    cv = params.get("cv", {})
    missing = {"fourier_order", "speed_degree", "incline_degree"} - set(cv)
    if missing:
        raise ParamsError(f"baseline params 'cv': missing keys {sorted(missing)}")
    return {key: [int(v) for v in cv[key]] for key in ("fourier_order", "speed_degree", "incline_degree")}


def cross_validate_basis(targets: Targets, train_tasks: list[Task], study: Study,
                         grid: dict[str, Iterable[int]]) -> pd.DataFrame:
    """Leave-one-task-out CV of the basis model over an order grid, on the training tasks only.

    Score: g (eq. 13) of each held-out task and joint; the table has one row per order
    combination with the mean and max over held-out tasks and joints, the mean per
    joint, and the fewest held-out-fold design ranks, sorted best (lowest g_mean) first.
    """
    train_tasks = [task_key(*t) for t in train_tasks]
    rows = []
    for fourier_order, speed_degree, incline_degree in itertools.product(
            grid["fourier_order"], grid["speed_degree"], grid["incline_degree"]):
        g = np.zeros((len(train_tasks), len(targets.joints)))
        ranks = []
        for k, held_out in enumerate(train_tasks):
            rest = [t for t in train_tasks if t != held_out]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # rank deficiency is what CV scores
                model = BasisModel(fourier_order, speed_degree, incline_degree).fit(targets, rest, study)
            ranks.append(model.rank_)
            one = targets.select([held_out])
            g[k] = g_per_task(one, predict_targets(model, one))[0]
        row = {"fourier_order": fourier_order, "speed_degree": speed_degree, "incline_degree": incline_degree,
               "n_features": BasisModel(fourier_order, speed_degree, incline_degree).n_features,
               "full_rank": min(ranks) == BasisModel(fourier_order, speed_degree, incline_degree).n_features,
               "g_mean": g.mean(), "g_max": g.max()}
        row.update({f"g_mean_{joint}": g[:, j].mean() for j, joint in enumerate(targets.joints)})
        rows.append(row)
    return pd.DataFrame(rows).sort_values("g_mean", kind="stable").reset_index(drop=True)


# --------------------------------------------------------------------------- runs

def run_baselines(output_dir: Path | str, case: int | str, study: Study,
                  names: Iterable[str] = BASELINE_NAMES, params: dict[str, Any] | None = None,
                  targets: Targets | None = None) -> dict[str, pd.DataFrame]:
    """Fit each baseline on the case's training tasks; write baselines/case<k>/<name>/; return errors frames."""
    names = list(names)
    for name in names:
        _check_name(name)  # fail before writing anything
    params = load_baseline_params(study) if params is None else params
    targets = load_targets(output_dir, study) if targets is None else targets
    train_tasks = load_case(case, study)
    errors = {}
    for name in names:
        model = fit_baseline(name, targets, train_tasks, study, params)
        predictions = predict_targets(model, targets)
        errors[name] = errors_frame(targets, predictions, train_tasks)
        final = baseline_dir(output_dir, case, name)
        final.parent.mkdir(parents=True, exist_ok=True)
        with Staging(final) as tmp:
            write_csv(predictions_frame(targets, predictions), tmp / "predictions.csv")
            write_csv(errors[name], tmp / "errors.csv")
            write_csv(surface_frame(model.predict, study), tmp / "surface.csv")
            if isinstance(model, BasisModel):
                # Imported here: gaitlib.export needs Keras, this module otherwise does not.
                from .export import export_basis

                export_basis(model, tmp / "controller.npz", study)
            write_yaml({"baseline": name, "case": str(case), "synthetic": bool(targets.synthetic),
                        "train_tasks": [list(t) for t in train_tasks], "params": model.get_params()},
                       tmp / "params.yaml")
    return errors
