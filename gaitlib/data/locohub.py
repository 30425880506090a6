"""The LocoHub phase-indexed standard (docs/study.md section 17): read every published variant into ``GaitData``,
and write today's.

A parquet table (or a folder of them) with one row per phase sample, exactly 150 samples per gait cycle. Which
release a file is comes from its columns (``gaitlib.data.locohub_variants``): 2.0 (JSON ``task_info``, identity
columns, ``observation_type``), the ``key:value`` release (``phase_ipsi`` in percent, ``_ipsi_`` angles in radians,
what ``write_locohub`` writes) and the earlier ones (``phase`` as a fraction on the exclusive grid k/150, resampled
periodically to the study's phi_i = i/149; ``_left_``/``_right_`` or ``_l``/``_r`` angles, degrees in the oldest;
free-text ``task_info`` beside ``walking_speed`` and ``incline`` columns, and no ``task_id`` in the earliest, where a
task is its name with those condition columns). The walking tasks with a speed and an incline are read; each cycle
is one stride; one leg per subject (``SIDE_RULE``; a file may hold one leg only); hip flexion, knee flexion and ankle
dorsiflexion in degrees. There is no stepsout list: nothing is dropped before the outlier step of section 2. What was
read and what was left out is ``GaitData.reading``, which preprocessing writes to ``data/source.json``.

    python -m gaitlib.data.locohub --output outputs/standin.parquet     # the synthetic stand-in, in this format
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import task_key

from .loader import N_PHASE, DataFileError, GaitData
from .locohub_read import Cycles, FileScan, read_cycles, scan
from .locohub_tasks import parse_task_info, walking_task

FORMAT = "locohub-phase-indexed"
ANGLE_COLUMNS = {"hip": "hip_flexion_angle_ipsi_rad", "knee": "knee_flexion_angle_ipsi_rad",
                 "ankle": "ankle_dorsiflexion_angle_ipsi_rad"}
ID_COLUMNS = ("subject", "task", "task_id", "task_info", "step", "phase_ipsi")
SIDE_RULE = ("one leg per subject: the ipsilateral one where the file has _ipsi_ columns (of 2.0's reference_side, "
             "the study's side if the subject has cycles on it, else the other); else the study's side (right) if "
             "the subject has it, else the other (the only one, in a file holding one leg's columns)")
RESAMPLING = ("cycles on the exclusive grid k/150 resampled to phi_i = i/149 by periodic linear interpolation "
              "(numpy.interp, period 1)")

__all__ = ["FORMAT", "ANGLE_COLUMNS", "SIDE_RULE", "is_locohub", "is_synthetic", "dataset_name", "parse_task_info",
           "read_locohub", "write_locohub"]


def is_locohub(path: Path | str) -> bool:
    """A ``.parquet`` file, or a folder holding them."""
    path = Path(path)
    return path.suffix == ".parquet" or (path.is_dir() and any(path.glob("*.parquet")))


MARK_KEY = b"gaitlib"  # parquet schema metadata of files gaitlib wrote: {"synthetic": ...}


def is_synthetic(path: Path | str) -> bool:
    """Whether gaitlib wrote this file (or every file of this folder) from the synthetic stand-in."""
    import pyarrow.parquet as pq

    marks = []
    for file in _files(Path(path)):
        try:
            metadata = pq.read_schema(file).metadata or {}
        except Exception:  # noqa: BLE001 - an unreadable file is read_locohub's error to name
            return False
        marks.append(json.loads(metadata.get(MARK_KEY, b"{}")).get("synthetic", False))
    return bool(marks) and all(marks)


def dataset_name(path: Path | str) -> str:
    """The data set's name: the file's (or folder's) stem, or 'synthetic stand-in' for the stand-in."""
    return "synthetic stand-in" if is_synthetic(path) else Path(path).stem


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.parquet"))
        if not files:
            raise DataFileError(f"{path}: a folder without .parquet files")
        return files
    if not path.is_file():
        raise DataFileError(f"{path}: data file not found")
    return [path]


def _chosen_tasks(scans: list[FileScan], where: Path) -> tuple[list[str], str, Counter]:
    """The walking tasks to read: those without a cohort suffix; a file of one cohort only is read as that cohort,
    several without able-bodied tasks are refused. Also the rows left out per task."""
    rows = Counter()
    for found in scans:
        for (task, kind), n in found.rows.items():
            rows[(task, kind)] += n
    walking = {task: walking_task(task) for task, _ in rows if walking_task(task)}
    cohorts = sorted({cohort for _, cohort in walking.values() if cohort})
    cohort = ""
    if not any(c == "" for _, c in walking.values()) and cohorts:
        if len(cohorts) > 1:
            raise DataFileError(f"{where}: walking tasks of several cohorts ({', '.join(cohorts)}) and none without a "
                                "cohort suffix: the study reads one population; split the file by cohort")
        cohort = cohorts[0]
    tasks = sorted(task for task, (_, c) in walking.items() if c == cohort)
    left = Counter()
    for (task, kind), n in rows.items():
        if task not in tasks:
            left[f"task {task}"] += n
        elif kind and kind != "individual_cycle":
            left[f"observation_type {kind}"] += n
    return tasks, cohort, left


def _refuse_empty(scans: list[FileScan], tasks: list[str], where: Path) -> None:
    """A file without individual walking cycles: named by what it holds instead."""
    kinds = Counter()
    for found in scans:
        for (task, kind), n in found.rows.items():
            if task in tasks:
                kinds[kind or "individual_cycle"] += n
    if not tasks:
        listed = sorted({task for found in scans for task, _ in found.rows})
        raise DataFileError(f"{where} (looks like {scans[0].variant.name}): no walking task (level_walking, "
                            f"incline_walking, decline_walking); tasks found: {', '.join(listed[:10])}")
    if not kinds.get("individual_cycle"):
        held = ", ".join(f"{k} ({n} rows)" for k, n in sorted(kinds.items()))
        raise DataFileError(f"{where} (looks like {scans[0].variant.name}): no individual_cycle rows, only {held}: "
                            "the study needs individual gait cycles, not ensemble curves or continuous recordings")


def _choose_sides(cycles: Cycles, preferred: str, joints: tuple[str, ...]
                  ) -> tuple[dict[str, tuple[str, str]], Counter]:
    """SIDE_RULE: the leg read for each subject (with 2.0's reference_side where there is one), and the cycles of
    the other leg left out."""
    other = {"right": "left", "left": "right"}[preferred]
    chosen, left = {}, Counter()
    for subject in sorted({str(name) for name in cycles.subject}):  # plain str: names go into YAML and JSON
        mine = cycles.subject == subject
        if "ipsi" in cycles.angles:
            sides = set(cycles.side[mine])
            pick = next(s for s in (preferred, other, "none", "ipsi") if s in sides)
            chosen[subject] = ("ipsi", pick)
            left["cycles of the other reference_side"] += int(np.sum(mine & (cycles.side != pick)))
            continue
        # A file may hold one leg's columns only: the leg it lacks has no cycles for anyone.
        has = {leg: (np.stack([np.isfinite(cycles.angles[leg][j]).any(axis=1) for j in joints]).any(axis=0)
                     if leg in cycles.angles else np.zeros(len(cycles.subject), dtype=bool))
               for leg in (preferred, other)}
        leg = preferred if has[preferred][mine].any() or other not in cycles.angles else other
        chosen[subject] = (leg, "")
        unread = {"right": "left", "left": "right"}[leg]
        left[f"cycles of the {unread} leg, not read"] += int(np.sum(mine & has[unread]))
    return chosen, left


def _side_record(leg: str, reference_side: str) -> str:
    return f"ipsi (reference_side {reference_side})" if reference_side not in ("", "ipsi") else leg


def _one_or_all(values: set[str]) -> str | list[str]:
    """One value where every file of a folder has the same, else the sorted list of them."""
    return next(iter(values)) if len(values) == 1 else sorted(values)


def read_locohub(path: Path | str, joints: tuple[str, ...] = ("hip", "knee", "ankle"), side: str = "right"
                 ) -> GaitData:
    """The walking strides of a LocoHub phase-indexed parquet file (or folder) of any published variant, as the
    ``.mat`` loader gives them; ``side`` is the leg preferred where a subject has both (SIDE_RULE)."""
    path = Path(path)
    unknown = [j for j in joints if j not in ANGLE_COLUMNS]
    if unknown:
        raise DataFileError(f"{path}: joints {unknown}: the LocoHub reader knows {', '.join(ANGLE_COLUMNS)}")
    side = side if side in ("left", "right") else "right"
    scans = [scan(file, joints) for file in _files(path)]
    tasks, cohort, left = _chosen_tasks(scans, path)
    _refuse_empty(scans, tasks, path)
    parts = [read_cycles(found, tasks) for found in scans]
    if not any(len(part.subject) for part in parts):
        raise DataFileError(f"{path} (looks like {scans[0].variant.name}): no walking task with both speed_m_s and "
                            f"incline_deg in task_info (or off the treadmill); walking rows left out: "
                            f"{dict(sum((p.left_out for p in parts), Counter()))}")
    cycles = _concatenate([part for part in parts if len(part.subject)])
    chosen, side_left = _choose_sides(cycles, side, joints)
    legs_read = {leg for leg, _ in chosen.values()}  # "ipsi"; or one leg, where a file holds one only
    gait = GaitData(source=str(path), side=next(iter(legs_read)) if len(legs_read) == 1 else side,
                    synthetic=is_synthetic(path))
    kept = _fill(gait, cycles, chosen, joints, left)
    left.update(side_left)
    for part in parts:
        left.update(part.left_out)
    gait.reading = {
        "variant": _one_or_all({found.variant.name for found in scans}),
        "release": sorted({found.variant.release for found in scans}),
        "files": len(scans),
        "cohort": cohort or None,
        "phase": {"grid": dict(sum((p.grid for p in parts), Counter())),
                  **({"resampled": RESAMPLING} if any(p.grid.get("exclusive, resampled") for p in parts) else {})},
        "angles": {j: sorted({f"{c.name} ({c.unit})" for found in scans for c in found.variant.angles[j].values()})
                   for j in joints},
        "cycle_identity": _one_or_all({found.variant.cycle_identity for found in scans}),
        "sides": {"rule": SIDE_RULE, "in_file": sorted({leg for found in scans for leg in found.variant.sides()}),
                  "subjects": {name: _side_record(*pick) for name, pick in chosen.items()}},
        "cycles_read": kept,
        "left_out": {k: int(v) for k, v in sorted(left.items()) if v},
    }
    return gait


def _concatenate(parts: list[Cycles]) -> Cycles:
    if len({"ipsi" in p.angles for p in parts}) > 1:
        raise DataFileError(f"{parts[0].file[0] if len(parts[0].file) else ''}: the folder's files use different "
                            "side schemes (_ipsi_ and _left_/_right_); convert them to one release")
    legs = sorted(set().union(*(p.angles for p in parts)))
    joints = list(next(iter(parts[0].angles.values())))

    def joined(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts])

    def leg_of(part: Cycles, leg: str, joint: str) -> np.ndarray:
        # A file of one leg beside files of both: its missing leg is NaN, as a converter fills a leg not recorded.
        if leg in part.angles:
            return part.angles[leg][joint]
        return np.full((len(part.subject), N_PHASE), np.nan)

    angles = {leg: {j: np.concatenate([leg_of(p, leg, j) for p in parts]) for j in joints} for leg in legs}
    return Cycles(joined("subject"), joined("task"), joined("speed"), joined("incline"), joined("label"),
                  joined("side"), joined("file"), angles)


def _fill(gait: GaitData, cycles: Cycles, chosen: dict[str, tuple[str, str]], joints: tuple[str, ...],
          left: Counter) -> int:
    """gait.strides from the chosen leg's cycles; a cycle with that leg missing altogether (a converter's NaN fill)
    is left out and counted, one with some NaN is an error naming it."""
    kept = 0
    finite = {leg: np.stack([np.isfinite(cycles.angles[leg][j]).all(axis=1) for j in joints]) for leg in cycles.angles}
    empty = {leg: np.stack([~np.isfinite(cycles.angles[leg][j]).any(axis=1) for j in joints]).all(axis=0)
             for leg in cycles.angles}
    for subject, (leg, reference_side) in chosen.items():
        mine = cycles.subject == subject
        if leg == "ipsi":
            mine &= cycles.side == reference_side
        angles = {j: cycles.angles[leg][j] for j in joints}
        finite_here = finite[leg]
        if leg != "ipsi":
            left[f"cycles without the {leg} leg (NaN)"] += int(np.sum(mine & empty[leg]))
            mine &= ~empty[leg]
        broken = np.flatnonzero(mine & ~finite_here.all(axis=0))
        if broken.size:
            i = broken[0]
            joint = joints[int(np.argmin(finite_here[:, i]))]
            raise DataFileError(f"{cycles.file[i]}: subject {subject}, task {cycles.task[i]} ({cycles.speed[i]:g} m/s, "
                                f"{cycles.incline[i]:+g} deg), {cycles.label[i]}: NaN or inf in the {leg} {joint} "
                                "angle")
        for speed, incline in sorted(set(zip(cycles.speed[mine], cycles.incline[mine]))):
            rows = mine & (cycles.speed == speed) & (cycles.incline == incline)
            key = (subject, *task_key(float(speed), float(incline)))
            gait.strides[key] = {j: angles[j][rows] for j in joints}
            kept += int(rows.sum())
    return kept


def _task_name(incline: float) -> str:
    return "level_walking" if incline == 0 else ("incline_walking" if incline > 0 else "decline_walking")


def write_locohub(gait: GaitData, path: Path | str, joints: tuple[str, ...] = ("hip", "knee", "ankle")) -> Path:
    """``gait``'s strides as one LocoHub phase-indexed parquet file (degrees back to radians)."""
    path = Path(path)
    phase = np.arange(N_PHASE) / (N_PHASE - 1) * 100.0
    frames = []
    for (subject, speed, incline), angles in sorted(gait.strides.items()):
        n = len(angles[joints[0]])
        info = f"incline_deg:{incline:g},speed_m_s:{speed:g},treadmill:true"
        frame = pd.DataFrame({
            "subject": subject, "task": _task_name(incline), "task_id": f"{_task_name(incline)}_{speed:g}_{incline:g}",
            "task_info": info, "step": np.repeat(np.arange(n), N_PHASE), "phase_ipsi": np.tile(phase, n)})
        for joint in joints:
            frame[ANGLE_COLUMNS[joint]] = np.radians(np.asarray(angles[joint], dtype=float).ravel())
        frames.append(frame)
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    table = pa.Table.from_pandas(pd.concat(frames, ignore_index=True), preserve_index=False)
    # The stand-in stays labelled as synthetic in any format: its report keeps the banner.
    mark = {MARK_KEY: json.dumps({"synthetic": bool(gait.synthetic), "written_by": "gaitlib.data.locohub"})}
    # Each page with its CRC, which the reader checks: damage inside a page is found, not read as other numbers.
    pq.write_table(table.replace_schema_metadata({**(table.schema.metadata or {}), **mark}), tmp,
                   write_page_checksum=True)
    tmp.replace(path)
    return path


def main(argv: list[str] | None = None) -> int:
    from gaitlib.common.config import load_study

    from .loader import load_incline_experiment
    from .synth import write_synthetic

    parser = argparse.ArgumentParser(description="Write the synthetic stand-in in the LocoHub phase-indexed format")
    parser.add_argument("--output", required=True, help="the .parquet file to write")
    parser.add_argument("--seed", type=int, default=None, help="the stand-in's seed (default: params/study.yaml)")
    parser.add_argument("--speeds", type=float, nargs="+", default=None, metavar="M_S",
                        help="the stand-in's speeds (default: params/study.yaml's, the Embry grid's)")
    parser.add_argument("--inclines", type=float, nargs="+", default=None, metavar="DEG",
                        help="its inclines, e.g. -10 -5 0 5 10 (Reznick et al. 2021; default: the Embry grid's)")
    args = parser.parse_args(argv)
    study = load_study()
    if args.speeds or args.inclines:
        study = study.with_grid(args.speeds or study.speeds, args.inclines or study.inclines)
    output = Path(args.output)
    with tempfile.TemporaryDirectory() as scratch:  # the stand-in's .mat is only a step on the way
        mat = write_synthetic(Path(scratch) / "synthetic.mat", study,
                              seed=study.seed if args.seed is None else args.seed)
        gait = load_incline_experiment(mat, side=study.side, joints=study.joints)
    print(write_locohub(gait, output, study.joints))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
