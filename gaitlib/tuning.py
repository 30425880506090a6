"""KerasTuner's Bayesian search over epochs, learning rate and batch size (STUDY.md section 6)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import keras_tuner
import numpy as np

from .config import Task, task_key
from .models import build_model
from .training import compile_model, fit


def validation_split(train_tasks: list[Task], n_validation: int, seed: int) -> tuple[list[Task], list[Task]]:
    """Hold back n training tasks (seeded choice) to score the search; test tasks are never used."""
    if not 0 < n_validation < len(train_tasks):
        raise ValueError(f"validation_tasks={n_validation}: must be between 1 and {len(train_tasks) - 1}")
    order = np.random.default_rng(seed).permutation(len(train_tasks))
    held = {task_key(*train_tasks[k]) for k in order[:n_validation]}
    fitted = [t for t in train_tasks if task_key(*t) not in held]
    return fitted, [t for t in train_tasks if task_key(*t) in held]


class GaitHyperModel(keras_tuner.HyperModel):
    """Builds one gait model; epochs and batch size are searched in ``fit``, not fixed."""

    def __init__(self, model_name: str, hidden: tuple[int, ...], loss: str, search: dict[str, Any], fast: bool,
                 seed: int = 1, shuffle: str = "epoch"):
        super().__init__(name=model_name)
        self.model_name, self.hidden, self.loss, self.search, self.fast = model_name, hidden, loss, search, fast
        self.seed, self.shuffle = int(seed), shuffle

    def _learning_rate(self, hp) -> float:
        low, high = self.search["learning_rate"]
        return hp.Float("learning_rate", float(low), float(high), sampling="log")

    def build(self, hp):
        model = build_model(self.model_name, self.hidden)
        # Registered here so the oracle knows every value before the first trial's fit.
        self._learning_rate(hp)
        hp.Int("epochs", *map(int, self.search["epochs"]))
        hp.Choice("batch_size", [int(b) for b in self.search["batch_size"]])
        return compile_model(model, self.loss, hp.get("learning_rate"))

    def fit(self, hp, model, x, y, validation_data=None, **kwargs):
        history = fit(model, x, y, fast=self.fast, loss=self.loss, learning_rate=hp.get("learning_rate"),
                      batch_size=hp.get("batch_size"), epochs=hp.get("epochs"),
                      validation_data=validation_data, verbose=False, shuffle=self.shuffle, seed=self.seed)
        # The objective is the last epoch's loss on the held-back training tasks.
        return {"val_loss": float(history["val_loss"].iloc[-1])}


def search_project(directory: Path | str, case: int, model: str, loss: str, search: dict, seed: int,
                   *arrays: np.ndarray) -> Path:
    """One tuner folder per model, loss and case, and per search set-up and data, so runs never resume each other."""
    digest = hashlib.sha1(json.dumps([search, seed], sort_keys=True).encode())
    for array in arrays:
        digest.update(np.ascontiguousarray(array).tobytes())
    digest = digest.hexdigest()[:10]
    return Path(directory) / f"case{case}" / f"{model}-{loss}-{digest}"


def bayesian_search(model_name: str, loss: str, hidden: tuple[int, ...], search: dict[str, Any],
                    fit_data: tuple[np.ndarray, np.ndarray], validation_data: tuple[np.ndarray, np.ndarray],
                    project: Path, seed: int, fast: bool = True, shuffle: str = "epoch") -> dict[str, Any]:
    """Run the search and return the best epochs, learning rate and batch size."""
    if seed == 0:
        raise ValueError("seed=0: KerasTuner replaces seed 0 with a random seed; use a non-zero seed")
    tuner = keras_tuner.BayesianOptimization(
        GaitHyperModel(model_name, hidden, loss, search, fast, seed, shuffle),
        objective=keras_tuner.Objective("val_loss", "min"),
        max_trials=int(search["max_trials"]), seed=int(seed), directory=str(project.parent),
        project_name=project.name, overwrite=False)
    tuner.search(*fit_data, validation_data=validation_data, verbose=0)
    best = tuner.get_best_hyperparameters(1)[0]
    trial = tuner.oracle.get_best_trials(1)[0]
    return {"epochs": int(best.get("epochs")), "learning_rate": float(best.get("learning_rate")),
            "batch_size": int(best.get("batch_size")), "val_loss": float(trial.score),
            "trials": len(tuner.oracle.trials)}
