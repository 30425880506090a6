"""The batch runner: every notebook of the study as a papermill job, resumable and fault-tolerant.

    python -m gaitlib.batch --profile quick            # the whole study (what `make study` runs)
    python -m gaitlib.batch --models dnn lstm --cases 1 --profile smoke --seeds 1 2

Its command line: the options checked, the jobs planned (``job_plan``) and run (``runner``: a job runs when
its inputs are ready and its stamp changed, up to ``--jobs`` at a time, default one per core, or on a Dask
cluster), then ``batch.json`` and the HTML report written; the batch ends with a summary and a non-zero exit
when a job failed. One batch at a time may use an output folder (a lock in ``<output_dir>/.batch/lock``).
"""

from __future__ import annotations

import argparse
import errno
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from gaitlib.common.config import ParamsError, load_profile, load_study
from gaitlib.common.locks import BatchLock, BatchLocked
from gaitlib.common.profile import PARTS as PROFILE_PARTS
from gaitlib.common.profile import Profile
from gaitlib.common.runs import resolve_data_path, resolve_path, sweep_scratch

from .job_plan import DEFAULT_PARTS, PARTS, Job, plan
from .runner import Runner, Stopped, StopSignals, summary


def check_kernel(name: str) -> None:
    """ParamsError naming ``--kernel`` when no Jupyter kernel of that name is installed here."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    manager = KernelSpecManager()
    try:
        manager.get_kernel_spec(name)
    except NoSuchKernel:
        installed = ", ".join(sorted(manager.find_kernel_specs())) or "none"
        raise ParamsError(f"--kernel {name}: no Jupyter kernel of that name (installed: {installed}); "
                          "`make setup` installs 'gaitlib'") from None


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def main(argv: list[str] | None = None) -> int:
    """The batch with the command line ``argv`` (None: this process's own, ``sys.argv``): its exit status, 0 when
    every job finished, 1 when one failed, 2 or 3 when it refused to start, 130 or 143 when SIGINT or SIGTERM
    stopped it. ``python -m gaitlib.batch`` exits with it; a Python session may call it again and again."""
    study = load_study()
    parser = argparse.ArgumentParser(prog="python -m gaitlib.batch", description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="quick", help="params/profiles/<name>.yaml (default: quick)")
    parser.add_argument("--data-path", default="", help="InclineExperiment.mat; empty: the synthetic stand-in")
    parser.add_argument("--output-dir", default="outputs", help="relative paths start at the repository root")
    parser.add_argument("--cases", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--models", nargs="+", default=list(study.model_names),
                        help="models to train (default: all seven); the DNN also runs the mae/mse ablation")
    seeds_help = ("training seeds of the {part}, one or a list (--seeds 7, --seeds 1 2 3 or 1,2,3); it changes only "
                  "this part (default: the profile's {key})")
    parser.add_argument("--seeds", nargs="+", default=None,
                        help=seeds_help.format(part="main runs (the paper's models, losses and cases)", key="seeds"))
    parser.add_argument("--periodic-seeds", nargs="+", default=None, metavar="SEEDS",
                        help=seeds_help.format(part="periodic ablation's runs", key="periodic.seeds")
                        + "; paired with the main runs' seeds of the same number")
    parser.add_argument("--loso-seeds", nargs="+", default=None, metavar="SEEDS",
                        help=seeds_help.format(part="leave-one-subject-out folds", key="loso.seeds"))
    parser.add_argument("--jobs", type=int, default=_cores(),
                        help=f"papermill processes at once (default: one per core, here {_cores()})")
    parser.add_argument("--data-seed", type=int, default=study.seed,
                        help="seed of the synthetic data, not a training seed (default: study.yaml's)")
    parser.add_argument("--force", action="store_true", help="rerun jobs even if their outputs are complete")
    parser.add_argument("--kernel", default=os.environ.get("GAITLIB_KERNEL", "gaitlib"))
    parser.add_argument("--only", nargs="+", choices=PARTS, default=list(DEFAULT_PARTS), metavar="PART",
                        help="main: the paper's study (runs, baselines); continuity: the periodic phase-encoding "
                             "ablation (T9, F7); loso: leave one subject out; personal: personalization inside "
                             "the LOSO folds, which it reads (T10, F8); estimation: phase, speed and incline "
                             "estimated online by every model on continuous walks, from the LOSO folds and the "
                             "main runs, which it reads (T11, F9; docs/estimation.md) (default: the first four; "
                             "preprocessing and the report always run)")
    parser.add_argument("--loso-subjects", nargs="+", default=None, metavar="SUBJECT",
                        help="leave-one-subject-out: only these held-out subjects' folds (default: every subject)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run every job on this Dask scheduler's workers, e.g. tcp://10.0.0.5:8786 (default: "
                             "$DASK_SCHEDULER_ADDRESS; unset: local processes); they need a shared filesystem")
    args = parser.parse_args(argv)
    output_dir = resolve_path(args.output_dir)
    data_path = resolve_data_path(args.data_path)
    models = [m for part in args.models for m in part.split(",") if m]
    try:
        profile = load_profile(args.profile, study).with_seeds(main=args.seeds, periodic=args.periodic_seeds,
                                                               loso=args.loso_seeds)
        if not (args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")):  # a cluster's workers have their own
            check_kernel(args.kernel)
    except ParamsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    fault = _data_file_fault(data_path)
    if fault:  # before any job runs or anything is written
        print(f"error: {fault}", file=sys.stderr)
        return 2
    try:  # the cost model reads study.yaml's recipe block (a budget recipe's epochs)
        jobs = plan(output_dir, profile, data_path, args.cases, models, args.data_seed, tuple(args.only),
                    args.loso_subjects)
    except ParamsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    client, scheduler = None, None
    try:
        client, scheduler = _connect_cluster(args.scheduler, output_dir)
    except RuntimeError as err:  # gaitlib.common.dask_client.ClusterError: unreachable, no workers, a mismatched worker
        print(f"error: {err}", file=sys.stderr)
        return 2
    lock = BatchLock(output_dir)
    try:
        lock.acquire()
    except BatchLocked as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    # From the lock on, SIGINT and SIGTERM only ask for a stop (their handler sets a flag): the runner's loop ends
    # the running jobs, and whatever step it lands in (its cleanup, its summary included), the batch returns 128 +
    # the signal's number. The caller's handlers are back when it returns; on the command line (``argv`` None,
    # the process exits next) a stopped batch's signals stay ignored until it has exited.
    with StopSignals(keep_ignored=argv is None) as signals:
        jobs_status = _run_locked(args, study, profile, output_dir, data_path, jobs, lock, client, scheduler, signals)
    return signals.status(jobs_status)


def _run_locked(args, study, profile: Profile, output_dir: Path, data_path: str, jobs: list[Job], lock: BatchLock,
                client, scheduler, signals: StopSignals) -> int:
    """The batch once its lock is taken: its jobs, its record and report, the lock released, the summary; the exit
    status (``main`` makes it 128 + N when signal N asked for a stop)."""
    seconds, stopped, disk_full, start = None, "", False, None
    try:
        runner = Runner(output_dir, args.kernel, args.jobs, args.force, client, scheduler,
                        profile.settings["job_time_limit"], signals=signals)
        runner.lock_fds = (lock.handle.fileno(),)
        runner.lock_token = lock.token
        if not _take_over(lock, output_dir):
            return 3
        at_once = f"{args.jobs} job(s) at a time" if client is None else "one job per worker slot on the cluster"
        seeds = ", ".join(f"{part} {list(profile.part(part).seeds)}" for part in PROFILE_PARTS)
        print(f"batch: profile {args.profile}, seeds: {seeds}; parts {', '.join(args.only)}, {at_once}, "
              f"{study.training_threads} thread(s) per training, output {output_dir}", flush=True)
        start = time.perf_counter()
        runner.run(jobs)  # Stopped once a stop is asked for
        seconds = time.perf_counter() - start
        _write_batch_record(output_dir, profile, data_path, args.jobs, seconds, jobs, runner.forecast)
        runner.check_stop()  # asked for as the last job ended: no HTML step
        runner.render_reports(jobs)
    except Stopped as err:
        stopped = str(err)
        seconds = None if start is None else time.perf_counter() - start
    except OSError as err:
        if err.errno != errno.ENOSPC:
            raise
        # The batch's own files (its records, the report's pages): what failed, and where, not a traceback.
        print(f"error: the disk is full: could not write {err.filename or output_dir} "
              f"({shutil.disk_usage(output_dir).free} bytes free); free some space and run the batch again: "
              "what finished is kept", file=sys.stderr)
        disk_full = True
    finally:
        lock.release()
        if client is not None:
            client.close()
    stopped = stopped or signals.name  # one that came during the HTML step or the cleanup
    print(summary(jobs, seconds, stopped, "the batch stopped: the disk is full" if disk_full else ""))
    if stopped:  # the shell's convention: 128 + the signal's number (130 for Ctrl-C, 143 for SIGTERM)
        return 128 + signal.Signals[stopped].value
    return 1 if disk_full or any(job.status in ("failed", "not run") for job in jobs) else 0


def _take_over(lock: BatchLock, output_dir: Path) -> bool:
    """Clear what a killed batch left in the folder whose lock we took over: its jobs on a cluster, its orphaned
    processes, its scratch files. False (the error said) when its cluster jobs cannot be cancelled."""
    previous = lock.previous
    if previous and previous.get("pid"):
        print(f"note: took over the lock left by PID {previous['pid']} (started {previous.get('started')}), "
              "which is no longer running; its unfinished jobs rerun")
    if previous and previous.get("token"):
        from .cluster import cancel_remote_jobs, remote_jobs

        if remote_jobs(output_dir / ".batch", previous["token"]):
            # Its jobs on the cluster outlived it: stop them before any job of ours writes beside them.
            try:
                cancelled = cancel_remote_jobs(output_dir / ".batch", previous["token"])
            except RuntimeError as err:
                print(f"error: {err}", file=sys.stderr)
                return False
            print(f"note: cancelled {len(cancelled)} job(s) of that batch still running on the cluster: "
                  + ", ".join(cancelled))
        _end_orphans(previous["token"])
    swept = sweep_scratch(output_dir)  # only the lock's holder writes here: any scratch left is a dead writer's
    if swept:
        print(f"note: removed {len(swept)} scratch file(s) or folder(s) a killed run left: "
              + ", ".join(str(p.relative_to(output_dir)) for p in swept[:5]) + (" ..." if len(swept) > 5 else ""))
    return True


def _end_orphans(token: str) -> None:
    """End the processes a killed batch left (its kernels outlive it by up to a second), before ours write."""
    from gaitlib.common.locks import TOKEN_VARIABLE
    from gaitlib.common.processes import end_process_tree, processes_with

    orphans = processes_with(TOKEN_VARIABLE, token)
    for process in orphans:
        end_process_tree(process.pid)
    if orphans:
        print(f"note: ended {len(orphans)} process(es) the killed batch left: PID "
              + ", ".join(str(p.pid) for p in orphans))


def _data_file_fault(data_path: str) -> str:
    """What is wrong with the data file, read as far as listing its subjects (a truncated or damaged file, a
    missing one, a wrong layout); '' for the synthetic stand-in or a readable file. Faults inside the strides
    (NaN, a short cycle) are found by the preprocessing job, which reads every stride, and named there."""
    if not data_path:
        return ""
    from gaitlib.data import DataFileError, data_subjects

    try:
        data_subjects(data_path)
    except (DataFileError, OSError) as err:
        return str(err)
    except Exception as err:  # noqa: BLE001 - a reader's own error (e.g. pyarrow's): still name the file
        return f"{data_path}: cannot be read as a data file ({type(err).__name__}: {err})"
    return ""


def _connect_cluster(option: str | None, output_dir: Path):
    """(client, address) for ``--scheduler`` / $DASK_SCHEDULER_ADDRESS, its workers checked; (None, None) for local."""
    from .cluster import scheduler_address

    address = scheduler_address(option)
    if address is None:
        return None, None
    from .cluster import check_workers, connect, local_report, write_token

    client = connect(address, timeout=float(os.environ.get("GAITLIB_CLUSTER_TIMEOUT", "30")))
    try:
        token = write_token(output_dir)  # each worker must read it back: the same folder, not a copy
        reports = check_workers(client, local_report(str(output_dir), token), output_dir)
    except RuntimeError:
        client.close()
        raise
    threads = client.nthreads()
    print(f"cluster: scheduler {address}, {len(reports)} worker(s), {sum(threads.values())} job slot(s): "
          + ", ".join(f"{w} ({n})" for w, n in sorted(threads.items())), flush=True)
    return client, address


def _write_batch_record(output_dir: Path, profile: Profile, data_path: str, parallel: int,
                        seconds: float, jobs: list[Job], forecast=None) -> None:
    """The settings and timing of the last batch that ran anything, for the report's summary; with the ETA it
    printed first (``expected_seconds``) and the pace that came from, to compare with ``seconds``."""
    from gaitlib.common.runs import write_json

    if not any(job.status in ("ok", "failed") for job in jobs):
        return
    expected = {} if forecast is None else {
        "expected_seconds": round(forecast.first, 1), "expected_pace": {
            "from": forecast.pace.where, "cpu_per_estimate": round(forecast.pace.cpu_per_estimate, 3),
            "wall_per_cpu": round(forecast.pace.wall_per_cpu, 3)}}

    write_json({"profile": profile.name, "seeds": list(profile.main.seeds),
                "part_seeds": {part: list(profile.part(part).seeds) for part in PROFILE_PARTS},
                "data_path": data_path or "(synthetic stand-in)",
                "jobs": parallel, "cpus": os.cpu_count(), "seconds": round(seconds, 1),
                "finished": time.strftime("%Y-%m-%d %H:%M:%S %z"),
                "status": {job.name: job.status for job in jobs},
                "job_seconds": {job.name: round(job.seconds, 1) for job in jobs if job.status == "ok"},
                "job_cpu_seconds": {job.name: round(job.cpu_seconds, 1) for job in jobs
                                    if job.status == "ok" and job.cpu_seconds is not None},
                "expected_cost_s": {job.name: round(job.cost, 1) for job in jobs},
                "estimated_cost_s": {job.name: round(job.estimate, 1) for job in jobs}, **expected},
               output_dir / "batch.json")


if __name__ == "__main__":
    sys.exit(main())
