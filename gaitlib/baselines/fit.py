"""Any baseline by name: fit it on a case's training tasks, predict the targets' tasks."""

from __future__ import annotations

from typing import Any

import numpy as np

from gaitlib.common.config import ParamsError, Study, Task, load_baseline_params
from gaitlib.common.runs import BASELINE_NAMES
from gaitlib.data.preprocess import Targets

from .basis import ORDER_KEYS, BasisModel, cv_tolerance, default_cv_grid, select_basis_orders
from .fsm import FSMModel
from .interpolation import InterpModel

Baseline = BasisModel | FSMModel | InterpModel
_CLASSES = {"basis": BasisModel, "fsm": FSMModel, "interp": InterpModel}


def check_baseline_name(name: str) -> None:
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
    check_baseline_name(name)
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


def check_study_baseline_params(params: dict[str, Any]) -> None:
    """What every part of the study (the main runs, leave one subject out) needs of baselines.yaml: no fixed
    'basis' orders (they are chosen by CV in every run), and a valid CV grid and tolerance; ParamsError if not."""
    if "basis" in params:
        raise ParamsError("baseline params: fixed 'basis' orders are no longer read; the orders are chosen "
                          "by cross-validation in every run within the 'cv' grid (give one value per "
                          "list there to fix them)")
    default_cv_grid(params)
    cv_tolerance(params)
