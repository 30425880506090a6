"""The training recipe (docs/study.md section 16): how every training runs, on both training paths.

``converge`` (the study's): Adam with gradient clipping by global norm; the learning rate cut by
``lr_factor`` when the training loss has not improved by a relative ``min_delta`` for
``lr_patience`` epochs (Keras' ``ReduceLROnPlateau``); the profile's ``epochs`` as a cap, training
stopping when the training loss has not improved by a relative ``min_delta`` for ``stop_patience``
epochs (Keras' ``EarlyStopping``), keeping the weights of the epoch with the lowest training loss;
a non-finite loss stops the seed at once (Keras' ``TerminateOnNaN``). The monitored loss is the
training loss: it sees no test task. Thresholds: ``recipe`` in params/study.yaml.

``paper``: the paper's procedure: a fixed number of epochs, no clipping, no schedule, the weights
of the last epoch.

Both paths (``training.fit_plain`` and ``fastfit.fit_fast``) drive the very same Keras callback
objects, built here, after every epoch, so they make the same decisions from the same losses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import keras
import numpy as np

RECIPES = ("converge", "paper")

STOP_REASONS = ("converged", "non-finite loss", "epoch cap", "fixed epochs")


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

    @property
    def converges(self) -> bool:
        return self.name == "converge"

    def callbacks(self) -> list[keras.callbacks.Callback]:
        """Fresh callbacks for one training (they hold its state: best loss, waits, best weights)."""
        if not self.converges:
            return []
        return [NonFiniteStop(), *([Warmup(self.warmup_epochs)] if self.warmup_epochs else []),
                PlateauSchedule(monitor="loss", mode="min", factor=self.lr_factor, patience=self.lr_patience,
                                min_delta=self.min_delta, min_lr=self.min_lr, hold_epochs=self.hold_epochs,
                                escape_fraction=self.escape_fraction),
                ConvergenceStop(monitor="loss", mode="min", patience=self.stop_patience, min_delta=self.min_delta,
                                start_from_epoch=self.hold_epochs, escape_fraction=self.escape_fraction)]

    def record(self) -> dict[str, Any]:
        return asdict(self)


PAPER = Recipe()

RECIPE_KEYS = {"clipnorm": float, "lr_factor": float, "lr_patience": int, "min_lr": float, "stop_patience": int,
               "min_delta": float, "hold_epochs": int, "warmup_epochs": int, "escape_fraction": float}


def load_recipe(name: str, block: Mapping[str, Any] | None, where: str = "params/study.yaml") -> Recipe:
    """The named recipe, ``converge`` with the thresholds of ``block`` (``recipe`` in study.yaml)."""
    if name not in RECIPES:
        raise ValueError(f"recipe={name!r}: expected one of {', '.join(RECIPES)}")
    if name == "paper":
        return PAPER
    if not isinstance(block, Mapping):
        raise ValueError(f"{where}: 'recipe' must be a mapping with the keys {', '.join(RECIPE_KEYS)}")
    unknown = sorted(set(block) - set(RECIPE_KEYS))
    missing = [k for k in RECIPE_KEYS if k not in block]
    if unknown or missing:
        raise ValueError(f"{where}: 'recipe' needs exactly the keys {', '.join(RECIPE_KEYS)}"
                         f"{'; unknown: ' + ', '.join(unknown) if unknown else ''}"
                         f"{'; missing: ' + ', '.join(missing) if missing else ''}")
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
    if not recipe.converges:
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
    if recipe.converges:
        record["lr_reductions"] = int(by_type["PlateauSchedule"].reductions)
    return record


def _number(value: float) -> float | str:
    """A loss for YAML: finite as a float, else 'nan' / 'inf' spelt out."""
    return float(value) if math.isfinite(value) else str(value)
