"""What every run folder holds beside its ``controller.npz``, computed from that controller: the predictions at
the targets' tasks, the errors g, the stride-boundary jumps and the F5/F6 surface. A learned model's seed and a
baseline take this one road (an ensemble's predictions are its members' saved ones, averaged)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, Task
from gaitlib.common.runs import write_csv
from gaitlib.data.preprocess import Targets, model_inputs, surface_frame, task_inputs

from .metrics import continuity_frame, errors_frame, predictions_frame


def predict_tasks(controller, tasks: list[Task], study: Study) -> np.ndarray:
    """(tasks, 150, joints) predictions in degrees from a controller, which applies the model's phase encoding
    itself; tasks outside its trained range are answered, as the test tasks must be."""
    pred = controller.predict_normalised(task_inputs(tasks, study))
    return np.asarray(pred, dtype=np.float64).reshape(len(tasks), study.n_phase, len(study.joints))


def controller_surface(controller, study: Study) -> pd.DataFrame:
    """surface.csv from a controller: its angles over the F5/F6 grid of phase and incline."""
    return surface_frame(lambda phase, incline, speed: controller.predict_normalised(
        model_inputs(phase, incline, speed, study)), study)


@dataclass
class RunOutputs:
    """A run folder's tables: ``pred`` (tasks, 150, joints) and the CSVs made from it."""

    pred: np.ndarray
    predictions: pd.DataFrame
    errors: pd.DataFrame
    continuity: pd.DataFrame
    surface: pd.DataFrame

    @classmethod
    def of_predictions(cls, targets: Targets, train_tasks: list[Task], pred: np.ndarray, surface: pd.DataFrame,
                       predictions: pd.DataFrame | None = None) -> "RunOutputs":
        predictions = predictions_frame(targets, pred) if predictions is None else predictions
        return cls(pred, predictions, errors_frame(targets, pred, train_tasks),
                   continuity_frame(targets, pred, train_tasks), surface)

    @classmethod
    def of_controller(cls, controller, targets: Targets, train_tasks: list[Task], study: Study) -> "RunOutputs":
        return cls.of_predictions(targets, train_tasks, predict_tasks(controller, targets.tasks, study),
                                  controller_surface(controller, study))

    def write(self, folder: Path) -> None:
        for name, frame in (("predictions.csv", self.predictions), ("errors.csv", self.errors),
                            ("continuity.csv", self.continuity), ("surface.csv", self.surface)):
            write_csv(frame, folder / name)
