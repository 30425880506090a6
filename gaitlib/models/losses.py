"""Training losses. Targets are packed as y_true = [mean (3), SE (3)] so each sample carries its own SE."""

from __future__ import annotations

import numpy as np
from keras import ops

LOSS_NAMES = ("proposed", "mae", "mse")


def pack_targets(mean: np.ndarray, se: np.ndarray) -> np.ndarray:
    """(N, 2J) array: the J target means, then their J standard errors."""
    return np.concatenate([mean, se], axis=-1).astype("float32")


def _split(y_true, y_pred):
    n_joints = ops.shape(y_pred)[-1]
    return y_true[..., :n_joints], y_true[..., n_joints:]


def proposed(y_true, y_pred):
    """Eq. 11: mean over samples and joints of ((mean - q) / SE)^2."""
    mean, se = _split(y_true, y_pred)
    return ops.mean(ops.square((mean - y_pred) / se), axis=-1)


def mae(y_true, y_pred):
    """Mean absolute error in degrees."""
    mean, _ = _split(y_true, y_pred)
    return ops.mean(ops.abs(mean - y_pred), axis=-1)


def mse(y_true, y_pred):
    """Mean squared error in degrees squared."""
    mean, _ = _split(y_true, y_pred)
    return ops.mean(ops.square(mean - y_pred), axis=-1)


def get_loss(name: str):
    functions = {"proposed": proposed, "mae": mae, "mse": mse}
    if name not in functions:
        raise ValueError(f"unknown loss {name!r}; valid losses: {', '.join(LOSS_NAMES)}")
    return functions[name]
