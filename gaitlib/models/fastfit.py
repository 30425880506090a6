"""The fast training path: the same updates as ``model.fit``, far fewer wasted cycles.

What ``fit_fast`` does, and why the result is the same model as Keras' plain ``fit``:

* The same model, data, loss, Adam (Keras' own update rule and constants, the given learning
  rate), batch size, epochs, updates per epoch (a partial last batch included) and the same
  batch order as the plain path given the same ``shuffle`` and ``seed`` (below).
* A whole epoch runs as one XLA-compiled ``tf.function`` (``jit_compile=True``): a loop over
  the batches, with the data kept on the device as tensors and the batches gathered from a
  per-epoch permutation, so Python, ``tf.data`` and Keras' callbacks run once per epoch, not
  once per batch.
* The gait models see exactly one time step with zero initial state, so for every recurrent
  layer ``h0 @ recurrent_kernel`` is exactly zero and so is the recurrent kernel's gradient;
  for an LSTM, ``f * c0`` is exactly zero, so the forget gate's kernel columns and bias get a
  zero gradient too. Adam turns an exactly zero gradient (with zero moments) into an update of
  exactly zero, so in plain ``fit`` those weights never change. The fast path therefore
  computes neither that matmul nor those updates: it trains only the weights that can move
  (packed into a few contiguous tensors), with the cell's maths written out as Keras 3 does
  (LSTM gates i, f, c, o; GRU z, r, h with ``reset_after``: the model's plan, ``fast_plan``), and writes
  them back into the model at the end. The model's maths and its saved weights are those Keras would give.
* A model it does not recognise (any layer other than Dense, Reshape, LSTM, GRU,
  Bidirectional) falls back to a compiled epoch loop around ``model(x, training=True)``; the
  recognised plan is also checked against ``model(x)`` before training and falls back on any
  mismatch.

Batch order (``shuffle``, the same meaning as on the plain path, see ``gaitlib.models.training``): by
default ("epoch") a fresh seeded permutation per epoch, ``training.epoch_orders(n, seed)``, the
very orders ``training.fit_plain(shuffle="epoch", seed=seed)`` uses; "keras" is exactly the one
order Keras 3's ``model.fit(shuffle=True)`` uses (in Keras 3.16 one fixed ``stateless_shuffle``
permutation, reused every epoch), so the two paths make the same updates in the same order
either way. Deterministic given the seed (``seed=None``: drawn from NumPy's global generator,
which ``training.set_seed`` seeds).

Threads: the compiled epoch runs on TensorFlow's intra-op thread pool, so
``training.configure_threads`` (called before TensorFlow starts) fixes its thread count too.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable

import keras
import numpy as np
import pandas as pd
import tensorflow as tf

from .fast_plan import Plan, build_plan
from .fitting import Watch, check_shuffle, compile_model, epoch_orders, keras_order, order_seed, steps_per_epoch
from .losses import get_loss
from .recipe import EPSILON, PAPER, Recipe, convergence_record

BETA_1, BETA_2 = 0.9, 0.999  # keras.optimizers.Adam defaults (EPSILON: recipe.EPSILON, its default)


# ---------------------------------------------------------------------------------------------
# The compiled epoch.


class _Trainer:
    def __init__(self, model: keras.Model, loss_fn, learning_rate: float, batch_size: int,
                 use_plan: bool = True, jit_compile: bool = True, clipnorm: float | None = None,
                 plan: Plan | None = None, schedule=None, epsilon: float = EPSILON):
        """``plan``: the model's plan when the caller has built it already. ``schedule``: a Keras learning-rate
        schedule (the budget recipe's), called on the step count before each update as Keras' Adam does;
        ``learning_rate`` is then not read."""
        self.model, self.loss_fn, self.batch_size = model, loss_fn, int(batch_size)
        self.clipnorm, self.schedule, self.epsilon = clipnorm, schedule, float(epsilon)
        self.plan, self.reason = None, "generic path (asked for)"
        if use_plan:
            try:
                self.plan = plan if plan is not None else build_plan(model)
            except NotImplementedError as err:
                self.reason = f"generic path ({err})"
        if self.plan is not None:
            self.values = [tf.Variable(p.initial(), trainable=True) for p in self.plan.params]
            self.reason = "packed plan"
        else:
            self.values = list(model.trainable_variables)
        self.m = [tf.Variable(tf.zeros_like(v), trainable=False) for v in self.values]
        self.v = [tf.Variable(tf.zeros_like(v), trainable=False) for v in self.values]
        self.iterations = tf.Variable(0, dtype=tf.int64, trainable=False)
        self.lr = tf.Variable(learning_rate, dtype=tf.float32, trainable=False)  # the schedule changes it
        self.epoch_fn = tf.function(self._epoch, jit_compile=jit_compile, reduce_retracing=True)
        self.eval_fn = tf.function(self._evaluate, jit_compile=jit_compile, reduce_retracing=True)

    def _forward(self, xb, training: bool):
        if self.plan is not None:
            return self.plan.forward(xb, self.values)
        return self.model(xb, training=training)

    def _batch_loss(self, xb, yb, training=False):
        return tf.reduce_mean(self.loss_fn(yb, self._forward(xb, training)))

    def _adam(self, grads):
        # Keras' Adam reads its schedule at the step count before the update (``optimizer.learning_rate``)
        lr = self.lr if self.schedule is None else tf.cast(self.schedule(self.iterations), tf.float32)
        self.iterations.assign_add(1)
        step = tf.cast(self.iterations, tf.float32)
        alpha = lr * tf.sqrt(1 - tf.pow(tf.constant(BETA_2, tf.float32), step)) / (
            1 - tf.pow(tf.constant(BETA_1, tf.float32), step))
        for var, m, v, g in zip(self.values, self.m, self.v, grads):
            m.assign_add((g - m) * (1 - BETA_1))
            v.assign_add((tf.square(g) - v) * (1 - BETA_2))
            var.assign_sub((m * alpha) / (tf.sqrt(v) + self.epsilon))

    def _train_batch(self, xb, yb):
        with tf.GradientTape() as tape:
            loss = self._batch_loss(xb, yb, training=True)
        grads = tape.gradient(loss, self.values)
        if self.clipnorm:
            grads = _clip_by_global_norm(grads, self.clipnorm)
        self._adam(grads)
        return loss

    def _epoch(self, x, y, order):
        """All full batches of one epoch, then the partial last one if any: summed loss."""
        n, b = x.shape[0], self.batch_size
        full, rest = divmod(n, b)
        total = tf.constant(0.0, tf.float32)
        if full:
            batches = tf.reshape(order[:full * b], (full, b))
            for s in tf.range(full):
                idx = batches[s]
                total += self._train_batch(tf.gather(x, idx), tf.gather(y, idx)) * b
        if rest:
            idx = order[full * b:]
            total += self._train_batch(tf.gather(x, idx), tf.gather(y, idx)) * rest
        return total / n

    def _evaluate(self, x, y):
        return self._batch_loss(x, y, training=False)

    def restart(self, model: keras.Model, plan: Plan, learning_rate: float, schedule=None) -> None:
        """Train ``model`` from its own initial weights with the compiled epoch already traced for a model
        of the same plan (and schedule: its configuration is in the trainer's key, its numbers in the trace):
        the values, Adam's moments and step count set as a new trainer would set them."""
        self.model, self.plan, self.schedule = model, plan, schedule
        for variable, param in zip(self.values, plan.params):
            variable.assign(param.initial())
        for slot in (*self.m, *self.v):
            slot.assign(tf.zeros_like(slot))
        self.iterations.assign(0)
        self.lr.assign(learning_rate)

    def write_back(self) -> None:
        if self.plan is None:
            return
        for param, value in zip(self.plan.params, self.values):
            full = np.asarray(param.variable.numpy())
            param.variable.assign(param.insert(full, value.numpy()).astype(full.dtype))


def _clip_by_global_norm(grads, clip_norm: float):
    """Keras' ``global_clipnorm`` (``optimizers.base_optimizer.clip_by_global_norm``): the same
    scale, NaN for a non-finite norm. The skipped weights' gradients are exactly zero, so the norm
    over the trained weights is the norm over all of them."""
    norm = tf.linalg.global_norm(grads)
    scale = clip_norm * tf.minimum(1.0 / norm, 1.0 / clip_norm) + (norm - norm)
    return [g * scale for g in grads]


class _TrainerAsModel:
    """What Keras' callbacks touch of a model (``optimizer.learning_rate``, ``get_weights``,
    ``set_weights``, ``stop_training``), backed by the trainer's packed weights, so that the recipe's
    own Keras callbacks drive the fast path exactly as they drive ``model.fit``."""

    class _Optimizer:
        def __init__(self, trainer):
            self._trainer = trainer

        @property
        def learning_rate(self) -> float:
            """The rate the next update uses: a schedule's at the trainer's step count, as Keras' Adam reads it."""
            trainer = self._trainer
            if trainer.schedule is not None:
                return float(keras.ops.convert_to_numpy(trainer.schedule(trainer.iterations)))
            return float(trainer.lr.numpy())

        @learning_rate.setter
        def learning_rate(self, value):
            if self._trainer.schedule is not None:  # as Keras' optimizer refuses it
                raise TypeError("the learning rate is a schedule: it cannot be set")
            self._trainer.lr.assign(float(value))

    def __init__(self, trainer: _Trainer):
        self.trainer, self.stop_training = trainer, False
        self.optimizer = self._Optimizer(trainer)

    def get_weights(self) -> list[np.ndarray]:
        return [v.numpy().copy() for v in self.trainer.values]

    def set_weights(self, weights: list[np.ndarray]) -> None:
        for variable, value in zip(self.trainer.values, weights):
            variable.assign(value)


# Compiling the epoch costs seconds per model (more than the training of a test profile); the seeds of a run
# share one architecture, so a trainer is kept per plan and restarted for the next model of that plan. The
# compiled maths only read the trainer's own variables, so a restarted trainer makes the very same updates.
# A trainer in use is out of the dict (taken with pop, given back when its training ends): never shared.
_TRAINERS: dict[tuple, _Trainer] = {}
_KEPT_TRAINERS = 4


def _trainer_for(model: keras.Model, loss, loss_fn, learning_rate: float, batch_size: int, use_plan: bool,
                 jit_compile: bool, clipnorm: float | None, n_rows: int, schedule=None,
                 epsilon: float = EPSILON) -> tuple[_Trainer, tuple | None]:
    """A trainer for ``model`` and the key to give it back under: a kept one of the same plan, loss, settings,
    schedule and number of training rows (the epoch's loop is traced for one size and schedule) restarted,
    else a new one."""
    plan, key = None, None
    if use_plan and isinstance(loss, str):
        try:
            plan = build_plan(model)
        except NotImplementedError:
            pass  # the new trainer below records why
    if plan is not None:
        key = (tuple(plan.description), tuple(tuple(p.variable.shape) for p in plan.params), loss, int(batch_size),
               bool(jit_compile), clipnorm, int(n_rows), _schedule_key(schedule), float(epsilon))
        kept = _TRAINERS.pop(key, None)
        if kept is not None:
            kept.restart(model, plan, learning_rate, schedule)
            return kept, key
    return _Trainer(model, loss_fn, learning_rate, batch_size, use_plan=use_plan, jit_compile=jit_compile,
                    clipnorm=clipnorm, plan=plan, schedule=schedule, epsilon=epsilon), key


def _schedule_key(schedule) -> str | None:
    """A schedule's configuration (its class and numbers), part of a kept trainer's key: the trace holds them."""
    if schedule is None:
        return None
    return json.dumps(keras.optimizers.schedules.serialize(schedule), sort_keys=True, default=str)


def _give_back(trainer: _Trainer, key: tuple | None) -> None:
    """Keep a finished trainer of the packed plan for the next model of its key (the most recent last)."""
    if key is None or trainer.plan is None:
        return
    _TRAINERS[key] = trainer
    while len(_TRAINERS) > _KEPT_TRAINERS:
        _TRAINERS.pop(next(iter(_TRAINERS)))


def _check_plan(trainer: _Trainer, x: np.ndarray) -> None:
    """Fall back to the generic path if the plan's forward pass differs from the model's."""
    if trainer.plan is None:
        return
    sample = tf.constant(x[: min(len(x), 64)])
    ours = trainer.plan.forward(sample, trainer.values).numpy()
    theirs = np.asarray(trainer.model(sample, training=False))
    scale = max(1.0, float(np.abs(theirs).max()))
    if ours.shape != theirs.shape or not np.allclose(ours, theirs, rtol=1e-4, atol=1e-4 * scale):
        warnings.warn(f"fastfit: the packed plan of {trainer.model.name!r} does not reproduce the "
                      "model's outputs; using the generic compiled path", RuntimeWarning, stacklevel=3)
        trainer.__init__(trainer.model, trainer.loss_fn, float(trainer.lr.numpy()), trainer.batch_size,
                         use_plan=False, clipnorm=trainer.clipnorm, schedule=trainer.schedule,
                         epsilon=trainer.epsilon)


def _log_line(label, done, epochs, logs, start):
    metrics = "  ".join(f"{k} {v:.4g}" for k, v in logs.items())
    print(f"{label}epoch {done}/{epochs}  {metrics}  ({time.perf_counter() - start:.1f} s)", flush=True)


def fit_fast(model: keras.Model, x: np.ndarray, y: np.ndarray, *, loss, learning_rate: float,
             batch_size: int, epochs: int, validation_data=None, verbose: bool = True,
             label: str = "", shuffle: str = "epoch", seed: int | None = None, jit_compile: bool = True,
             use_plan: bool = True, recipe: Recipe = PAPER,
             progress: Callable[[int], None] | None = None, watch: Watch | None = None) -> pd.DataFrame:
    """Train ``model`` in place like ``training.fit_plain``; history with epoch, loss[, val_loss].

    ``recipe`` (``gaitlib.models.recipe``): clipping, schedule, stop rule and best weights, by the
    same Keras callbacks as the plain path, called after every compiled epoch; ``epochs`` is then
    a cap (``converge``) or not read (``budget``: the model family's budget, and Adam's rate the recipe's
    schedule, called per update inside the compiled epoch). The history's ``attrs["convergence"]`` says
    how the training ended.

    ``shuffle``: "epoch" (default) a fresh permutation each epoch from ``seed``
    (``training.epoch_orders``; ``seed=None``: drawn from NumPy's global generator, which
    ``training.set_seed`` seeds), the same orders as ``fit_plain(shuffle="epoch", seed=seed)``;
    "keras" the very batch order of Keras 3's ``model.fit(..., shuffle=True)`` on arrays: Keras
    3.16 draws ``stateless_shuffle(range(n), seed=[0, 0])`` once and, as its dataset is traced
    once, reuses it in every epoch, whatever the seed; "none" keeps the data order.
    ``jit_compile`` and ``use_plan`` exist for benchmarks.
    """
    loss_fn = get_loss(loss) if isinstance(loss, str) else loss
    x = np.asarray(x, dtype="float32")
    y = np.asarray(y, dtype="float32")
    if len(x) != len(y) or len(x) == 0:
        raise ValueError(f"x has {len(x)} rows and y {len(y)}: need the same, non-zero number")
    epochs = recipe.epochs_for(model, epochs)  # the budget recipe: the model family's budget
    # Under the budget recipe, Adam's rate is a schedule: the very object the plain path's Adam gets (built here the
    # same way), which the compiled epoch calls on its own step count.
    rate = recipe.learning_rate(learning_rate, epochs, steps_per_epoch(len(x), batch_size))
    schedule = None if isinstance(rate, float) else rate
    if isinstance(loss, str):  # as fit_plain leaves it: compiled, ready to evaluate
        if recipe.budgeted:
            model.compile(optimizer=recipe.optimizer(schedule), loss=loss_fn)
        else:
            compile_model(model, loss, learning_rate)
    check_shuffle(shuffle)
    fixed_order, orders = None, None
    if shuffle == "epoch":
        orders = epoch_orders(len(x), order_seed(seed))
    elif shuffle == "keras":
        fixed_order = tf.constant(keras_order(len(x)).astype("int32"))
    else:
        fixed_order = tf.range(len(x), dtype=tf.int32)
    trainer, key = _trainer_for(model, loss, loss_fn, learning_rate, batch_size, use_plan, jit_compile,
                                recipe.clipnorm, len(x), schedule, recipe.epsilon if recipe.budgeted else EPSILON)
    _check_plan(trainer, x)
    callbacks = recipe.callbacks()
    shim = _TrainerAsModel(trainer)
    for callback in callbacks:
        callback.set_model(shim)
        callback.on_train_begin()
    xt, yt = tf.constant(x), tf.constant(y)
    val = None
    if validation_data is not None:
        vx, vy = validation_data[:2]
        val = (tf.constant(np.asarray(vx, "float32")), tf.constant(np.asarray(vy, "float32")))
    every = max(1, epochs // 20)
    history: dict[str, list[float]] = {"loss": []}
    if val is not None:
        history["val_loss"] = []
    seconds: list[float] = []
    start = time.perf_counter()
    try:
        for epoch in range(epochs):
            began = time.perf_counter()
            for callback in callbacks:
                callback.on_epoch_begin(epoch)
            order = fixed_order if fixed_order is not None else tf.constant(next(orders).astype("int32"))
            history["loss"].append(float(trainer.epoch_fn(xt, yt, order)))
            if val is not None:
                history["val_loss"].append(float(trainer.eval_fn(*val)))
            seconds.append(time.perf_counter() - began)
            done = epoch + 1
            logs = {k: v[-1] for k, v in history.items()}
            for callback in callbacks:
                callback.on_epoch_end(epoch, logs)
            if "learning_rate" in logs:  # the schedule logs the rate the epoch ran at, as in model.fit
                history.setdefault("learning_rate", []).append(logs["learning_rate"])
            if verbose and (done % every == 0 or done == epochs or done == 1 or shim.stop_training):
                _log_line(label, done, epochs, {**logs, "lr": shim.optimizer.learning_rate}, start)
            if progress is not None:  # watches only: told the epochs done
                progress(done)
            if watch is not None:  # analysis only (the seed pool): the weights as they are now, never the stop
                watch(done, lambda inputs: trainer._forward(tf.constant(np.asarray(inputs, "float32")), False).numpy())
            if shim.stop_training:
                break
        for callback in callbacks:
            callback.on_train_end()  # restores the best weights
    finally:
        trainer.write_back()  # the model holds what was trained, even after an interruption
        _give_back(trainer, key)
    frame = pd.DataFrame(history)
    frame.insert(0, "epoch", np.arange(1, len(frame) + 1))
    frame.attrs.update(epoch_seconds=seconds, path=trainer.reason,  # the first epoch includes compiling
                       convergence=convergence_record(recipe, callbacks, history["loss"], epochs,
                                                      time.perf_counter() - start))
    return frame


def describe(model: keras.Model) -> str:
    """How fit_fast would train this model (for logs and the benchmark)."""
    try:
        plan = build_plan(model)
    except NotImplementedError as err:
        return f"generic compiled path ({err})"
    return (" -> ".join(plan.description) + f"; {plan.skipped_weights} weights with exactly zero "
            f"gradient skipped; {plan.forward_macs} forward MACs/sample")
