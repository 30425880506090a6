"""Benchmark of the LocoHub reader on a big file (docs/study.md 17): rows per second and peak memory.

    python -m gaitlib.experiments.bench_locohub [--rows 5000000] [--unused 40] [--output-dir outputs]

The stand-in is a 2.0 file as a real conversion is: one row per phase sample, subjects one after another, each
subject's tasks together (walking and, a third of the rows, stairs and running, which the reader skips), and
``unused`` float32 columns the study does not read (moments, velocities, forces in a real file). It is written in
row groups with ``pyarrow.parquet.ParquetWriter``, then read by ``read_locohub`` in a child process, whose peak
resident memory (its own ``VmHWM``) is the figure; the child's memory after its imports alone is given beside it.
Writes ``<output-dir>/bench/locohub.csv`` and ``locohub.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

N_PHASE = 150
ROW_GROUP = 150 * 2000  # rows per row group: whole cycles, as converters write them
SPEEDS, INCLINES = (0.8, 1.0, 1.2), (-10.0, -5.0, 0.0, 5.0, 10.0)
OTHER_TASKS = ("stair_ascent", "stair_descent", "run")
MEMORY_BUDGET_MB = 2048

# The peak is this process's own (VmHWM, kB): ru_maxrss survives exec on Linux, so a child forked from a big parent
# (a test worker holding TensorFlow) would report the parent's size.
_CHILD = """
import json, resource, sys, time
def peak_kb():
    try:
        with open("/proc/self/status") as status:
            return next(int(line.split()[1]) for line in status if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
from gaitlib.data.locohub import read_locohub
imported = peak_kb()
started = time.perf_counter()
gait = read_locohub(sys.argv[1])
seconds = time.perf_counter() - started
print(json.dumps({"seconds": seconds, "peak_kb": peak_kb(),
                  "imports_kb": imported, "cycles": gait.reading["cycles_read"], "subjects": len(gait.subjects)}))
"""


def write_stand_in(path: Path, rows: int = 5_000_000, unused: int = 40, seed: int = 0) -> dict:
    """A 2.0 file of about ``rows`` rows with ``unused`` extra columns; its row and cycle counts."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(seed)
    walking = [(s, i) for s in SPEEDS for i in INCLINES]
    cycles_per_task = 20
    per_subject = (len(walking) + len(OTHER_TASKS) * 3) * cycles_per_task  # stairs and running: a third of rows
    subjects = max(1, round(rows / (per_subject * N_PHASE)))
    phase = np.linspace(0.0, 100.0, N_PHASE)
    angle = {"hip": 0.35 * np.cos(2 * np.pi * phase / 100), "knee": 0.5 - 0.5 * np.cos(2 * np.pi * phase / 100),
             "ankle": 0.15 * np.sin(2 * np.pi * phase / 100)}
    motion = {"hip": "flexion", "knee": "flexion", "ankle": "dorsiflexion"}
    writer, written = None, 0
    try:
        for s in range(subjects):
            tasks = [(("level_walking" if i == 0 else "incline_walking" if i > 0 else "decline_walking"),
                      json.dumps({"speed_m_s": sp, "incline_deg": i, "treadmill": True})) for sp, i in walking]
            tasks += [(t, json.dumps({"height_m": 0.15})) for t in OTHER_TASKS for _ in range(3)]
            n_cycles = len(tasks) * cycles_per_task
            n = n_cycles * N_PHASE
            task_of_cycle = np.repeat(np.arange(len(tasks)), cycles_per_task)
            names = [t for t, _ in tasks]
            columns = {
                "subject": pa.DictionaryArray.from_arrays(np.zeros(n, dtype=np.int32), [f"BENCH_AB{s:02d}"]),
                "task": pa.DictionaryArray.from_arrays(np.repeat(task_of_cycle, N_PHASE).astype(np.int32), names),
                "task_id": pa.DictionaryArray.from_arrays(np.repeat(task_of_cycle, N_PHASE).astype(np.int32),
                                                          [f"{t}_{k}" for k, t in enumerate(names)]),
                "task_info": pa.DictionaryArray.from_arrays(np.repeat(task_of_cycle, N_PHASE).astype(np.int32),
                                                            [info for _, info in tasks]),
                "observation_id": np.repeat(np.arange(n_cycles) + s * n_cycles, N_PHASE),
                "source_recording_id": pa.DictionaryArray.from_arrays(np.zeros(n, dtype=np.int32), [f"rec{s}"]),
                "reference_side": pa.DictionaryArray.from_arrays(np.zeros(n, dtype=np.int32), ["right"]),
                "observation_type": pa.DictionaryArray.from_arrays(np.zeros(n, dtype=np.int32), ["individual_cycle"]),
                "phase_ipsi": np.tile(phase, n_cycles),
            }
            for joint, curve in angle.items():
                noise = 0.02 * rng.standard_normal(n_cycles)[:, None]
                columns[f"{joint}_{motion[joint]}_angle_ipsi_rad"] = (curve[None, :] + noise).ravel()
            for k in range(unused):
                columns[f"unused_{k:02d}_ipsi"] = rng.standard_normal(n, dtype=np.float32)
            table = pa.table(columns)
            if writer is None:
                strings = [f.name for f in table.schema if pa.types.is_dictionary(f.type)]
                writer = pq.ParquetWriter(path, table.schema, use_dictionary=strings)  # floats: plain, as converters
            writer.write_table(table, row_group_size=ROW_GROUP)
            written += n
    finally:
        if writer is not None:
            writer.close()
    return {"rows": written, "subjects": subjects, "walking_cycles": subjects * len(walking) * cycles_per_task}


def measure(rows: int = 5_000_000, unused: int = 40, log=print) -> pd.DataFrame:
    """One row: the stand-in's size, the reader's seconds, rows per second and peak memory."""
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "locohub_bench.parquet"
        started = time.perf_counter()
        made = write_stand_in(path, rows, unused)
        log(f"LocoHub stand-in: {made['rows']:,} rows, {unused} unused columns, "
            f"{path.stat().st_size / 2**20:.0f} MiB, written in {time.perf_counter() - started:.0f} s")
        done = subprocess.run([sys.executable, "-c", _CHILD, str(path)], capture_output=True, text=True,
                              check=False, timeout=1800)
        if done.returncode != 0:
            raise RuntimeError(f"the LocoHub read failed: {done.stderr[-2000:]}")
        result = json.loads(done.stdout.strip().splitlines()[-1])
        size_mb = path.stat().st_size / 2**20
    if result["cycles"] != made["walking_cycles"]:
        raise RuntimeError(f"the reader kept {result['cycles']} cycles, the stand-in has {made['walking_cycles']}")
    row = {"rows": made["rows"], "unused_columns": unused, "file_mib": size_mb, "walking_cycles": result["cycles"],
           "read_s": result["seconds"], "rows_per_s": made["rows"] / result["seconds"],
           "peak_mib": result["peak_kb"] / 1024, "imports_mib": result["imports_kb"] / 1024,
           "peak_budget_mib": MEMORY_BUDGET_MB}
    log(f"    read in {row['read_s']:.1f} s: {row['rows_per_s'] / 1e6:.2f} M rows/s, peak {row['peak_mib']:.0f} MiB "
        f"(imports alone {row['imports_mib']:.0f} MiB)")
    return pd.DataFrame([row])


def section(frame: pd.DataFrame) -> list[str]:
    """bench.md's section on the LocoHub reader."""
    if frame is None or frame.empty:
        return []
    row = frame.iloc[0]
    verdict = "within" if row["peak_mib"] < row["peak_budget_mib"] else "OVER"
    return ["## Reading a big LocoHub file", "",
            "| rows | unused columns | file MiB | walking cycles | read s | rows/s | peak MiB | imports MiB |",
            "|---|---|---|---|---|---|---|---|",
            (f"| {int(row['rows']):,} | {int(row['unused_columns'])} | {row['file_mib']:.0f} | "
             f"{int(row['walking_cycles']):,} | {row['read_s']:.1f} | {row['rows_per_s']:,.0f} | "
             f"{row['peak_mib']:.0f} | {row['imports_mib']:.0f} |"),
            "", (f"`read_locohub` on a 2.0 stand-in (a third of its rows stairs and running), in a child process: "
                 f"only the needed columns are read, the walking tasks and individual cycles filtered by a pyarrow "
                 f"dataset predicate, streamed in record batches. Rows per second count every row of the file. Peak "
                 f"resident memory {verdict} the budget of {int(row['peak_budget_mib'])} MiB."), ""]


def write(frame: pd.DataFrame, output_dir: Path) -> Path:
    from gaitlib.common.runs import write_atomic, write_csv

    folder = Path(output_dir) / "bench"
    write_csv(frame, folder / "locohub.csv")
    write_atomic(folder / "locohub.md", lambda tmp: Path(tmp).write_text("\n".join(["# Benchmark", "",
                                                                                      *section(frame)])))
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gaitlib.experiments.bench_locohub",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=5_000_000, help="rows of the stand-in file (default 5 million)")
    parser.add_argument("--unused", type=int, default=40, help="columns the study does not read (default 40)")
    parser.add_argument("--output-dir", default="outputs", type=Path, help="writes <output-dir>/bench/locohub.*")
    args = parser.parse_args(argv)
    frame = measure(args.rows, args.unused)
    print(f"wrote {write(frame, args.output_dir) / 'locohub.csv'} and locohub.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
