"""What both training paths (``training.fit_plain`` and ``fastfit.fit_fast``) share: compiling a model,
and the batch order (``shuffle``; see ``gaitlib.models.training``'s docstring for the three orders)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import keras
import numpy as np

from .losses import get_loss

SHUFFLES = ("epoch", "keras", "none")
# An analysis hook of both paths: told (epochs done, predict) after every epoch; predict(inputs) gives the outputs of
# the weights as they are then. It only watches: it never sees the stop rule and changes no number.
Watch = Callable[[int, Callable[[np.ndarray], np.ndarray]], None]


def check_shuffle(shuffle: str) -> str:
    if shuffle not in SHUFFLES:
        raise ValueError(f"shuffle={shuffle!r}: expected one of {', '.join(map(repr, SHUFFLES))}")
    return shuffle


def order_seed(seed: int | None) -> int:
    """The seed of the "epoch" batch order: ``seed``, or one drawn from NumPy's global generator."""
    return int(np.random.randint(0, 2**31 - 1)) if seed is None else int(seed)


def epoch_orders(n: int, seed: int) -> Iterator[np.ndarray]:
    """The "epoch" batch order: one fresh permutation of range(n) per epoch, fixed by ``seed``."""
    rng = np.random.default_rng(int(seed))
    while True:
        yield rng.permutation(n)


def keras_order(n: int) -> np.ndarray:
    """The one permutation Keras 3.16's ``model.fit(shuffle=True)`` on arrays uses in every epoch."""
    import tensorflow as tf

    return tf.random.experimental.stateless_shuffle(tf.range(n, dtype=tf.int64),
                                                    seed=tf.constant([0, 0], tf.int32)).numpy()


def compile_model(model: keras.Model, loss: str, learning_rate: float, clipnorm: float | None = None,
                  **compile_options) -> keras.Model:
    """Adam at ``learning_rate``; ``clipnorm``: its gradients clipped by global norm (Keras' ``global_clipnorm``)."""
    model.compile(optimizer=keras.optimizers.Adam(learning_rate=learning_rate, global_clipnorm=clipnorm),
                  loss=get_loss(loss), **compile_options)
    return model


def steps_per_epoch(n_rows: int, batch_size: int) -> int:
    """Optimizer steps per epoch: the full batches and a partial last one (both paths)."""
    return max(1, math.ceil(int(n_rows) / int(batch_size)))
