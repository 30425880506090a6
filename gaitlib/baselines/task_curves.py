"""What the FSM and the interpolation baselines share: a trajectory per trained (speed, incline) task,
then periodic interpolation in phase."""

from __future__ import annotations

import numpy as np

from gaitlib.common.config import Study, Task
from gaitlib.data.preprocess import Targets, normalise


def interp_phase(curves: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Linear interpolation of (M, n_phase, J) curves sampled at i/(n_phase-1), one phase per curve -> (M, J).

    Phases in [0, 1] use the samples as they are (both 0 and 1 are samples, so the
    grid is reproduced exactly); any other phase is wrapped into [0, 1) first, so
    f(phase + 1) = f(phase): the periodic extension of the stride.
    """
    phase = np.asarray(phase, dtype=float)
    phase = np.where((phase >= 0) & (phase <= 1), phase, np.mod(phase, 1.0))
    n_phase = curves.shape[1]
    position = phase * (n_phase - 1)
    # i / (n_phase - 1) * (n_phase - 1) is not always exactly i in floating point; snap it,
    # so that on-grid phases return the samples themselves, bit for bit.
    nearest = np.rint(position)
    position = np.where(np.abs(position - nearest) < 1e-9, nearest, position)
    left = np.clip(np.floor(position).astype(int), 0, n_phase - 2)
    frac = (position - left)[:, None]
    rows = np.arange(len(curves))
    return (1 - frac) * curves[rows, left] + frac * curves[rows, left + 1]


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
        return self

    def _normalised(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """(N, 2) normalised (speed, incline): the space in which task distances are measured."""
        return np.stack([normalise(speed, "speed", self.study), normalise(incline, "incline", self.study)], axis=-1)

    def task_curves(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """(N, n_phase, joints) trajectories at N (speed, incline) tasks."""
        raise NotImplementedError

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

    def _rule_arrays(self) -> dict[str, np.ndarray]:
        return {}

    def predict(self, phase: np.ndarray, incline: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Predictions (..., joints) at broadcast (phase, incline deg, speed m/s) points."""
        phase, incline, speed = np.broadcast_arrays(np.asarray(phase, float), np.asarray(incline, float),
                                                    np.asarray(speed, float))
        shape = phase.shape
        # Few distinct tasks are asked for at once (27 tasks, 150 surface inclines), so build
        # each task's curve once rather than once per phase point.
        tasks, inverse = np.unique(np.stack([speed.ravel(), incline.ravel()], axis=1), axis=0,
                                   return_inverse=True)
        curves = self.task_curves(tasks[:, 0], tasks[:, 1])
        values = np.empty((phase.size, len(self.joints)))
        inverse = inverse.ravel()
        for t in range(len(tasks)):
            rows = np.flatnonzero(inverse == t)
            values[rows] = interp_phase(np.broadcast_to(curves[t], (len(rows),) + curves.shape[1:]),
                                        phase.ravel()[rows])
        return values.reshape(*shape, len(self.joints))

    def nearest_index(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        """Index of the nearest trained task in normalised (speed, incline), ties to the lowest (speed, incline).

        Distances are rounded to 1e-9 so that ties (e.g. 1.0 m/s, 0 deg sits midway between
        -2.5 and +2.5 deg) are exact ties; among tied tasks the one with the lower speed, then
        the lower incline, wins, whatever order the training tasks were listed in.
        """
        query = self._normalised(np.asarray(speed, float), np.asarray(incline, float)).reshape(-1, 2)
        distance = np.round(np.linalg.norm(query[:, None, :] - self.points[None, :, :], axis=-1), 9)
        speeds, inclines = np.array(self.train_tasks, dtype=float).T
        # lexsort sorts by the last key first: distance, then speed, then incline.
        order = np.lexsort((np.broadcast_to(inclines, distance.shape), np.broadcast_to(speeds, distance.shape),
                            distance), axis=1)
        return order[:, 0]


