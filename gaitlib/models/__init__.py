"""Learned models: the seven architectures, the losses, both training paths, the Bayesian search, and the export.

Takes in: ``Targets`` as training arrays (inputs, mean, SE) and a profile's settings. Gives out: trained Keras
models (``model.keras``), their training history, and ``controller.npz`` files for ``gaitlib.deploy``.
"""

from .architectures import (
    ENSEMBLES,
    MODEL_NAMES,
    SINGLE_MODELS,
    UnsupportedModel,
    build_model,
    check_model_name,
    ensemble_model,
    load_model,
    one_step_layers,
    save_model,
)

__all__ = ["ENSEMBLES", "MODEL_NAMES", "SINGLE_MODELS", "UnsupportedModel", "build_model", "check_model_name",
           "ensemble_model", "load_model", "one_step_layers", "save_model"]
