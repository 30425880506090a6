"""Training a gait model: threads, seeding, batch order, the plain ``model.fit`` path, readable progress.

Before building each model: ``configure_threads(study.training_threads)`` (once per process, before
TensorFlow runs its first op; the same count again is a no-op), then ``set_seed(seed)``. Then
``fit(model, x, y, fast=..., loss=..., learning_rate=..., batch_size=..., epochs=..., label=...,
shuffle=..., seed=...)``.

Batch order (``shuffle``, the same on the plain and the fast path):

* ``"epoch"`` (default): a fresh permutation every epoch, as Keras 2 (the paper's) ``fit`` did,
  drawn from ``numpy.random.default_rng(seed)``: epoch k uses the k-th ``rng.permutation(n)``
  (``epoch_orders``), so the order is fixed by the seed and identical on both paths.
  ``seed=None`` draws the order seed from NumPy's global generator (which ``set_seed`` seeds).
* ``"keras"``: Keras 3's own ``model.fit(shuffle=True)`` order: in Keras 3.16 one fixed
  permutation (``stateless_shuffle`` with seed ``[0, 0]``), reused every epoch, whatever the
  seed (``keras_order``). Kept for the fast-vs-plain equivalence tests.
* ``"none"``: the data order.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import contextmanager
from contextvars import ContextVar

import keras
import numpy as np
import pandas as pd

from .fitting import (
    SHUFFLES,
    Watch,
    check_shuffle,
    compile_model,
    epoch_orders,
    keras_order,
    order_seed,
    steps_per_epoch,
)
from .losses import get_loss
from .recipe import PAPER, Recipe, convergence_record

__all__ = ["SHUFFLES", "check_shuffle", "compile_model", "compile_for", "epoch_orders", "keras_order", "order_seed",
           "configure_threads", "set_seed", "fit", "fit_plain", "history_frame", "steps_per_epoch", "EpochLog",
           "Recipe"]

def configure_threads(threads: int) -> None:
    """Fix TensorFlow's intra-op and inter-op thread pools, and NumPy's BLAS, to ``threads`` threads each.

    Floating-point sums (and so trained weights, and the predictions the exported controller
    computes with NumPy) depend on how work is split over threads, so every training uses the
    same count (``training_threads`` in params/study.yaml), whatever the machine, ``--jobs`` or
    environment (``TF_NUM_INTRAOP_THREADS``, ``OPENBLAS_NUM_THREADS`` etc. are overridden). The
    XLA-compiled fast path runs on the same intra-op pool. Must be called before TensorFlow
    initialises its runtime (its first op); calling it again with the same count is a no-op.
    RuntimeError if the runtime already runs with other thread settings.
    """
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads={threads}: need at least 1 thread")
    _pin_kernels()
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads, user_api="blas")  # for the rest of the process: the BLAS sgemm's sums
    import tensorflow as tf

    current = (tf.config.threading.get_intra_op_parallelism_threads(),
               tf.config.threading.get_inter_op_parallelism_threads())
    if current == (threads, threads):
        return
    try:
        tf.config.threading.set_intra_op_parallelism_threads(threads)
        tf.config.threading.set_inter_op_parallelism_threads(threads)
    except RuntimeError as err:
        shown = ", ".join(f"{kind}-op {n if n else 'default (0)'}" for kind, n in zip(("intra", "inter"), current))
        raise RuntimeError(
            f"configure_threads({threads}): TensorFlow's runtime is already initialised with {shown} threads "
            f"and its thread pools cannot change now ({err}). Restart the kernel / process and call "
            f"gaitlib.models.training.configure_threads({threads}) before running any TensorFlow op (e.g. first thing "
            "after importing gaitlib.models.training), so that every training uses the same threads.") from err


def _pin_kernels() -> None:
    """oneDNN's and XLA's CPU pins (``common.cpu_pins.CPU_PINS``) for a process started without them, such as a
    notebook opened by hand: both libraries read them when they first run, which is after import. (OpenBLAS reads
    its pin when NumPy loads: only a process started with it has it, as the batch's jobs are.)"""
    from gaitlib.common.cpu_pins import CPU_PINS, pins_off, with_cpu_pins

    if pins_off(os.environ):
        return
    chosen = {"ONEDNN_MAX_CPU_ISA": "ONEDNN_MAX_CPU_ISA" in os.environ,
              "XLA_FLAGS": "--xla_cpu_max_isa" in os.environ.get("XLA_FLAGS", "")}  # a process's own choice stays
    os.environ.update(with_cpu_pins(dict(os.environ), {k: CPU_PINS[k] for k, given in chosen.items() if not given}))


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


class _OneTraining(keras.callbacks.Callback):
    """The recipe's callbacks across the one-epoch ``model.fit`` calls of the "epoch" batch order:
    begun once, told every batch and epoch, so their waits, best loss and best weights span the
    whole training (each ``model.fit`` would otherwise reset them)."""

    def __init__(self, callbacks: list[keras.callbacks.Callback]):
        super().__init__()
        self.callbacks, self.stop = callbacks, False

    def set_model(self, model):
        super().set_model(model)
        for callback in self.callbacks:
            callback.set_model(model)

    def on_epoch_begin(self, epoch, logs=None):
        for callback in self.callbacks:
            callback.on_epoch_begin(epoch, logs)

    def on_train_batch_end(self, batch, logs=None):
        for callback in self.callbacks:
            callback.on_train_batch_end(batch, logs)

    def on_epoch_end(self, epoch, logs=None):
        for callback in self.callbacks:
            callback.on_epoch_end(epoch, logs)
        self.stop = self.stop or bool(self.model.stop_training)


def fit_plain(model: keras.Model, x: np.ndarray, y: np.ndarray, *, loss: str, learning_rate: float,
              batch_size: int, epochs: int, validation_data=None, verbose: bool = True,
              label: str = "", shuffle: str = "epoch", seed: int | None = None,
              recipe: Recipe = PAPER, progress: Callable[[int], None] | None = None,
              watch: Watch | None = None) -> pd.DataFrame:
    """Keras' own ``model.fit``: the reference path. Returns the history, one row per epoch.

    ``shuffle``/``seed``: the batch order (module docstring). "epoch" runs one ``model.fit``
    epoch per permutation of ``epoch_orders`` (``shuffle=False`` on the permuted arrays; the
    optimizer state carries over), "keras" one ``model.fit(shuffle=True)``, "none" one
    ``model.fit(shuffle=False)``. ``recipe``: Keras' ``global_clipnorm`` and the recipe's Keras
    callbacks (``gaitlib.models.recipe``); ``epochs`` is then a cap (``converge``), or not read
    (``budget``: the model family's budget, Adam's rate the recipe's schedule, ``compile_for``).
    ``attrs["convergence"]`` says how the training ended.
    """
    check_shuffle(shuffle)
    epochs = recipe.epochs_for(model, epochs)
    compile_for(model, loss, learning_rate, recipe, epochs, steps_per_epoch(len(x), batch_size))
    recipe_callbacks = recipe.callbacks()
    start = time.perf_counter()
    logging = [EpochLog(epochs, label=label)] if verbose else []
    options = {"batch_size": batch_size, "validation_data": validation_data, "verbose": 0}
    if shuffle != "epoch":
        reporting = [keras.callbacks.LambdaCallback(on_epoch_end=lambda epoch, _: progress(epoch + 1))] if progress \
            else []
        reporting += [keras.callbacks.LambdaCallback(on_epoch_end=lambda epoch, _: watch(epoch + 1, _predictor(model)))
                      ] if watch else []
        history = model.fit(x, y, epochs=epochs, shuffle=shuffle == "keras",
                            callbacks=logging + recipe_callbacks + reporting, **options)
        return _finished(history.history, recipe, recipe_callbacks, epochs, start)
    x, y = np.asarray(x), np.asarray(y)
    if len(x) != len(y):
        raise ValueError(f"x has {len(x)} rows and y {len(y)}: need the same number")
    orders = epoch_orders(len(x), order_seed(seed))
    training = _OneTraining(recipe_callbacks)
    training.set_model(model)
    for callback in recipe_callbacks:
        callback.on_train_begin()
    merged: dict[str, list[float]] = {}
    for epoch in range(epochs):
        order = next(orders)
        history = model.fit(x[order], y[order], epochs=epoch + 1, initial_epoch=epoch, shuffle=False,
                            callbacks=[*logging, training], **options)
        for key, values in history.history.items():
            merged.setdefault(key, []).extend(values)
        if progress is not None:
            progress(epoch + 1)
        if watch is not None:
            watch(epoch + 1, _predictor(model))
        if training.stop:
            break
    for callback in recipe_callbacks:
        callback.on_train_end()  # restores the best weights
    return _finished(merged, recipe, recipe_callbacks, epochs, start)


def compile_for(model: keras.Model, loss: str, learning_rate: float, recipe: Recipe, epochs: int,
                steps: int) -> keras.Model:
    """Compile ``model`` for ``recipe``: Adam at ``learning_rate`` with the recipe's clipping, or under ``budget``
    Adam whose learning rate is the recipe's schedule over ``epochs`` x ``steps`` (its clipping and epsilon)."""
    if not recipe.budgeted:
        return compile_model(model, loss, learning_rate, clipnorm=recipe.clipnorm)
    model.compile(optimizer=recipe.optimizer(recipe.learning_rate(learning_rate, epochs, steps)),
                  loss=get_loss(loss))
    return model


def _predictor(model: keras.Model) -> Callable[[np.ndarray], np.ndarray]:
    return lambda inputs: np.asarray(model(np.asarray(inputs, "float32"), training=False))


_WATCH: ContextVar[Watch | None] = ContextVar("gaitlib_training_watch", default=None)


@contextmanager
def watching(watch: Watch):
    """Every ``fit`` inside the block tells ``watch`` (epochs done, predict) after each epoch: for analysis only
    (the seed pool's E against epochs); it sees the weights, never the stop rule, and changes no number."""
    token = _WATCH.set(watch)
    try:
        yield
    finally:
        _WATCH.reset(token)


def _finished(history: dict[str, list[float]], recipe: Recipe, callbacks, cap: int, start: float) -> pd.DataFrame:
    frame = history_frame(history)
    frame.attrs["convergence"] = convergence_record(recipe, callbacks, list(history.get("loss", [])), cap,
                                                    time.perf_counter() - start)
    return frame


def history_frame(history: dict[str, list[float]]) -> pd.DataFrame:
    frame = pd.DataFrame(history)
    frame.insert(0, "epoch", np.arange(1, len(frame) + 1))
    return frame


def fit(model: keras.Model, x: np.ndarray, y: np.ndarray, *, fast: bool = True, loss: str, learning_rate: float,
        batch_size: int, epochs: int, validation_data=None, verbose: bool = True, label: str = "",
        shuffle: str = "epoch", seed: int | None = None, recipe: Recipe = PAPER,
        progress: Callable[[int], None] | None = None, **fast_options) -> pd.DataFrame:
    """Train with the fast path (same updates, fewer wasted cycles) or Keras' plain fit.

    ``shuffle`` and ``seed`` mean the same on both paths (module docstring): with the same
    values both make their updates over the same batches in the same order; ``recipe``
    (``gaitlib.models.recipe``) the same clipping, schedule, stop and best weights. ``fast_options``
    (``jit_compile``, ``use_plan``) go to ``fastfit.fit_fast`` only. ``progress``: told the epochs done after each
    epoch (the batch's progress line); it only watches.
    """
    options = {"loss": loss, "learning_rate": learning_rate, "batch_size": batch_size, "epochs": epochs,
               "validation_data": validation_data, "verbose": verbose, "label": label,
               "shuffle": check_shuffle(shuffle), "seed": seed, "recipe": recipe, "progress": progress,
               "watch": _WATCH.get()}
    if fast:
        from .fastfit import fit_fast

        return fit_fast(model, x, y, **options, **fast_options)
    if fast_options:
        raise TypeError(f"fit(fast=False): {', '.join(fast_options)} only apply to the fast path")
    return fit_plain(model, x, y, **options)
