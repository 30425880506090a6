"""LocoHub tasks and their conditions (docs/study.md 17): which tasks are walking, and at what speed and incline.

``task_info`` is a JSON object in 2.0 files, ``key:value`` pairs in the release before, and free text in the oldest,
whose conditions are in the ``walking_speed`` and ``incline`` columns instead. A negative incline is downhill.
"""

from __future__ import annotations

import json

WALKING_TASKS = ("level_walking", "incline_walking", "decline_walking")


def parse_task_info(text: str) -> dict[str, str]:
    """'incline_deg:10,speed_m_s:1.2,treadmill:true' -> {'incline_deg': '10', ...}."""
    pairs = {}
    for part in str(text).split(","):
        if ":" in part:
            key, value = part.split(":", 1)
            pairs[key.strip()] = value.strip()
    return pairs


def parse_json_info(text: str) -> dict[str, object]:
    """'{"speed_m_s": 1.2, "incline_deg": 0}' -> its dict; ValueError for anything but a JSON object."""
    info = json.loads(str(text))
    if not isinstance(info, dict):
        raise ValueError(f"a JSON {type(info).__name__}, not an object")
    return info


def walking_task(task: str) -> tuple[str, str] | None:
    """'level_walking_stroke' -> ('level_walking', 'stroke'); 'level_walking' -> ('level_walking', ''); None for
    stairs, running, transitions and every other task."""
    for base in WALKING_TASKS:
        if task == base:
            return base, ""
        if task.startswith(base + "_"):
            return base, task[len(base) + 1:]
    return None


def conditions(info: dict[str, object]) -> tuple[float, float] | None:
    """(speed m/s, incline deg) of a task_info, or None without both keys, or off a treadmill where that is said.
    ValueError when a value is not a number."""
    if "speed_m_s" not in info or "incline_deg" not in info:
        return None
    if str(info.get("treadmill", "true")).strip().lower() not in ("true", "1", "yes"):
        return None
    return float(info["speed_m_s"]), float(info["incline_deg"])


def check_direction(task: str, incline: float) -> str | None:
    """Why a task's name and its incline disagree (a negative incline is downhill), or None."""
    base = (walking_task(task) or ("", ""))[0]
    if base == "decline_walking" and incline > 0:
        return f"task {task} has incline_deg {incline:+g}: downhill is a negative incline in the standard"
    if base == "incline_walking" and incline < 0:
        return f"task {task} has incline_deg {incline:+g}: uphill is a positive incline in the standard"
    return None
