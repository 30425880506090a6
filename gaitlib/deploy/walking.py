"""A continuous walk through the NumPy controller (docs/study.md 14, figure F7): stride after stride while
speed and incline change, phase wrapping from 1 back to 0 at each heel strike."""

from __future__ import annotations

import numpy as np
import pandas as pd

from .controller import Controller


def walk_inputs(strides: int = 20, stride_rate_hz: float = 1.0, samples_per_stride: int = 150,
                speed_mps: tuple[float, float] = (0.8, 1.2), incline_deg: tuple[float, float] = (-10.0, 10.0),
                ) -> pd.DataFrame:
    """time_s, stride, phase, stride_rate_hz, speed_mps, incline_deg of the walk: speed and incline ramp
    linearly from their first to their second value over the first half of the walk and back over the second
    half; the stride rate is a column, so that ``continuous_walk`` reads it from the walk itself."""
    n = strides * samples_per_stride
    time_s = np.arange(n) / (samples_per_stride * stride_rate_hz)
    cycles = time_s * stride_rate_hz
    half = strides / 2
    ramp = 1.0 - np.abs(cycles - half) / half  # 0 -> 1 -> 0
    return pd.DataFrame({"time_s": time_s, "stride": np.floor(cycles).astype(int), "phase": cycles % 1.0,
                         "stride_rate_hz": np.full(n, float(stride_rate_hz)),
                         "speed_mps": speed_mps[0] + ramp * (speed_mps[1] - speed_mps[0]),
                         "incline_deg": incline_deg[0] + ramp * (incline_deg[1] - incline_deg[0])})


def continuous_walk(controller: Controller, inputs: pd.DataFrame) -> pd.DataFrame:
    """The walk's inputs (``walk_inputs``) with each joint's angle (deg) and angular velocity (deg/s) from the
    controller. The velocity is the phase term only, d angle / d phase x the walk's ``stride_rate_hz``: the
    change of speed and incline along the walk is not included (``Controller.velocity`` holds them fixed)."""
    missing = {"phase", "incline_deg", "speed_mps", "stride_rate_hz"} - set(inputs.columns)
    if missing:
        raise ValueError(f"continuous_walk: inputs lack columns {sorted(missing)} (make them with walk_inputs)")
    phase, incline, speed = (inputs[c].to_numpy() for c in ("phase", "incline_deg", "speed_mps"))
    angles = controller(phase, incline, speed)
    velocity = controller.velocity(phase, incline, speed, phase_rate=inputs["stride_rate_hz"].to_numpy())
    columns = {joint: angles[:, j] for j, joint in enumerate(controller.joints)}
    columns |= {f"{joint}_velocity_deg_s": velocity[:, j] for j, joint in enumerate(controller.joints)}
    return inputs.assign(**columns)

