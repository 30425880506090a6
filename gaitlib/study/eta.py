"""The batch's ETA: each job's expected wall seconds at this machine's pace, and the plan replayed on the slots.

``Pace``: how this machine runs the cost model's seconds (``schedule``), measured in the last ``batch.json`` of the
output folder (else of a batch of the same profile beside it, else the bench's training throughput, else the cost
model's constants scaled by a probe of this machine's training speed, ``speed_probe``). ``plan_seconds``: the plan's
wall time for ``--jobs N``, the start order replayed on N slots. ``Forecast``: as jobs finish, their real seconds
against their expected ones correct the pace, weighted by cost. No result depends on any of it.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .schedule import TRAINING_GFLOPS, CostedJob

PRIOR_WEIGHT = {"batch.json": 0.5, "bench": 0.15, "calibration": 0.1, "defaults": 0.05}
# Measured by the whole quick study whose batch finished 2026-12-21 00:38:33 +0000 (`make study` from a fresh clone,
# 56 jobs, 2 at a time, on an idle 2-core AMD EPYC with AVX-512, docs/performance.md): its jobs summed to 119.1
# CPU-min and 125.7 wall-min (`job_cpu_seconds` and `job_seconds` of that run's outputs/batch.json; per part in
# docs/performance.md, "The whole quick study"), where this model estimated 160 CPU-min for its plan when these
# constants were set (commit 72e841b).
# ESTIMATE_SCALE is the constants' error, for a machine with no batch.json or bench of its own; a later study's
# batch.json paces its own machine and leaves these two as they are.
ESTIMATE_SCALE = 119.1 / 160.0
IDLE_WALL_PER_CPU = 125.7 / 119.1  # its jobs' wall against CPU minutes, two side by side on that idle machine
PROBE_S = 1.0             # the load probe's seconds (``load_factor``)
# The speed probe (``speed_probe``): a GRU of the study's hidden sizes on fixed random rows, trained on the fast path
# (compiled epochs, batch 64) in a child process with a batch job's environment, as many copies side by side as the
# batch runs jobs (at most the cores, SPEED_PROBE_COPIES); its figure is the CPU seconds of the fastest of the
# SPEED_PROBE_EPOCHS compiled epochs each copy times after the one that compiles, the fastest over the copies.
# Why the fastest: on this project's machine kind (a KVM guest) an epoch's seconds follow the host's load on that
# vCPU at that moment, for a second or more at a time (measured 2026-12-25: copies pinned to one core each and
# swapped every 3 epochs read 0.14-0.26 s, the slow stretch following the core and the time, not the process), and
# a short probe cannot average that over a study's 40 minutes; the fastest epoch is the uncontended speed, the
# CPU's own (0.143-0.157 s from every copy in a quiet stretch), and the reference below carries the contention a
# whole study met on this kind.
SPEED_PROBE_MODEL, SPEED_PROBE_ROWS, SPEED_PROBE_EPOCHS, SPEED_PROBE_COPIES = "gru", 8192, 24, 8
SPEED_PROBE_TIMEOUT_S = 60.0
PROBES_VARIABLE = "GAITLIB_ETA_PROBES"  # 'off' or '0': no probe, the constants unscaled (the test suites set it)
# Its seconds on this project's machine kind (the idle 2-core AMD EPYC with AVX-512: AVX2, FMA, AVX-512F, AVX-512
# BF16, AVX-VNNI; docs/reproducibility.md, "Across CPUs"), 2 copies side by side as `--jobs 2` runs: the median of
# PROBE_HERE_RUNS probes with nothing else running (measured by `python -m gaitlib.study.eta --probes N`).
PROBE_HERE_S, PROBE_HERE_RUNS, PROBE_HERE_RANGE_S = 0.1346, 12, (0.1295, 0.1439)  # 2026-12-25 07:50 UTC
# The whole quick study of a fresh clone of de75053 on that kind, idle, 2026-12-25 (its batch.json): 2350.7 s in the
# batch, where this cost model with the constants above, unscaled (speed x 1), expects 3804 s for its plan (its
# record's first ETA, 3163.8 s, at its probe's x 0.832). The reference is the probe's seconds that make the
# constants right there: a probe here expects that study's 39.2 min, and another machine's probe scales it by its
# speed against this kind's.
STUDY_EXPECTED_UNSCALED_S, STUDY_MEASURED_S = 3804.0, 2350.7
REFERENCE_PROBE_S = PROBE_HERE_S * STUDY_EXPECTED_UNSCALED_S / STUDY_MEASURED_S


@dataclass(frozen=True)
class Pace:
    """How this machine runs the cost model's seconds: a job's expected wall seconds are its measured CPU seconds
    x ``wall_per_cpu``, or its estimate x ``cpu_per_estimate`` x ``wall_per_cpu``; ``source`` says where from."""

    cpu_per_estimate: float = 1.0  # the FLOPs model's error here (measured CPU seconds / estimated)
    wall_per_cpu: float = 1.0      # wall seconds per CPU second of a job, with its neighbours (a loaded machine: > 1)
    source: str = "defaults"       # "batch.json", "bench", "calibration" or "defaults"
    where: str = "the cost model's constants"

    def seconds(self, job: CostedJob) -> float:
        """The job's expected wall seconds."""
        measured = job.cost != job.estimate
        return job.cost * self.wall_per_cpu * (1.0 if measured else self.cpu_per_estimate)


def _ratio(numerators: Iterable[float], denominators: Iterable[float]) -> float | None:
    top, bottom = sum(numerators), sum(denominators)
    return top / bottom if top > 0 and bottom > 0 and math.isfinite(top / bottom) else None


def pace_of_record(record: dict[str, Any], where: str) -> Pace | None:
    """The pace a ``batch.json`` measured: over its jobs that ran, CPU against estimated seconds and wall against
    CPU seconds; None when it ran no job with a time."""
    wall, cpu = record.get("job_seconds") or {}, record.get("job_cpu_seconds") or {}
    estimated = record.get("estimated_cost_s") or record.get("expected_cost_s") or {}  # older records: one cost
    timed = [name for name in wall if isinstance(wall[name], (int, float)) and wall[name] > 0]
    both = [name for name in timed if name in cpu and name in estimated]
    wall_per_cpu = _ratio((wall[n] for n in both), (cpu[n] for n in both))
    cpu_per_estimate = _ratio((cpu[n] for n in both), (estimated[n] for n in both))
    if wall_per_cpu is None or cpu_per_estimate is None:  # a cluster's batch: wall seconds only
        cpu_per_estimate = _ratio((wall[n] for n in timed if n in estimated), (estimated[n] for n in timed
                                                                              if n in estimated))
        wall_per_cpu = 1.0
    if cpu_per_estimate is None:
        return None
    return Pace(cpu_per_estimate, wall_per_cpu, "batch.json", where)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def load_of(wall: float, cpu: float, slots: int) -> float:
    """The load ``slots`` threads that computed side by side for ``wall`` seconds met, from the ``cpu`` seconds they
    got in all: the CPU seconds they wanted (``wall`` x ``slots``) over those, e.g. 2 for 4 threads that got 2 cores;
    never below 1 (a probe's noise), 1 when no CPU time was measured."""
    wanted = wall * max(1, slots)
    return max(1.0, wanted / cpu) if cpu > 0 else 1.0


def load_factor(slots: int, seconds: float = PROBE_S) -> float:
    """Wall over CPU seconds of ``slots`` threads computing side by side for ``seconds`` (float32 matmuls, one BLAS
    thread each): about 1 on an idle machine with a core per slot, more when other work or more slots than cores
    share them (``load_of``)."""
    import threading

    import numpy as np
    from threadpoolctl import threadpool_limits

    block = np.ones((192, 192), dtype=np.float32)
    end = time.perf_counter() + seconds

    def work() -> None:
        while time.perf_counter() < end:
            block @ block

    with threadpool_limits(limits=1, user_api="blas"):
        cpu, wall = time.process_time(), time.perf_counter()
        threads = [threading.Thread(target=work) for _ in range(max(1, slots))]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    return load_of(wall, cpu, slots)


def usable_cores() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def speed_probe(copies: int = 1, timeout: float = SPEED_PROBE_TIMEOUT_S) -> float:
    """This machine's training speed: the CPU seconds of the fastest timed epoch over ``copies`` child processes,
    started side by side with a batch job's environment (``training_env.job_environment``, the study's training
    threads; ``SPEED_PROBE_*``; each starts its timed epochs once every copy has compiled);
    RuntimeError when a copy fails or ``timeout`` passes. The batch's own process never imports TensorFlow."""
    from gaitlib.common.config import load_study
    from gaitlib.common.processes import with_parent
    from gaitlib.common.training_env import job_environment

    copies = max(1, int(copies))
    env = with_parent(job_environment(dict(os.environ), load_study().training_threads))  # dies with the batch
    root = Path(__file__).resolve().parents[2]
    code = "from gaitlib.study.eta import _speed_probe_child; _speed_probe_child()"
    deadline = time.monotonic() + timeout
    with tempfile.TemporaryDirectory(prefix="gaitlib-speed-probe-") as barrier:
        children = [subprocess.Popen([sys.executable, "-c", code, str(copies), barrier], cwd=root, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                    for _ in range(copies)]
        seconds, faults = [], []
        try:
            for child in children:
                try:
                    out, err = child.communicate(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    raise RuntimeError(f"the speed probe ran past {timeout:.0f} s") from None
                found = [line for line in out.splitlines() if line.startswith("{")]
                try:
                    value = float(json.loads(found[-1])["cpu_seconds"]) if found and child.returncode == 0 else None
                except (ValueError, KeyError, TypeError):
                    value = None
                if value is None or not math.isfinite(value) or value <= 0:
                    last = (err.strip().splitlines() or [f"exit status {child.returncode}"])[-1]
                    faults.append(last[:200])
                else:
                    seconds.append(value)
        finally:
            for child in children:
                if child.poll() is None:
                    child.kill()
                    child.wait()
    if faults:
        raise RuntimeError(f"the speed probe failed: {faults[0]}")
    return min(seconds)


def _speed_probe_child() -> None:
    """One copy of the speed probe (``speed_probe`` runs it as ``python -c``; argv: copies, barrier folder): prints
    ``{"cpu_seconds": ..., "wall_seconds": ...}`` of its fastest timed epoch, and every timed epoch's CPU seconds."""
    from gaitlib.common.processes import die_with_parent

    die_with_parent()
    copies, barrier = int(sys.argv[1]), Path(sys.argv[2])
    import numpy as np

    from gaitlib.common.config import load_study
    from gaitlib.models import build_model
    from gaitlib.models.training import configure_threads, fit, set_seed

    study = load_study()
    configure_threads(study.training_threads)
    set_seed(0)
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(SPEED_PROBE_ROWS, 3)).astype("float32")
    y = rng.normal(size=(SPEED_PROBE_ROWS, 6)).astype("float32")
    marks: list[tuple[float, float]] = []

    def epoch_done(done: int) -> None:
        if done == 1:  # compiled: wait for the other copies, so that the timed epochs run side by side
            (barrier / str(os.getpid())).touch()
            until = time.monotonic() + SPEED_PROBE_TIMEOUT_S / 3
            while len(list(barrier.iterdir())) < copies and time.monotonic() < until:
                time.sleep(0.01)
        marks.append((time.process_time(), time.perf_counter()))

    fit(build_model(SPEED_PROBE_MODEL, study.hidden), x, y, fast=True, loss="mse", learning_rate=1e-3,
        batch_size=64, epochs=1 + SPEED_PROBE_EPOCHS, verbose=False, shuffle="epoch", seed=0, progress=epoch_done)
    cpu = [b[0] - a[0] for a, b in zip(marks, marks[1:])]
    wall = [b[1] - a[1] for a, b in zip(marks, marks[1:])]
    print(json.dumps({"cpu_seconds": min(cpu), "wall_seconds": min(wall), "epochs_cpu_seconds": cpu}), flush=True)
    os._exit(0)  # TensorFlow's teardown adds a second to the batch's wait and nothing to the figure


def machine_pace(output_dir: Path, profile: str, bench_csv: Path | None = None, slots: int = 1,
                 probe: bool = True) -> Pace:
    """This machine's pace: the output folder's last ``batch.json``, else the newest of a folder beside it run with
    the same profile, else the bench's training throughput (``bench/bench.csv``, ``study_gflops``), else the
    constants as the last whole quick study measured them, scaled by this machine's training speed against the
    reference (``speed_probe`` with the copies the batch runs side by side, over ``REFERENCE_PROBE_S``); the last two
    with the machine's load as ``slots`` jobs would meet it now (``load_factor``). ``probe`` False: neither probe,
    e.g. on a cluster, whose workers are other machines, or with ``$GAITLIB_ETA_PROBES`` 'off' (the test suites:
    their batches' first ETA is never read, and the probes' seconds would be most of a small batch's)."""
    output_dir = Path(output_dir)
    probe = probe and os.environ.get(PROBES_VARIABLE, "").strip().lower() not in ("off", "0")
    own = _read_json(output_dir / "batch.json")
    pace = pace_of_record(own, str(output_dir / "batch.json")) if own else None
    if pace is not None:
        return pace
    beside = sorted(output_dir.parent.glob("*/batch.json"), key=lambda p: p.stat().st_mtime, reverse=True)
    for path in beside:
        record = _read_json(path)
        if path.parent != output_dir and record and record.get("profile") == profile:
            pace = pace_of_record(record, str(path))
            if pace is not None:
                return pace
    load = load_factor(slots) if probe else 1.0
    loaded = f", and a {PROBE_S:.0f} s probe of the machine's load (x {load:.2f})" if probe else ""
    gflops = _bench_gflops(bench_csv or output_dir / "bench" / "bench.csv")
    if gflops:
        return Pace(TRAINING_GFLOPS / gflops, load, "bench",
                    f"the bench's training throughput, {gflops:.1f} GFLOP/s{loaded}")
    speed, fast = 1.0, ""
    if probe:
        copies = min(max(1, slots), usable_cores(), SPEED_PROBE_COPIES)
        began = time.perf_counter()
        try:
            seconds = speed_probe(copies)
        except (OSError, RuntimeError, ValueError) as err:
            fast = f", unscaled for this machine's speed ({err})"
        else:
            speed = seconds / REFERENCE_PROBE_S
            fast = (f", x {speed:.2f} for this machine's training speed (its probe: {seconds:.2f} s against "
                    f"{REFERENCE_PROBE_S:.2f} s, in {time.perf_counter() - began:.0f} s)")
    return Pace(ESTIMATE_SCALE * speed, max(load, IDLE_WALL_PER_CPU), "calibration",
                f"the cost model as the last whole quick study measured it{fast}{loaded}")


def _bench_gflops(path: Path) -> float | None:
    """The median training throughput of the bench's rows (GFLOP/s at the study's batch size), if it ran here."""
    import csv

    try:
        with open(path, newline="") as handle:
            values = sorted(float(row["study_gflops"]) for row in csv.DictReader(handle)
                            if row.get("study_gflops") not in (None, "", "nan"))
    except (OSError, ValueError, KeyError):
        return None
    return values[len(values) // 2] if values and values[len(values) // 2] > 0 else None


def plan_seconds(seconds: dict[str, float], needs: dict[str, set[str]], slots: int,
                 running: dict[str, float] | None = None, done: Iterable[str] = ()) -> float:
    """Wall seconds until every job of ``seconds`` has run on ``slots`` slots, replaying the runner's rule: a job
    starts when the jobs it needs are done, the longest ready one first. ``running``: jobs already started, with
    the seconds they have left; ``done``: jobs finished (or skipped)."""
    running = dict(running or {})
    finished = set(done)
    pending = [name for name in seconds if name not in finished and name not in running]
    clock, ends = 0.0, {name: left for name, left in running.items()}
    slots = max(1, slots)
    while pending or ends:
        ready = sorted((n for n in pending if needs.get(n, set()) <= finished), key=lambda n: -seconds[n])
        for name in ready[:max(0, slots - len(ends))]:
            pending.remove(name)
            ends[name] = clock + seconds[name]
        if not ends:  # what is left waits on a job outside the plan: count it as if it could start
            ends = {name: clock + seconds[name] for name in pending[:slots]}
            pending = pending[slots:]
        name = min(ends, key=ends.get)
        clock = ends.pop(name)
        finished.add(name)
    return clock


class Forecast:
    """The batch's ETA: the plan replayed at this machine's pace, the pace corrected by each job that finishes."""

    def __init__(self, jobs: list[CostedJob], needs: dict[str, set[str]], slots: int, pace: Pace,
                 runs: Iterable[str] | None = None):
        self.pace, self.needs, self.slots = pace, needs, slots
        will_run = set(runs) if runs is not None else {job.name for job in jobs}
        # A job whose stamp matches takes no time (it is skipped); one that runs takes its cost at the pace.
        self.expected = {job.name: pace.seconds(job) if job.name in will_run else 0.0 for job in jobs}
        self.prior = PRIOR_WEIGHT.get(pace.source, 0.05) * max(1.0, sum(self.expected.values()))
        self.actual_s, self.expected_s = 0.0, 0.0  # over the finished jobs that ran
        self.done: set[str] = set()
        self.first = self.remaining()

    @property
    def correction(self) -> float:
        """Real over expected seconds so far, shrunk towards 1 by the pace's own weight."""
        return (self.prior + self.actual_s) / (self.prior + self.expected_s)

    def finished(self, name: str, seconds: float, ran: bool) -> None:
        self.done.add(name)
        if ran and self.expected.get(name, 0.0) > 0:
            self.actual_s += seconds
            self.expected_s += self.expected[name]

    def left(self, name: str, elapsed: float, fraction: float = 0.0) -> float:
        """Seconds a running job has left: its expected seconds less those spent, or, once it reports progress,
        the rest in proportion; never below a twentieth of its expectation."""
        expected = self.expected.get(name, 0.0) * self.correction
        rest = expected * (1.0 - fraction) if fraction > 0 else expected - elapsed
        return max(rest, expected / 20)

    def remaining(self, running: dict[str, tuple[float, float]] | None = None) -> float:
        """Wall seconds left; ``running``: {job: (seconds elapsed, fraction done)}."""
        factor = self.correction
        seconds = {name: value * factor for name, value in self.expected.items()}
        now = {name: self.left(name, *state) for name, state in (running or {}).items()}
        return plan_seconds(seconds, self.needs, self.slots, now, self.done)


def clock(seconds: float) -> str:
    """'1 h 04 min', '12 min', '40 s'."""
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


def read_clock(text: str) -> float | None:
    """What ``clock`` printed ('1 h 03 min', '41 min', '35 s') as seconds, to its precision; None for other text."""
    text = text.strip()
    found = re.fullmatch(r"(?:(\d+) h)?\s*(?:(\d+) min)?\s*(?:(\d+) s)?", text)
    if not text or not found or not any(found.groups()):
        return None
    hours, minutes, seconds = (int(g) if g else 0 for g in found.groups())
    return float(hours * 3600 + minutes * 60 + seconds)


def main(argv: list[str] | None = None) -> int:
    """``python -m gaitlib.study.eta --probes N [--copies C]``: N speed probes in a row, each reading and their
    median, as ``PROBE_HERE_S`` was measured (run it with nothing else on the machine)."""
    import argparse
    import statistics

    parser = argparse.ArgumentParser(prog="python -m gaitlib.study.eta", description=main.__doc__)
    parser.add_argument("--probes", type=int, default=10, help="how many probes in a row (default 10)")
    parser.add_argument("--copies", type=int, default=min(2, usable_cores()),
                        help="copies side by side, as --jobs runs (default: 2, at most the cores)")
    args = parser.parse_args(argv)
    if args.probes < 1 or args.copies < 1:
        parser.error("--probes and --copies: expected integers >= 1")
    readings = []
    for k in range(args.probes):
        readings.append(speed_probe(args.copies))
        print(f"probe {k + 1}/{args.probes}: {readings[-1]:.4f} s", flush=True)
    print(json.dumps({"copies": args.copies, "probes": args.probes, "median_s": round(statistics.median(readings), 4),
                      "min_s": round(min(readings), 4), "max_s": round(max(readings), 4),
                      "reference_s": round(REFERENCE_PROBE_S, 4)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
