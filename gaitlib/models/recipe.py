"""The training recipe (docs/study.md section 16): how every training runs, on both training paths.

``converge`` (the study's): Adam with gradient clipping by global norm; the learning rate cut by
``lr_factor`` when the training loss has not improved by a relative ``min_delta`` for
``lr_patience`` epochs (Keras' ``ReduceLROnPlateau``); the profile's ``epochs`` as a cap, training
stopping when the training loss has not improved by a relative ``min_delta`` for ``stop_patience``
epochs (Keras' ``EarlyStopping``), keeping the weights of the epoch with the lowest training loss;
a non-finite loss stops the seed at once (Keras' ``TerminateOnNaN``). The monitored loss is the
training loss: it sees no test task. Thresholds: ``recipe`` in params/study.yaml.

``budget``: a fixed number of epochs per model family (``FAMILIES``: the DNN ``dense``, LSTM and GRU
``recurrent``, BiLSTM and BiGRU ``bidirectional``; an ensemble trains nothing of its own, its members
train under theirs), the profile's ``epochs`` not read; Adam with gradient clipping by global norm and
its learning rate a Keras schedule stepped once per batch: a linear warm-up from 0 to the profile's
``learning_rate`` over ``warmup_epochs``, then a decay to ``floor`` x that rate at the end of the last
epoch, linear (``PolynomialDecay(power=1)`` after ``WarmupThen``'s warm-up) or cosine (``CosineDecay``
with ``warmup_target``/``warmup_steps``); no plateau cut, no early stop; the weights of the last epoch
(of the last finite one if the loss became non-finite, which still stops the seed at once). Settings:
``recipe.budget`` in params/study.yaml.

``paper``: the paper's procedure: a fixed number of epochs, no clipping, no schedule, the weights
of the last epoch.

Both paths (``training.fit_plain`` and ``fastfit.fit_fast``) drive the very same Keras callback
objects, built here, after every epoch, so they make the same decisions from the same losses; under
``budget`` both give Adam the same schedule object (``Recipe.learning_rate``), which the fast path
calls on its own step count inside the compiled epoch, so every update uses the same rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import keras
import numpy as np

from gaitlib.common.budget import FAMILIES, SCHEDULES, budget_block, exact_keys, model_family

RECIPES = ("converge", "paper", "budget")

STOP_REASONS = ("converged", "non-finite loss", "epoch cap", "fixed epochs", "budget")

EPSILON = 1e-7                                      # keras.optimizers.Adam's default
# The fields only the budget recipe reads, and those only the converge recipe reads: ``record`` leaves out the
# other recipe's, so the converge and paper recipes' records (and so their seeds' fingerprints) are as before.
BUDGET_FIELDS = ("schedule", "floor", "epsilon", "budgets")
CONVERGE_FIELDS = ("lr_factor", "lr_patience", "min_lr", "stop_patience", "min_delta", "hold_epochs",
                   "escape_fraction")


@dataclass(frozen=True)
class Recipe:
    name: str = "paper"
    clipnorm: float | None = None  # global-norm clipping threshold; None: no clipping
    lr_factor: float = 0.5
    lr_patience: int = 10
    min_lr: float = 1e-5
    stop_patience: int = 30
    min_delta: float = 1e-3        # relative: an improvement must beat best x (1 - min_delta)
    hold_epochs: int = 0           # no cut of the rate and no stop before this epoch
    warmup_epochs: int = 0         # the rate ramps up linearly to its value over these first epochs
    escape_fraction: float = 0.0   # nor while the loss is above this fraction of the first epoch's (still on
                                   # the initial plateau); 0: off
    schedule: str = ""             # budget: the decay after the warm-up, "linear" or "cosine"
    floor: float = 0.0             # budget: the rate at the end of the last epoch, as a fraction of the peak
    epsilon: float = EPSILON       # budget: Adam's epsilon
    budgets: tuple[tuple[str, int], ...] = ()  # budget: (family, epochs) for every family of FAMILIES

    def __post_init__(self):
        # From a mapping (the record, JSON or YAML) or pairs as lists: always (family, epochs) pairs in FAMILIES order.
        pairs = dict(self.budgets.items() if isinstance(self.budgets, Mapping) else (tuple(p) for p in self.budgets))
        order = {family: k for k, family in enumerate(FAMILIES)}
        object.__setattr__(self, "budgets", tuple(sorted(((str(f), int(e)) for f, e in pairs.items()),
                                                         key=lambda pair: order.get(pair[0], len(order)))))

    @property
    def converges(self) -> bool:
        """Not the paper's procedure: clipping, a schedule, the non-finite stop, the kept weights scored as kept
        (``converge`` and ``budget``; ``tuning`` scores a search trial by it and keys its folder by the record)."""
        return self.name != "paper"

    @property
    def budgeted(self) -> bool:
        return self.name == "budget"

    def budget(self, family: str) -> int:
        """The budget recipe's epochs for a model family (``FAMILIES``)."""
        found = dict(self.budgets)
        if family not in found:
            raise ValueError(f"recipe budget: no epochs for the model family {family!r} "
                             f"(recipe.budget.epochs has {', '.join(found) or 'none'})")
        return found[family]

    def epochs_for(self, model: keras.Model, epochs: int) -> int:
        """The epochs a training of ``model`` runs: its family's budget under ``budget`` (the given ``epochs``,
        a profile's, is not read), else ``epochs`` (a cap under ``converge``, fixed under ``paper``)."""
        return self.budget(model_family(model.name)) if self.budgeted else int(epochs)

    def learning_rate(self, peak: float, epochs: int, steps_per_epoch: int):
        """What Adam gets as its learning rate: ``peak`` itself, or under ``budget`` the Keras schedule over
        ``epochs`` x ``steps_per_epoch`` optimizer steps (the warm-up over ``warmup_epochs`` of them)."""
        if not self.budgeted:
            return float(peak)
        return budget_schedule(self.schedule, float(peak), int(epochs), int(steps_per_epoch), self.warmup_epochs,
                               self.floor)

    def optimizer(self, learning_rate) -> keras.optimizers.Adam:
        """The budget recipe's Adam: ``learning_rate`` (a schedule), clipping and epsilon as recorded."""
        return keras.optimizers.Adam(learning_rate=learning_rate, global_clipnorm=self.clipnorm, epsilon=self.epsilon)

    def callbacks(self) -> list[keras.callbacks.Callback]:
        """Fresh callbacks for one training (they hold its state: best loss, waits, best weights)."""
        if self.budgeted:
            return [NonFiniteStop(), LastFiniteWeights(), RateLog()]
        if self.name != "converge":
            return []
        return [NonFiniteStop(), *([Warmup(self.warmup_epochs)] if self.warmup_epochs else []),
                PlateauSchedule(monitor="loss", mode="min", factor=self.lr_factor, patience=self.lr_patience,
                                min_delta=self.min_delta, min_lr=self.min_lr, hold_epochs=self.hold_epochs,
                                escape_fraction=self.escape_fraction),
                ConvergenceStop(monitor="loss", mode="min", patience=self.stop_patience, min_delta=self.min_delta,
                                start_from_epoch=self.hold_epochs, escape_fraction=self.escape_fraction)]

    def record(self) -> dict[str, Any]:
        """What the seed's params.yaml (its fingerprint) and a search's folder record: the fields this recipe
        reads (``Recipe(**record)`` gives it back)."""
        record = asdict(self)
        for key in (CONVERGE_FIELDS if self.budgeted else BUDGET_FIELDS):
            record.pop(key)
        if self.budgeted:
            record["budgets"] = dict(self.budgets)
        return record


PAPER = Recipe()


@keras.saving.register_keras_serializable(package="gaitlib")
class WarmupThen(keras.optimizers.schedules.LearningRateSchedule):
    """A linear warm-up from ``initial_learning_rate`` to ``warmup_target`` over ``warmup_steps`` (the formula of
    Keras' ``CosineDecay`` warm-up), then the schedule ``decay`` from step 0: Keras' ``PolynomialDecay`` has no
    warm-up of its own."""

    def __init__(self, decay, warmup_target: float, warmup_steps: int, initial_learning_rate: float = 0.0,
                 name: str = "WarmupThen"):
        super().__init__()
        self.decay = decay if isinstance(decay, keras.optimizers.schedules.LearningRateSchedule) \
            else keras.optimizers.schedules.deserialize(decay)
        self.warmup_target, self.warmup_steps = float(warmup_target), int(warmup_steps)
        self.initial_learning_rate, self.name = float(initial_learning_rate), name

    def __call__(self, step):
        ops = keras.ops
        step = ops.cast(step, "float32")
        if not self.warmup_steps:
            return self.decay(step)
        initial = ops.convert_to_tensor(self.initial_learning_rate, "float32")
        target = ops.cast(self.warmup_target, "float32")
        warmup = ops.cast(self.warmup_steps, "float32")
        return ops.cond(step < warmup, lambda: (target - initial) * (step / warmup) + initial,
                        lambda: self.decay(step - warmup))

    def get_config(self):
        return {"decay": keras.optimizers.schedules.serialize(self.decay), "warmup_target": self.warmup_target,
                "warmup_steps": self.warmup_steps, "initial_learning_rate": self.initial_learning_rate,
                "name": self.name}


def budget_schedule(shape: str, peak: float, epochs: int, steps_per_epoch: int, warmup_epochs: int,
                    floor: float) -> keras.optimizers.schedules.LearningRateSchedule:
    """The budget recipe's rate per optimizer step: 0 -> ``peak`` linearly over ``warmup_epochs``, then down to
    ``floor`` x ``peak`` at the end of ``epochs`` (the rate the last step leaves, ``schedule(epochs x steps)``)."""
    if shape not in SCHEDULES:
        raise ValueError(f"schedule={shape!r}: expected one of {', '.join(SCHEDULES)}")
    if not 0 <= warmup_epochs < epochs:
        raise ValueError(f"warmup_epochs={warmup_epochs}: must be below the budget of {epochs} epochs")
    warmup = int(warmup_epochs) * int(steps_per_epoch)
    decay = int(epochs) * int(steps_per_epoch) - warmup
    schedules = keras.optimizers.schedules
    if shape == "cosine":
        return schedules.CosineDecay(0.0, decay, alpha=floor, warmup_target=peak, warmup_steps=warmup)
    return WarmupThen(schedules.PolynomialDecay(peak, decay, end_learning_rate=peak * floor, power=1.0), peak, warmup)

RECIPE_KEYS = {"clipnorm": float, "lr_factor": float, "lr_patience": int, "min_lr": float, "stop_patience": int,
               "min_delta": float, "hold_epochs": int, "warmup_epochs": int, "escape_fraction": float}


def load_recipe(name: str, block: Mapping[str, Any] | None, where: str = "params/study.yaml") -> Recipe:
    """The named recipe: ``converge`` with the thresholds of ``block`` (``recipe`` in study.yaml), ``budget``
    with those of its ``budget`` sub-block, or ``paper``."""
    if name not in RECIPES:
        raise ValueError(f"recipe={name!r}: expected one of {', '.join(RECIPES)}")
    if name == "paper":
        return PAPER
    if not isinstance(block, Mapping):
        raise ValueError(f"{where}: 'recipe' must be a mapping with the keys {', '.join(RECIPE_KEYS)}")
    if name == "budget":
        return load_budget(block.get("budget"), where)
    block = {k: v for k, v in block.items() if k != "budget"}  # the budget recipe's own block
    exact_keys(block, RECIPE_KEYS, "recipe", where, also=" (and 'budget')")
    values = {}
    for key, kind in RECIPE_KEYS.items():
        value = block[key]
        low_ok = value >= 0 if key.endswith("_epochs") or key == "escape_fraction" else value > 0
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not low_ok:
            raise ValueError(f"{where}: recipe.{key}={value!r}: expected a finite number "
                             f"{'>= 0' if key.endswith('_epochs') or key == 'escape_fraction' else '> 0'}")
        if kind is int and int(value) != value:
            raise ValueError(f"{where}: recipe.{key}={value!r}: expected an integer")
        values[key] = kind(value)
    if not values["lr_factor"] < 1 or not values["min_delta"] < 1 or not values["escape_fraction"] < 1:
        raise ValueError(f"{where}: recipe.lr_factor, recipe.min_delta and recipe.escape_fraction must be below 1")
    return Recipe(name="converge", **values)


def load_budget(block: Mapping[str, Any] | None, where: str = "params/study.yaml") -> Recipe:
    """The budget recipe from ``recipe.budget`` of study.yaml; ValueError naming the key at fault."""
    return Recipe(name="budget", **budget_block(block, where))


class _Relative:
    """Improvement means a relative drop: current < best - min_delta x |best| (scale-free across losses)."""

    def _is_improvement(self, monitor_value, reference_value):
        if reference_value is None:
            return bool(np.isfinite(monitor_value))
        return bool(monitor_value < reference_value - self.relative_delta * abs(reference_value))


class _OnThePlateau:
    """Every seed starts on a plateau, predicting about the mean, which it leaves at its own pace: within
    the first ``hold_epochs``, and while its loss is above ``escape_fraction`` x its first epoch's, neither
    the rate is cut nor training stopped (a seed still on the plateau improves by less than ``min_delta``
    an epoch, which the rules would read as converged)."""

    def _start(self, hold_epochs: int, escape_fraction: float) -> None:
        self.hold_epochs, self.escape_fraction, self.first_loss = int(hold_epochs), float(escape_fraction), None

    def on_the_plateau(self, epoch: int, logs) -> bool:
        current = (logs or {}).get(self.monitor)
        if self.first_loss is None and current is not None and np.isfinite(current):
            self.first_loss = float(current)
        if epoch < self.hold_epochs:
            return True
        return bool(self.escape_fraction and self.first_loss is not None and current is not None
                    and np.isfinite(current) and current > self.escape_fraction * self.first_loss)


class PlateauSchedule(_OnThePlateau, _Relative, keras.callbacks.ReduceLROnPlateau):
    """Keras' ReduceLROnPlateau on a relative ``min_delta``, idle while the seed is on its initial plateau
    (``_OnThePlateau``)."""

    def __init__(self, *, min_delta: float, hold_epochs: int = 0, escape_fraction: float = 0.0, **options):
        super().__init__(min_delta=0.0, **options)
        self.relative_delta = float(min_delta)
        self._start(hold_epochs, escape_fraction)
        self.reductions = 0

    def on_epoch_end(self, epoch, logs=None):
        if self.on_the_plateau(epoch, logs):
            if logs is not None:
                logs["learning_rate"] = float(keras.ops.convert_to_numpy(self.model.optimizer.learning_rate))
            return
        super().on_epoch_end(epoch, logs)

    def _reduce_optimizer_lr(self, optimizer, epoch, name=""):
        reduced = super()._reduce_optimizer_lr(optimizer, epoch, name)
        self.reductions += int(bool(reduced))
        return reduced


class Warmup(keras.callbacks.LearningRateScheduler):
    """Keras' LearningRateScheduler ramping the rate from 1/epochs of its value to all of it over the
    first ``epochs``; after them the rate is left to the plateau schedule."""

    def __init__(self, epochs: int):
        self.epochs, self.target = int(epochs), None
        super().__init__(self._rate)

    def _rate(self, epoch: int, rate: float) -> float:
        if self.target is None:
            self.target = float(rate)
        return self.target * (epoch + 1) / self.epochs if epoch < self.epochs else rate


class ConvergenceStop(_OnThePlateau, _Relative, keras.callbacks.EarlyStopping):
    """Keras' EarlyStopping on a relative ``min_delta``, keeping the weights of the lowest loss.

    EarlyStopping's own ``restore_best_weights`` keeps those of the last improvement by
    ``min_delta``, which can be worse than later epochs; here the stop rule uses ``min_delta`` and
    the weights kept are those of the lowest finite loss seen (``lowest_epoch``, ``lowest``)."""

    def __init__(self, *, min_delta: float, escape_fraction: float = 0.0, **options):
        super().__init__(min_delta=0.0, restore_best_weights=False, **options)
        self.relative_delta = float(min_delta)
        self._start(0, escape_fraction)  # its hold is EarlyStopping's own start_from_epoch

    def on_train_begin(self, logs=None):
        super().on_train_begin(logs)
        self.lowest, self.lowest_epoch, self.lowest_weights = None, 0, None

    def on_epoch_end(self, epoch, logs=None):
        current = (logs or {}).get(self.monitor)
        if current is not None and np.isfinite(current) and (self.lowest is None or current < self.lowest):
            self.lowest, self.lowest_epoch, self.lowest_weights = float(current), epoch, self.model.get_weights()
        if not self.on_the_plateau(epoch, logs):
            super().on_epoch_end(epoch, logs)

    def on_train_end(self, logs=None):
        super().on_train_end(logs)
        if self.lowest_weights is not None:
            self.model.set_weights(self.lowest_weights)


class NonFiniteStop(keras.callbacks.TerminateOnNaN):
    """Keras' TerminateOnNaN, also at the end of an epoch (the fast path sees epochs, not batches)."""

    def __init__(self):
        super().__init__()
        self.stopped = False

    def on_batch_end(self, batch, logs=None):
        loss = (logs or {}).get("loss")
        if loss is not None and not np.isfinite(loss):
            self.stopped = True
        super().on_batch_end(batch, logs)

    def on_epoch_end(self, epoch, logs=None):
        self.on_batch_end(epoch, logs)


class LastFiniteWeights(keras.callbacks.Callback):
    """The budget recipe keeps the last epoch's weights; when the loss became non-finite (``NonFiniteStop`` ended
    the training), those of the last epoch whose loss was finite, so the seed is written and judged failed by
    rule (a), never lost. Nothing is restored after a finite last epoch."""

    def on_train_begin(self, logs=None):
        self.kept, self.kept_epoch, self.kept_loss, self.last_finite = None, 0, None, True

    def on_epoch_end(self, epoch, logs=None):
        loss = (logs or {}).get("loss")
        self.last_finite = loss is not None and bool(np.isfinite(loss))
        if self.last_finite:
            self.kept, self.kept_epoch, self.kept_loss = self.model.get_weights(), epoch, float(loss)

    def on_train_end(self, logs=None):
        if not self.last_finite and self.kept is not None:
            self.model.set_weights(self.kept)


class RateLog(keras.callbacks.Callback):
    """The rate a schedule has reached at the end of each epoch (the one the next step would use), in the epoch's
    logs as ``learning_rate``: the history's learning-rate column, the same on both paths."""

    def on_epoch_end(self, epoch, logs=None):
        if logs is not None:
            logs["learning_rate"] = float(keras.ops.convert_to_numpy(self.model.optimizer.learning_rate))


def stopped(callbacks: list[keras.callbacks.Callback]) -> bool:
    return any(getattr(cb, "stopped", False) or getattr(cb, "stopped_epoch", 0) > 0 for cb in callbacks)


def without_wall_time(record: dict[str, Any]) -> tuple[dict[str, Any], float | None]:
    """A convergence record without its wall time, and that time: the record goes in params.yaml, which a
    retrained seed or refit fold must reproduce byte for byte, the time in the folder's timing.yaml."""
    return {k: v for k, v in record.items() if k != "wall_s"}, record.get("wall_s")


def convergence_record(recipe: Recipe, callbacks: list[keras.callbacks.Callback], losses: list[float],
                       cap: int, wall_s: float) -> dict[str, Any]:
    """What params.yaml records per seed: epochs run, why it stopped, best and final loss, wall time."""
    by_type = {type(cb).__name__: cb for cb in callbacks}
    final = float(losses[-1]) if losses else float("nan")
    if recipe.budgeted:  # the weights kept are the last (finite) epoch's: their loss is the one judged
        kept = by_type["LastFiniteWeights"]
        nonfinite = by_type["NonFiniteStop"].stopped or not kept.last_finite
        reason = "non-finite loss" if nonfinite else "budget"
        best_epoch = int(kept.kept_epoch) + 1 if kept.kept_loss is not None else 0
        best = kept.kept_loss if kept.kept_loss is not None else float("nan")
    elif not recipe.converges:
        reason, best_epoch, best = "fixed epochs", len(losses), final
    else:
        stop = by_type["ConvergenceStop"]
        nonfinite = by_type["NonFiniteStop"].stopped
        reason = "non-finite loss" if nonfinite else "converged" if stop.stopped_epoch > 0 else "epoch cap"
        best_epoch = int(stop.lowest_epoch) + 1 if stop.lowest is not None else 0
        best = stop.lowest if stop.lowest is not None else float("nan")
    record = {"recipe": recipe.name, "epochs_run": len(losses), "epoch_cap": int(cap), "stop_reason": reason,
              "best_epoch": best_epoch, "best_loss": _number(best), "final_loss": _number(final),
              "wall_s": round(float(wall_s), 2)}
    if recipe.name == "converge":
        record["lr_reductions"] = int(by_type["PlateauSchedule"].reductions)
    return record


def _number(value: float) -> float | str:
    """A loss for YAML: finite as a float, else 'nan' / 'inf' spelt out."""
    return float(value) if math.isfinite(value) else str(value)
