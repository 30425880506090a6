"""What the FSM and the interpolation baselines share: a trajectory per trained (speed, incline) task, a rule
between tasks, then periodic interpolation in phase. Both are evaluated by the NumPy controller's own
``TaskCurves``, from the arrays their controller.npz holds, so a fitted baseline and its exported controller are
one implementation."""

from __future__ import annotations

import numpy as np

from gaitlib.common.config import Study, Task
from gaitlib.data.preprocess import Targets, normalise
from gaitlib.deploy.controller import TaskCurves


class _TaskCurveModel:
    """Shared machinery: a trajectory per (speed, incline) task, then periodic interpolation in phase."""

    name = ""
    rule = ""  # the controller's name for how a task between training tasks gets its stride

    def fit(self, targets: Targets, train_tasks: list[Task], study: Study) -> "_TaskCurveModel":
        subset = targets.select(train_tasks)
        self.joints = tuple(targets.joints)
        self.train_tasks = list(subset.tasks)
        self.curves = subset.mean.copy()  # (train tasks, n_phase, joints)
        self.study = study
        self.points = self._normalised(*np.array(self.train_tasks, dtype=float).T)
        self._fit_rule()
        _, block, arrays = self.controller_block()
        self.evaluator = TaskCurves(block, arrays)
        return self

    def _fit_rule(self) -> None:
        """What the rule needs beyond the training tasks' strides (the interpolation: its triangulation)."""

    def _rule_arrays(self) -> dict[str, np.ndarray]:
        return {}

    def _normalised(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """(N, 2) normalised (speed, incline): the space in which task distances are measured."""
        return np.stack([normalise(speed, "speed", self.study), normalise(incline, "incline", self.study)], axis=-1)

    def task_curves(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """(N, n_phase, joints) trajectories at N (speed, incline) tasks."""
        return self.evaluator.task_curves(self._normalised(speed, incline).reshape(-1, 2))

    def nearest_index(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """Index of the nearest trained task in normalised (speed, incline), ties to the lowest (speed, incline).

        Distances are rounded to 1e-9 so that ties (e.g. 1.0 m/s, 0 deg sits midway between
        -2.5 and +2.5 deg) are exact ties; among tied tasks the one with the lower speed, then
        the lower incline, wins, whatever order the training tasks were listed in.
        """
        return self.evaluator.nearest(self._normalised(speed, incline).reshape(-1, 2))

    def controller_block(self) -> tuple[str, dict, dict[str, np.ndarray]]:
        """What its controller.npz holds of it (``baselines.export``): kind ``task_curves``, the training tasks'
        strides and points, and the rule between them (``rule``, with ``_rule_arrays`` for its own arrays)."""
        if not hasattr(self, "curves"):
            raise ValueError(f"{self.name} baseline is not fitted")
        block = {"rule": self.rule, "curves": "task_curves", "points": "task_points", "tasks": "task_tasks",
                 "note": "task_curves (T, P, J): the training tasks' mean strides in degrees, sample i at phase "
                         "i/(P-1); task_points (T, 2): their normalised (speed, incline); task_tasks (T, 2): "
                         "(speed m/s, incline deg)"}
        arrays = {"task_curves": np.asarray(self.curves, dtype=np.float64),
                  "task_points": np.asarray(self.points, dtype=np.float64),
                  "task_tasks": np.array(self.train_tasks, dtype=np.float64)}
        for key, value in self._rule_arrays().items():
            block[key], arrays[f"task_{key}"] = f"task_{key}", value
        return "task_curves", block, arrays

    def predict(self, phase: np.ndarray, incline: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Predictions (..., joints) at broadcast (phase, incline deg, speed m/s) points; a phase outside [0, 1]
        wraps into it (the stride's periodic extension)."""
        phase, incline, speed = np.broadcast_arrays(np.asarray(phase, float), np.asarray(incline, float),
                                                    np.asarray(speed, float))
        x = np.stack([phase.ravel(), normalise(incline.ravel(), "incline", self.study),
                      normalise(speed.ravel(), "speed", self.study)], axis=1)
        return self.evaluator(x).reshape(*phase.shape, len(self.joints))
