"""The interpolation baseline (docs/study.md section 8): linear interpolation between neighbouring trained
tasks."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import QhullError

from gaitlib.common.config import Study, Task
from gaitlib.data.preprocess import Targets

from .task_curves import _TaskCurveModel


class InterpModel(_TaskCurveModel):
    """Linear interpolation between neighbouring trained tasks (Delaunay in normalised (speed, incline)).

    Outside the trained tasks' convex hull, where it would extrapolate, it falls back
    to the nearest trained task (as the FSM does, with the same tie-break).
    """

    name = "interp"
    rule = "linear"

    def fit(self, targets: Targets, train_tasks: list[Task], study: Study) -> "InterpModel":
        super().fit(targets, train_tasks, study)
        flat = self.curves.reshape(len(self.curves), -1)
        # Qhull needs at least 3 non-collinear points; with fewer, every query falls back to nearest.
        try:
            self.interpolator = LinearNDInterpolator(self.points, flat, fill_value=np.nan)
        except (QhullError, ValueError):
            self.interpolator = None
        return self

    def task_curves(self, speed: np.ndarray, incline: np.ndarray) -> np.ndarray:
        speed, incline = np.atleast_1d(speed), np.atleast_1d(incline)
        nearest = self.curves[self.nearest_index(speed, incline)]
        if self.interpolator is None:
            return nearest
        inside = self.interpolator(self._normalised(speed, incline)).reshape(nearest.shape)
        outside = np.isnan(inside).any(axis=(1, 2))
        inside[outside] = nearest[outside]
        return inside

    def _rule_arrays(self) -> dict[str, np.ndarray]:
        """The triangulation the controller interpolates on: its triangles and their barycentric transforms
        (none when Qhull had too few points: every task is then the nearest one)."""
        if self.interpolator is None:
            return {"simplices": np.zeros((0, 3), np.int64), "transform": np.zeros((0, 3, 2))}
        triangulation = self.interpolator.tri
        return {"simplices": np.asarray(triangulation.simplices, dtype=np.int64),
                "transform": np.asarray(triangulation.transform, dtype=np.float64)}

    def get_params(self) -> dict[str, Any]:
        return {"interpolation": "linear on the Delaunay triangulation of normalised (speed, incline)",
                "outside_hull": "nearest trained task"}


