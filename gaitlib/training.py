"""Training a gait model: seeding, the plain ``model.fit`` path, readable progress."""

from __future__ import annotations

import os
import time

import keras
import numpy as np
import pandas as pd

from .losses import get_loss


def set_seed(seed: int) -> None:
    """Seed Python, NumPy and TensorFlow and make TensorFlow's ops deterministic."""
    import tensorflow as tf

    os.environ.setdefault("TF_DETERMINISTIC_OPS", "1")
    keras.utils.set_random_seed(int(seed))
    tf.config.experimental.enable_op_determinism()


class EpochLog(keras.callbacks.Callback):
    """Prints about twenty lines per fit, not one per batch, so a notebook stays readable."""

    def __init__(self, epochs: int, lines: int = 20, label: str = ""):
        super().__init__()
        self.epochs, self.every, self.label = epochs, max(1, epochs // lines), label
        self.start = time.perf_counter()

    def on_epoch_end(self, epoch, logs=None):
        done = epoch + 1
        if done % self.every == 0 or done == self.epochs or done == 1:
            metrics = "  ".join(f"{k} {v:.4g}" for k, v in (logs or {}).items())
            print(f"{self.label}epoch {done}/{self.epochs}  {metrics}  "
                  f"({time.perf_counter() - self.start:.1f} s)", flush=True)


def compile_model(model: keras.Model, loss: str, learning_rate: float, **compile_options) -> keras.Model:
    model.compile(optimizer=keras.optimizers.Adam(learning_rate=learning_rate), loss=get_loss(loss),
                  **compile_options)
    return model


def fit_plain(model: keras.Model, x: np.ndarray, y: np.ndarray, *, loss: str, learning_rate: float,
              batch_size: int, epochs: int, validation_data=None, verbose: bool = True,
              label: str = "") -> pd.DataFrame:
    """Keras' own ``model.fit``: the reference path. Returns the history, one row per epoch."""
    compile_model(model, loss, learning_rate)
    callbacks = [EpochLog(epochs, label=label)] if verbose else []
    history = model.fit(x, y, batch_size=batch_size, epochs=epochs, shuffle=True,
                        validation_data=validation_data, verbose=0, callbacks=callbacks)
    return history_frame(history.history)


def history_frame(history: dict[str, list[float]]) -> pd.DataFrame:
    frame = pd.DataFrame(history)
    frame.insert(0, "epoch", np.arange(1, len(frame) + 1))
    return frame


def fit(model: keras.Model, x: np.ndarray, y: np.ndarray, *, fast: bool = True, **options) -> pd.DataFrame:
    """Train with the fast path (same updates, fewer wasted cycles) or Keras' plain fit."""
    if fast:
        from .fastfit import fit_fast

        return fit_fast(model, x, y, **options)
    return fit_plain(model, x, y, **options)
