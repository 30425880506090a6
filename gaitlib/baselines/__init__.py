"""The paper's baselines (docs/study.md section 8): the basis model with its order CV, the FSM and interpolation.

NumPy/SciPy only. Takes in: ``Targets`` and a case's training tasks. Gives out: fitted baselines that predict any
(phase, incline, speed), their (tasks, 150, joints) predictions, and their ``controller.npz`` (``export``), which
the study predicts through, as it does a learned model's (``gaitlib.study.baseline_runs.run_baselines`` writes
their run folders).
"""

from .basis import (
    ORDER_KEYS,
    SELECTION_RULE,
    BasisModel,
    BasisSelection,
    basis_design,
    bernstein_features,
    choose_basis_orders,
    cross_validate_basis,
    cv_tolerance,
    default_cv_grid,
    fourier_features,
    select_basis_orders,
)
from .fit import (
    BASELINE_NAMES,
    Baseline,
    check_baseline_name,
    check_study_baseline_params,
    fit_baseline,
    predict_targets,
)
from .fsm import FSMModel
from .interpolation import InterpModel

__all__ = ["ORDER_KEYS", "SELECTION_RULE", "BasisModel", "BasisSelection", "basis_design", "bernstein_features",
           "choose_basis_orders", "cross_validate_basis", "cv_tolerance", "default_cv_grid", "fourier_features",
           "select_basis_orders", "FSMModel", "InterpModel", "BASELINE_NAMES", "Baseline",
           "check_baseline_name", "check_study_baseline_params", "fit_baseline", "predict_targets"]
