"""The LocoHub phase-indexed standard (docs/study.md section 17): read it into ``GaitData``, and write it.

A parquet table (or a folder of them) with one row per phase sample, exactly 150 samples per gait cycle, and
the columns ``subject``, ``task``, ``task_id``, ``task_info`` (``key:value`` pairs separated by commas, e.g.
``incline_deg:10,speed_m_s:1.2,treadmill:true``), ``step`` (the cycle within a subject and task),
``phase_ipsi`` (0-100 %) and the joint angles in radians. The walking tasks with both ``speed_m_s`` and
``incline_deg`` (and ``treadmill:true`` where that key is present) are read; each ``step`` of a subject and
task is one stride; the ipsilateral hip flexion, knee flexion and ankle dorsiflexion are converted to degrees.
There is no stepsout list: nothing is dropped before the outlier step of section 2.

    python -m gaitlib.data.locohub --output outputs/standin.parquet     # the synthetic stand-in, in this format
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import task_key

from .loader import N_PHASE, DataFileError, GaitData

FORMAT = "locohub-phase-indexed"
ANGLE_COLUMNS = {"hip": "hip_flexion_angle_ipsi_rad", "knee": "knee_flexion_angle_ipsi_rad",
                 "ankle": "ankle_dorsiflexion_angle_ipsi_rad"}
ID_COLUMNS = ("subject", "task", "task_id", "task_info", "step", "phase_ipsi")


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


def parse_task_info(text: str) -> dict[str, str]:
    """'incline_deg:10,speed_m_s:1.2,treadmill:true' -> {'incline_deg': '10', ...}."""
    pairs = {}
    for part in str(text).split(","):
        if ":" in part:
            key, value = part.split(":", 1)
            pairs[key.strip()] = value.strip()
    return pairs


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(path.glob("*.parquet"))
        if not files:
            raise DataFileError(f"{path}: a folder without .parquet files")
        return files
    if not path.is_file():
        raise DataFileError(f"{path}: data file not found")
    return [path]


def read_locohub(path: Path | str, joints: tuple[str, ...] = ("hip", "knee", "ankle")) -> GaitData:
    """The walking strides of a LocoHub phase-indexed parquet file (or folder), as the ``.mat`` loader gives them."""
    path = Path(path)
    unknown = [j for j in joints if j not in ANGLE_COLUMNS]
    if unknown:
        raise DataFileError(f"{path}: joints {unknown}: the LocoHub reader knows {', '.join(ANGLE_COLUMNS)}")
    wanted = [*ID_COLUMNS, *(ANGLE_COLUMNS[j] for j in joints)]
    frames = []
    for file in _files(path):
        try:
            import pyarrow.parquet as pq

            names = pq.read_schema(file).names
        except Exception as err:  # pyarrow's own errors for a file that is not parquet
            raise DataFileError(f"{file}: not a readable parquet file ({type(err).__name__}: {err})") from err
        missing = [c for c in wanted if c not in names]
        if missing:
            raise DataFileError(f"{file}: missing column(s) {', '.join(missing)} (the LocoHub phase-indexed "
                                f"standard; found {', '.join(names)})")
        frames.append(pd.read_parquet(file, columns=wanted).assign(_file=str(file)))
    table = pd.concat(frames, ignore_index=True)
    gait = GaitData(source=str(path), side="ipsi", synthetic=is_synthetic(path))
    infos = {text: parse_task_info(text) for text in table["task_info"].astype(str).unique()}
    walking = [text for text, info in infos.items() if "speed_m_s" in info and "incline_deg" in info
               and info.get("treadmill", "true").lower() == "true"]
    if not walking:
        raise DataFileError(f"{path}: no walking task with both speed_m_s and incline_deg in task_info "
                            f"(task_info values found: {sorted(infos)[:5]})")
    table = table[table["task_info"].astype(str).isin(walking)]
    for (subject, info_text), rows in table.groupby(["subject", "task_info"], sort=True):
        info = infos[str(info_text)]
        try:
            task = task_key(float(info["speed_m_s"]), float(info["incline_deg"]))
        except ValueError as err:
            raise DataFileError(f"{rows['_file'].iloc[0]}: subject {subject}, task_info {info_text!r}: speed_m_s "
                                f"or incline_deg is not a number ({err})") from err
        strides = {j: [] for j in joints}
        for step, cycle in rows.groupby("step", sort=True):
            if len(cycle) != N_PHASE:
                raise DataFileError(f"{cycle['_file'].iloc[0]}: subject {subject}, task {cycle['task'].iloc[0]} "
                                    f"({info_text}), step {step}: {len(cycle)} samples, the standard has "
                                    f"exactly {N_PHASE} per cycle")
            cycle = cycle.sort_values("phase_ipsi")
            for joint in joints:
                values = np.degrees(cycle[ANGLE_COLUMNS[joint]].to_numpy(dtype=float))
                if not np.all(np.isfinite(values)):
                    raise DataFileError(f"{cycle['_file'].iloc[0]}: subject {subject}, task "
                                        f"{cycle['task'].iloc[0]} ({info_text}), step {step}: NaN or inf in "
                                        f"{ANGLE_COLUMNS[joint]}")
                strides[joint].append(values)
        key = (str(subject), *task)
        if key in gait.strides:  # the same task under two task_info spellings: one trial
            for joint in joints:
                gait.strides[key][joint] = np.vstack([gait.strides[key][joint], np.array(strides[joint])])
        else:
            gait.strides[key] = {j: np.array(v) for j, v in strides.items()}
    return gait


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
    pq.write_table(table.replace_schema_metadata({**(table.schema.metadata or {}), **mark}), tmp)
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
