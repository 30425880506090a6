"""The finite-state-machine baseline (docs/study.md section 8): a task outside the trained set gets the
trajectory of the nearest trained task."""

from __future__ import annotations

from typing import Any

from .task_curves import _TaskCurveModel


class FSMModel(_TaskCurveModel):
    """Finite-state machine: discrete modes, each task gets the trained trajectory of the nearest trained task."""

    name = "fsm"
    rule = "nearest"

    def get_params(self) -> dict[str, Any]:
        return {"distance": "euclidean in normalised (speed, incline)",
                "tie_break": "lower speed, then lower incline"}


