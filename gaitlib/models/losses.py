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


# NumPy float64 twins of the losses above, for the references a seed's training loss is judged against
# (docs/study.md 16): computed once per training on its targets, never inside the training itself.

def numpy_loss(pred: np.ndarray, mean: np.ndarray, se: np.ndarray, loss: str) -> float:
    """The loss ``loss`` of predictions ``pred`` against (mean, SE), over every row and joint, in float64."""
    pred, mean, se = (np.asarray(a, dtype=np.float64) for a in (pred, mean, se))
    if loss == "proposed":
        return float(np.mean(np.square((mean - pred) / se)))
    if loss == "mae":
        return float(np.mean(np.abs(mean - pred)))
    if loss == "mse":
        return float(np.mean(np.square(mean - pred)))
    raise ValueError(f"unknown loss {loss!r}; valid losses: {', '.join(LOSS_NAMES)}")


def no_skill_loss(y: np.ndarray, se: np.ndarray, loss: str, n_phase: int) -> float:
    """The loss of the no-skill fit: the mean over tasks of the targets at each phase sample and joint (speed
    and incline ignored), for every task; rows task by task, ``n_phase`` per task (``training_arrays``)."""
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 2 or len(y) % n_phase:
        raise ValueError(f"targets of shape {y.shape}: need (tasks x {n_phase} phase samples, joints)")
    by_task = y.reshape(-1, n_phase, y.shape[-1])
    curve = np.broadcast_to(by_task.mean(axis=0), by_task.shape).reshape(y.shape)
    return numpy_loss(curve, y, se, loss)


def noise_floor(se: np.ndarray, loss: str) -> float:
    """The loss of a fit that misses every target by exactly its SE: 1 (proposed), mean SE^2 (mse), mean SE (mae)."""
    se = np.asarray(se, dtype=np.float64)
    return numpy_loss(se, np.zeros_like(se), se, loss)
