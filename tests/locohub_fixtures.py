"""Small LocoHub files in each published variant (docs/study.md 17), written here with pandas and never through
gaitlib's reader or writer, so that a test reading them checks the reader against an independent spelling.

Strides come from ``truth_strides``: smooth periodic curves (the stand-in's population means with a per-subject
gain, offset and timing shift and a per-stride wobble) sampled on either published phase grid, so that the same
strides exist on the study's inclusive grid i/149 and on the earliest converters' exclusive grid k/150.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.data.synth import mean_curve

JOINTS = ("hip", "knee", "ankle")
MOTION = {"hip": "flexion", "knee": "flexion", "ankle": "dorsiflexion"}
N = 150
OTHER_TASKS = ("stair_ascent", "run", "transition_walk_to_stair")  # left out by the study, counted
LEFT_OFFSET_DEG = 4.0  # the other leg of a fixture differs from the leg the study should read


def phase_points(grid: str) -> np.ndarray:
    """The cycle's phases as fractions: 'inclusive' i/149 (the study's, 2.0's) or 'exclusive' k/150 (the earliest)."""
    return np.arange(N) / (N - 1) if grid == "inclusive" else np.arange(N) / N


def truth_strides(grid: str = "inclusive", subjects: int = 4, speeds=(0.8, 1.0, 1.2), inclines=(-5.0, 0.0, 5.0),
                  strides: int = 3, seed: int = 3, missing: tuple = ()) -> dict:
    """{(subject, speed, incline): {joint: (strides, 150) degrees}} on ``grid``; ``missing`` lists (subject, speed,
    incline) tasks not recorded."""
    made = _truth_strides(grid, subjects, tuple(speeds), tuple(inclines), strides, seed, tuple(missing))
    return {key: dict(angles) for key, angles in made.items()}  # the arrays are shared: nothing writes into them


@functools.lru_cache(maxsize=16)
def _truth_strides(grid: str, subjects: int, speeds: tuple, inclines: tuple, strides: int, seed: int,
                   missing: tuple) -> dict:
    rng = np.random.default_rng(seed)
    phi = phase_points(grid)
    out = {}
    for s in range(subjects):
        name = f"S{s + 1:02d}"
        gain, offset = 1 + 0.08 * rng.standard_normal(3), 3 * rng.standard_normal(3)
        shift = 0.02 * rng.standard_normal()
        for speed in speeds:
            for incline in inclines:
                wobble = rng.standard_normal((strides, 3, 2))  # drawn for every task, so `missing` changes nothing else
                if (name, speed, incline) in missing:
                    continue
                out[(name, speed, incline)] = {
                    joint: np.array([gain[j] * mean_curve(joint, speed, incline, phi + shift) + offset[j]
                                     + wobble[k, j, 0] * np.sin(2 * np.pi * phi + wobble[k, j, 1])
                                     for k in range(strides)])
                    for j, joint in enumerate(JOINTS)}
    return out


def _task(incline: float) -> str:
    return "level_walking" if incline == 0 else ("incline_walking" if incline > 0 else "decline_walking")


def _rows(strides: dict, grid: str, scale: float) -> pd.DataFrame:
    """One row per phase sample: subject, task, speed, incline, step, phase (in the column's unit) and the angles."""
    frames = []
    for (subject, speed, incline), angles in sorted(strides.items()):
        n = len(angles["hip"])
        frame = pd.DataFrame({"subject": subject, "task": _task(incline), "speed": speed, "incline": incline,
                              "step": np.repeat(np.arange(n), N), "phase": np.tile(phase_points(grid) * scale, n)})
        for joint in JOINTS:
            frame[joint] = np.asarray(angles[joint]).ravel()
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def _other_tasks(subjects, grid: str, scale: float) -> pd.DataFrame:
    """A stair, a run and a transition cycle per subject: rows the study leaves out."""
    rows = []
    for subject in subjects:
        for task in OTHER_TASKS:
            rows.append(pd.DataFrame({"subject": subject, "task": task, "speed": np.nan, "incline": np.nan, "step": 0,
                                      "phase": phase_points(grid) * scale,
                                      **{j: 20 * np.sin(2 * np.pi * phase_points(grid)) for j in JOINTS}}))
    return pd.concat(rows, ignore_index=True)


def _task_id(rows: pd.DataFrame) -> pd.Series:
    return rows["task"] + "_" + rows["speed"].map("{:g}".format) + "_" + rows["incline"].map("{:g}".format)


def _key_value(rows: pd.DataFrame) -> pd.Series:
    text = "incline_deg:" + rows["incline"].map("{:g}".format) + ",speed_m_s:" + rows["speed"].map("{:g}".format)
    return np.where(rows["speed"].isna(), "stairs:4,height_m:0.15", text + ",treadmill:true")


def write_key_value(strides: dict, path: Path) -> Path:
    """Today's variant: key:value task_info, step cycles, phase_ipsi at i/149 x 100, _ipsi_ angles in radians."""
    rows = _rows(strides, "inclusive", 100.0)
    table = pd.DataFrame({"subject": rows["subject"], "task": rows["task"], "task_id": _task_id(rows),
                          "task_info": _key_value(rows), "step": rows["step"], "phase_ipsi": rows["phase"]})
    for joint in JOINTS:
        table[f"{joint}_{MOTION[joint]}_angle_ipsi_rad"] = np.radians(rows[joint])
    table.to_parquet(path, index=False)
    return path


def release_2(table: pd.DataFrame, reference_side="right") -> pd.DataFrame:
    """A table of today's variant in 2.0's spelling: JSON task_info, the identity columns and observation_type.
    ``reference_side``: one for every row, or {subject: side}."""
    out = table.copy()
    out["task_info"] = out["task_info"].map({text: json.dumps(
        {k: (v == "true") if v in ("true", "false") else float(v) if _number(v) else v
         for k, v in (p.split(":", 1) for p in text.split(","))}) for text in out["task_info"].unique()})
    out["source_recording_id"] = out["subject"] + "_" + out["task_id"]
    out["observation_id"] = out["source_recording_id"] + "_" + out["step"].map("{:04d}".format)
    out["observation_type"] = "individual_cycle"
    sides = reference_side if isinstance(reference_side, dict) else {}
    default = reference_side if isinstance(reference_side, str) else "right"
    out["reference_side"] = [sides.get(subject, default) for subject in out["subject"]]
    out = out.drop(columns=["step"])  # 2.0's identity is the observation id; step alone is none
    for joint in JOINTS:  # the other leg of the same cycle, which the study does not read
        out[f"{joint}_{MOTION[joint]}_angle_contra_rad"] = out[f"{joint}_{MOTION[joint]}_angle_ipsi_rad"][::-1].values
    return out


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_2_0(strides: dict, path: Path, reference_side="right", ensemble: bool = False, others: bool = True,
              ensemble_only: bool = False) -> Path:
    """2.0: JSON task_info, identity columns, individual cycles; ``ensemble`` adds each subject-task's mean curve as
    ensemble_curve rows, ``others`` stair, run and transition cycles; ``ensemble_only`` keeps only the means."""
    tmp = path.with_suffix(".kv.parquet")
    write_key_value(strides, tmp)
    table = pd.read_parquet(tmp)
    tmp.unlink()
    if others:
        rows = _other_tasks(sorted({k[0] for k in strides}), "inclusive", 100.0)
        extra = pd.DataFrame({"subject": rows["subject"], "task": rows["task"], "task_id": rows["task"] + "_1",
                              "task_info": _key_value(rows), "step": rows["step"], "phase_ipsi": rows["phase"],
                              **{f"{j}_{MOTION[j]}_angle_ipsi_rad": np.radians(rows[j]) for j in JOINTS}})
        table = pd.concat([table, extra], ignore_index=True)
    out = release_2(table, reference_side)
    if ensemble or ensemble_only:
        angles = [c for c in out.columns if "_angle_" in c]
        means = out.assign(sample=out.groupby("observation_id").cumcount()).groupby(
            ["subject", "task", "task_id", "task_info", "source_recording_id", "reference_side", "sample"],
            as_index=False)[angles].mean()
        means["phase_ipsi"] = np.linspace(0, 100, N)[means["sample"]]
        means["observation_id"] = "mean_" + means["source_recording_id"]
        means["observation_type"] = "ensemble_curve"
        means = means.drop(columns=["sample"])[out.columns]
        out = means if ensemble_only else pd.concat([out, means], ignore_index=True)
    out.sample(frac=1.0, random_state=0).to_parquet(path, index=False)  # row order is no identity
    return path


def write_left_right(strides: dict, path: Path, left_only=(), sides=("right", "left")) -> Path:
    """The phase-fraction release: ``phase`` 0 to 1 - 1/150, key:value task_info, _left_/_right_ angles in radians.
    The right leg holds ``strides``, the left leg those plus LEFT_OFFSET_DEG; subjects of ``left_only`` have their
    strides on the left leg and NaN on the right (a converter's fill for a leg not recorded). ``sides``: the legs
    with columns at all; a file of one leg holds ``strides`` on it, whichever it is."""
    rows = _rows(strides, "exclusive", 1.0)
    table = pd.DataFrame({"subject": rows["subject"], "task": rows["task"], "task_id": _task_id(rows),
                          "task_info": _key_value(rows), "step": rows["step"], "phase": rows["phase"]})
    only = rows["subject"].isin(left_only).to_numpy()
    for joint in JOINTS:
        values = rows[joint].to_numpy()
        legs = {"right": np.where(only, np.nan, values), "left": np.where(only, values, values + LEFT_OFFSET_DEG)}
        if len(sides) == 1:
            legs = {sides[0]: values}
        for side in sides:
            table[f"{joint}_{MOTION[joint]}_angle_{side}_rad"] = np.radians(legs[side])
    table.to_parquet(path, index=False)
    return path


def write_oldest(strides: dict, path: Path, with_conditions: bool = True, task_id: bool = True,
                 sides=("r", "l")) -> Path:
    """The earliest release: ``phase`` as a fraction, free-text task_info with walking_speed and incline columns,
    ``<joint>_angle_s_r``/``_l`` in degrees (no unit suffix), stair, run and transition cycles beside. Without
    ``task_id`` as the first converters (UMich 2021's) wrote it: subject, task, free-text task_info, the condition
    columns, step, phase and the angles. ``sides``: the legs with columns; one alone holds ``strides``."""
    rows = _rows(strides, "exclusive", 1.0)
    rows = pd.concat([rows, _other_tasks(sorted({k[0] for k in strides}), "exclusive", 1.0)], ignore_index=True)
    text = "treadmill walking at " + rows["speed"].map("{:g}".format) + " m/s on " + rows["incline"].map(
        "{:g}".format) + " degrees"
    table = pd.DataFrame({"subject": rows["subject"], "task": rows["task"], "task_id": rows["task"] + "_1",
                          "task_info": np.where(rows["speed"].isna(), "stairs", text), "step": rows["step"],
                          "phase": rows["phase"]})
    table["task_id"] = np.where(rows["speed"].isna(), table["task_id"], _task_id(rows))
    if with_conditions:
        table["walking_speed"], table["incline"] = rows["speed"], rows["incline"]
    if not task_id:
        table = table.drop(columns=["task_id"])
    for joint in JOINTS:
        legs = {"r": rows[joint], "l": rows[joint] + LEFT_OFFSET_DEG} if len(sides) > 1 else {sides[0]: rows[joint]}
        for side in sides:
            table[f"{joint}_angle_s_{side}"] = legs[side]
        table[f"{joint}_angle_f_{sides[0]}"] = 0.1 * rows[joint]  # a frontal-plane angle the study does not read
    table.to_parquet(path, index=False)
    return path
