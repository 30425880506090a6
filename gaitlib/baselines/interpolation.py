"""The interpolation baseline (docs/study.md section 8): linear interpolation between neighbouring trained
tasks."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import Delaunay, QhullError

from .task_curves import _TaskCurveModel


class InterpModel(_TaskCurveModel):
    """Linear interpolation between neighbouring trained tasks (Delaunay in normalised (speed, incline)).

    Outside the trained tasks' convex hull, where it would extrapolate, it falls back
    to the nearest trained task (as the FSM does, with the same tie-break).
    """

    name = "interp"
    rule = "linear"

    def _fit_rule(self) -> None:
        # Qhull needs at least 3 non-collinear points; with fewer, every query falls back to nearest.
        try:
            self.triangulation = Delaunay(self.points)
        except (QhullError, ValueError):
            self.triangulation = None

    def _rule_arrays(self) -> dict[str, np.ndarray]:
        """The triangulation the controller interpolates on: its triangles and their barycentric transforms
        (none when Qhull had too few points: every task is then the nearest one)."""
        if self.triangulation is None:
            return {"simplices": np.zeros((0, 3), np.int64), "transform": np.zeros((0, 3, 2))}
        return {"simplices": np.asarray(self.triangulation.simplices, dtype=np.int64),
                "transform": np.asarray(self.triangulation.transform, dtype=np.float64)}

    def get_params(self) -> dict[str, Any]:
        return {"interpolation": "linear on the Delaunay triangulation of normalised (speed, incline)",
                "outside_hull": "nearest trained task"}
