"""Runs the batch's jobs (``job_plan.Job``), resumable and fault-tolerant.

A job starts once the jobs that write its inputs are done (``gaitlib.study.schedule``: preprocessing
first; an ensemble after its members; a personalization fold after its LOSO fold; the report last), the
longest ready job first, up to ``jobs`` papermill processes at a time (or on a Dask cluster); the
progress line (``progress_line``) shows the plan's ETA from the jobs' expected costs at this machine's pace, from
the start, and what each running job trains (``progress``). Every training job uses the
same fixed thread count (``training_threads`` in params/study.yaml), so results never depend
on how many run at once. A job is skipped only when its stamp and its outputs match its last success
(``stamps``), so an interrupted batch resumes, and a code fix, a replaced data file or a hand-edited
output reruns what depends on it. Each job
executes into a scratch notebook and moves it next to its outputs only when it succeeds; a
failing job does not stop the others.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from contextlib import contextmanager
from pathlib import Path

from gaitlib.common.config import load_study
from gaitlib.common.locks import TOKEN_VARIABLE
from gaitlib.common.processes import die_with_parent, end_process_tree
from gaitlib.common.runs import REPO, study_for
from gaitlib.common.training_env import job_environment
from gaitlib.common.validation import JOB_TIME_LIMIT

from .cluster import CANCELLED
from .job_plan import Job
from .progress import PROGRESS_VARIABLE
from .stamps import NOTEBOOKS, Stamps

KERNEL_ATTEMPTS = 3     # papermill runs of a job whose kernel ran no cell, before it counts as failed
CLUSTER_FAILED = -1     # the return code of a job the cluster could not run (its workers kept dying)
START_TIMEOUT_S = 180   # papermill's wait for a new kernel (its default of 60 s is short on a loaded machine)


def ran_no_cell(notebook: Path) -> bool:
    """Whether papermill's kernel executed no cell of ``notebook`` (also when the file is missing or unreadable).

    Such a run never started: kernels started side by side can pick the same free port (papermill issue 511,
    ``ZMQError: Address already in use``), or a loaded machine misses the start timeout. It says nothing of
    the job, so the batch runs it again; a job that failed in a cell (its parameters cell always runs first)
    is never rerun."""
    try:
        cells = json.loads(Path(notebook).read_text())["cells"]
    except (OSError, ValueError, KeyError, TypeError):
        return True
    return not any(cell.get("cell_type") == "code" and cell.get("execution_count") for cell in cells)


POLL_S = 0.2            # how often a running job's process is looked at (its time limit, a stop)
LOW_DISK_BYTES = 1 << 20  # less free space than this beside a failed job: the disk is full


class Stopped(Exception):
    """The batch was asked to stop (SIGINT, SIGTERM): its running jobs were ended; the signal's name."""


def run_child(command: list[str], log, env: dict, pass_fds: tuple[int, ...], limit_s: float | None = None,
              started=None) -> tuple[int, float, bool]:
    """Run ``command`` to its end with its output in ``log``: its return code, its CPU seconds (user + system,
    with those of the children it waited for, such as papermill's kernel) and whether ``limit_s`` ended it.

    The child gets SIGKILL if the batch dies (``die_with_parent``), so a killed batch leaves no job holding its
    lock; past ``limit_s`` seconds it is ended with every process it started (``end_process_tree``: its kernel
    too, even a stopped one). ``started(child)`` is told the process, so that a stop can end it."""
    child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, pass_fds=pass_fds,
                             preexec_fn=die_with_parent)
    if started is not None:
        started(child)
    deadline = None if limit_s is None else time.monotonic() + limit_s
    timed_out = False
    try:
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            if deadline is not None and not timed_out and time.monotonic() > deadline:
                timed_out = True
                end_process_tree(child.pid)
            time.sleep(POLL_S)
    except BaseException:
        end_process_tree(child.pid)
        child.wait()
        raise
    child.returncode = os.waitstatus_to_exitcode(status)
    return child.returncode, usage.ru_utime + usage.ru_stime, timed_out


@contextmanager
def stop_on_signals(runner: "Runner", signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)):
    """While the batch runs, SIGINT (Ctrl-C) and SIGTERM end its running jobs (``Runner.stop``) and raise Stopped
    with the signal's name; another signal while it stops is said and ignored (a second Ctrl-C loses nothing).
    After a stop they stay ignored: the process is on its way out with 128 + the signal's number, and a repeat
    during its exit would end it by the signal instead (a status of -N to a supervisor, not 128 + N)."""
    def handle(signum, frame):
        name = signal.Signals(signum).name
        if runner.stopping:
            print(f"{name}: already stopping the running jobs", flush=True)
            return
        print(f"\n{name}: stopping the running jobs", flush=True)
        runner.stop(name)
        raise Stopped(name)

    previous = {number: signal.signal(number, handle) for number in signals}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, signal.SIG_IGN if runner.stopping else handler)


def time_limit(job: Job, factor: float) -> float:
    """A job's time limit: ``factor`` (the profile's ``job_time_limit``) times its expected cost, plus papermill's
    wait for a kernel, which a loaded machine may spend before the job's own work begins."""
    return factor * max(job.cost, 1.0) + START_TIMEOUT_S


def failure_reason(job: Job, returncode: int, output_dir: Path) -> str:
    """Why a job failed, in words, from what the batch saw and the job's log: its time limit, a signal (the job's
    own or its kernel's), a full disk (naming the path), else the last error line."""
    import re

    from .kernel_watch import KERNEL_SIGNAL

    if job.reason:
        return job.reason
    text = ""
    for path in (job.log, job.executed):
        try:
            text += Path(path).read_text(errors="replace")[-200_000:] if path else ""
        except OSError:
            pass
    full = re.findall(r"No space left on device: '([^']+)'", text)
    if full or "No space left on device" in text or shutil.disk_usage(output_dir).free < LOW_DISK_BYTES:
        where = full[-1] if full else str(output_dir)
        return f"the disk is full ({shutil.disk_usage(output_dir).free} bytes free): could not write {where}"
    if returncode == CLUSTER_FAILED:
        said = [line[2:] for line in text.splitlines() if "the cluster could not run it" in line]
        return said[-1] if said else "the cluster could not run it"
    if returncode < 0:
        try:
            return f"its papermill process was killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"its papermill process ended with code {returncode}"
    if KERNEL_SIGNAL in text:
        name = text.rsplit(KERNEL_SIGNAL, 1)[1].split()[0]
        return f"its kernel was killed by {name} (as the out-of-memory killer does)"
    if "DeadKernelError" in text or "Kernel died" in text:
        return "its kernel died"
    errors = re.findall(r"^(\w*(?:Error|Exception|Exit)\b.*)$", text, flags=re.MULTILINE)
    return errors[-1][:300] if errors else f"papermill exit code {returncode}"


class Runner:
    def __init__(self, output_dir: Path, kernel: str, jobs: int, force: bool, client=None,
                 scheduler: str | None = None, time_limit: float = JOB_TIME_LIMIT):
        self.output_dir, self.kernel, self.parallel = Path(output_dir), kernel, max(1, jobs)
        self.time_limit = time_limit  # the profile's job_time_limit: a multiple of each job's expected cost
        self.children: dict[str, subprocess.Popen] = {}  # the running jobs' processes, for ``stop``
        self.stopping = ""  # the signal that stops the batch, once one came
        # With a Dask client every job is a task on the cluster (gaitlib.study.cluster); without, a local process.
        self.client, self.scheduler = client, scheduler
        self.workers: dict[str, str] = {}  # job name -> the Dask worker it ran on
        self.state = self.output_dir / ".batch"
        self.logs = self.output_dir / "logs"
        self.progress_dir = self.state / "progress"  # the running jobs' reports: never in a run folder
        self.forecast = None  # the ETA (schedule.Forecast), once ``run`` has planned
        self.scratch = self.state / f"running-{os.getpid()}"
        self.study = load_study()
        self.stamps = Stamps(self.output_dir, self.study, force)  # whether a job may be skipped, and why not
        self.lock_fds: tuple[int, ...] = ()
        self.lock_token = ""  # the batch's lock token: its jobs write under its lock (gaitlib.common.runs)

    def _environment(self, job: Job | None = None) -> dict:
        env = dict(os.environ)
        # Every job, on any --jobs, gets the same thread counts: floating-point sums, and so the
        # trained weights, depend on them. Parallelism comes from running jobs side by side.
        # The CPU pins, and the compile cache: a job reuses the epochs earlier jobs compiled (same numbers, fewer
        # seconds); a cluster worker names its own cache, for its own CPU (cluster.run_job).
        env = job_environment(env, self.study.training_threads, xla_cache=self.client is None)
        if self.lock_token:
            env[TOKEN_VARIABLE] = self.lock_token
        if job is not None:  # where the job reports its seed and epoch (gaitlib.study.progress)
            env[PROGRESS_VARIABLE] = str(self.progress_dir / f"{job.slug}.json")
        return env

    def run_job(self, job: Job) -> Job:
        job.why = self.stamps.why(job)
        if not job.why:
            job.status = "skipped"
            return job
        self.logs.mkdir(parents=True, exist_ok=True)
        self.scratch.mkdir(parents=True, exist_ok=True)
        scratch = self.scratch / f"{job.slug}.ipynb"
        job.log = self.logs / f"{job.slug}.log"
        command = [sys.executable, "-m", "gaitlib.study.kernel_watch", str(NOTEBOOKS / job.notebook), str(scratch),
                   "-k", self.kernel, "--cwd", str(REPO), "--no-progress-bar", "--start-timeout",
                   str(START_TIMEOUT_S), "-y", json.dumps(job.parameters)]
        start = time.perf_counter()
        for job.attempts in range(1, KERNEL_ATTEMPTS + 1):
            returncode, scratch, ran = self._execute(job, command, scratch, append=job.attempts > 1)
            ours = job.reason or self.stopping  # its time limit or a stop ended it: never a start that failed
            settled = returncode in (0, CLUSTER_FAILED, CANCELLED) or ours or not ran_no_cell(scratch)
            if settled or job.attempts == KERNEL_ATTEMPTS:
                break
            with open(job.log, "a") as log:
                log.write(f"\n# gaitlib.batch: the kernel ran no cell (it did not start; papermill exit code "
                          f"{returncode}): attempt {job.attempts + 1} of {KERNEL_ATTEMPTS}\n")
            scratch.unlink(missing_ok=True)
        job.seconds = time.perf_counter() - start if ran is None else ran
        if returncode == 0 and all(p.is_file() for p in job.outputs) and not self.stopping:
            job.executed.parent.mkdir(parents=True, exist_ok=True)
            os.replace(scratch, job.executed)
            self.stamps.record(job)
            job.status = "ok"
        else:
            failed = self.logs / f"{job.slug}.ipynb"
            if scratch.exists():
                os.replace(scratch, failed)
            job.executed = failed
            job.status = "interrupted" if self.stopping else "failed"
            job.reason = (f"stopped by {self.stopping}" if self.stopping
                          else failure_reason(job, returncode, self.output_dir))
        return job

    def stop(self, why: str) -> None:
        """End every running job's processes (their kernels too) and start no other: ``why`` (e.g. 'SIGINT')
        names the cause in their lines and the summary."""
        self.stopping = self.stopping or why
        for child in list(self.children.values()):
            end_process_tree(child.pid)

    def _execute(self, job: Job, command: list[str], scratch: Path, append: bool) -> tuple[int, Path, float | None]:
        """One papermill run of ``job``: its return code, scratch notebook and, on a cluster, its seconds there."""
        if self.client is not None:
            return self._run_on_cluster(job, command, append)
        if self.stopping:  # a stop came between the plan and this start
            return -15, scratch, None
        limit = time_limit(job, self.time_limit)
        with open(job.log, "a" if append else "w") as log:
            # The child holds the batch's lock too: while it lives, no other batch takes the folder over.
            returncode, cpu, timed_out = run_child(command, log, self._environment(job), self.lock_fds, limit,
                                                   lambda child: self.children.__setitem__(job.name, child))
        self.children.pop(job.name, None)
        if timed_out:
            job.reason = (f"ended after its time limit of {limit:.0f} s ({self.time_limit:g} x its expected cost of "
                          f"{job.cost:.0f} s, plus {START_TIMEOUT_S} s for its kernel to start; the profile's "
                          "job_time_limit)")
            with open(job.log, "a") as log:
                log.write(f"\n# gaitlib.batch: {job.reason}\n")
        job.cpu_seconds = (job.cpu_seconds or 0.0) + cpu
        return returncode, scratch, None

    def _run_on_cluster(self, job: Job, command: list[str], append: bool = False) -> tuple[int, Path, float | None]:
        """The job's command as a Dask task (gaitlib.study.cluster.run_job): its return code, scratch notebook, seconds.

        The worker runs its own interpreter, with its own environment plus what ours sets for jobs (the thread
        counts, the scheduler's address for a distributed search); a remote process cannot hold our lock.
        """
        from .cluster import ADDRESS_VARIABLE, ClusterError, submit_job

        env = {k: v for k, v in self._environment(job).items() if os.environ.get(k) != v}
        env[ADDRESS_VARIABLE] = self.scheduler or ""
        here = str(self.scratch / f"{job.slug}.ipynb")  # the worker makes its own, unique per attempt
        argv = ["{scratch}" if part == here else part for part in command[1:]]
        try:
            result = submit_job(self.client, job.slug, argv, env, job.log, self.scratch, job.slug, REPO, append)
        except ClusterError as err:
            with open(job.log, "a") as log:
                log.write(f"\n# {err}\n")
            return CLUSTER_FAILED, self.scratch / f"{job.slug}.ipynb", None
        self.workers[job.name] = result["worker"]
        return result["returncode"], Path(result["scratch"]), result["seconds"]

    def run(self, jobs: list[Job]) -> list[Job]:
        """Every job, each once the jobs writing its inputs are done, the longest ready one first; when the
        preprocessing fails, nothing else runs."""
        from .progress_line import ProgressLine
        from .schedule import dependencies, machine_pace, previous_cost, start_order

        for job in jobs:  # the last batch's measured time beats the estimate
            job.cost = previous_cost(self.stamps.record_file(job)) or job.cost
        needs = dependencies(jobs)
        finished: set[str] = set()
        pending = list(jobs)
        # On a cluster the scheduler decides how many run at once (one per worker slot).
        slots = self.parallel if self.client is None else max(1, len(jobs))
        profile = next((job.parameters["profile"] for job in jobs if "profile" in job.parameters), "")
        pace = machine_pace(self.output_dir, profile, slots=slots, probe=self.client is None)
        runs = self._expected_to_run(jobs, needs)
        line = ProgressLine(jobs, needs, slots, pace, self.progress_dir, runs)
        self.forecast = line.forecast
        poll_s = 5.0  # how often the line reads the running jobs' reports
        try:
            with ThreadPoolExecutor(slots) as pool:
                running: dict = {}
                while pending or running:
                    ready = start_order([job for job in pending if needs[job.name] <= finished])
                    for job in ready[:slots - len(running)]:
                        pending.remove(job)
                        line.start(job)
                        running[pool.submit(self.run_job, job)] = job
                    if not running:
                        raise RuntimeError(f"jobs wait for each other: {', '.join(j.name for j in pending)}")
                    done, _ = wait(running, timeout=poll_s, return_when=FIRST_COMPLETED)
                    if not done:
                        line.tick()
                    for future in done:
                        job = running.pop(future)
                        line.finish(future.result(), self._status_line(job))
                        finished.add(job.name)
                        if job.wave == 0 and job.status == "failed":  # nothing can run without targets
                            for other in pending:
                                other.status = "not run"
                                line.finish(other, f"{other.status:>7}  {other.name}")
                            pending = []
        finally:
            line.close()
            shutil.rmtree(self.scratch, ignore_errors=True)
        return jobs

    def _expected_to_run(self, jobs: list[Job], needs: dict[str, set[str]]) -> set[str]:
        """The jobs this batch will run, for its first ETA: those whose stamp changed, and every job after one."""
        runs: set[str] = set()
        for job in sorted(jobs, key=lambda j: j.wave):
            if needs[job.name] & runs or self.stamps.why(job):
                runs.add(job.name)
        return runs

    def _status_line(self, job: Job) -> str:
        retried = f"; its kernel started at attempt {job.attempts}" if job.attempts > 1 else ""
        detail = "" if job.status == "skipped" else f" in {job.seconds:.0f} s ({job.why}{retried})"
        if job.reason:
            detail += f": {job.reason}"
        if job.name in self.workers:
            detail += f" on {self.workers[job.name]}"
        return f"{job.status:>7}  {job.name}{detail}"

    def render_reports(self, jobs: list[Job]) -> None:
        """HTML for every executed notebook, and the index page (after the report notebook)."""
        report_jobs = [job for job in jobs if job.wave == max(j.wave for j in jobs)]
        fresh = any(job.status == "ok" for job in jobs)
        if not fresh and (self.output_dir / "reports" / "index.html").is_file():
            return
        if not any(job.status in ("ok", "skipped") for job in report_jobs):
            return
        from gaitlib.evaluation.study_tables import load_tables
        from gaitlib.report.html import build_reports

        # The report notebook of this batch has just built every table; its HTML step reuses them.
        built = load_tables(self.output_dir) if all(job.status == "ok" for job in report_jobs) else None
        index = build_reports(self.output_dir, study_for(self.output_dir), built)  # on the data's grid
        print(f"report: {index}")


def summary(jobs: list[Job], seconds: float | None = None, stopped: str = "", halted: str = "") -> str:
    """The batch's last lines: the jobs counted by status, then each job that failed or did not finish, and why."""
    counts = {s: sum(j.status == s for j in jobs) for s in ("ok", "skipped", "failed", "interrupted", "not run")}
    counts["not run"] += sum(j.status == "pending" for j in jobs)
    took = f" in {seconds / 60:.1f} min" if seconds is not None else ""
    lines = [", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" of {len(jobs)} jobs{took}"]
    if stopped:
        done = [j.name for j in jobs if j.status in ("ok", "skipped")]
        lines.insert(0, f"STOPPED by {stopped}: {len(done)} job(s) finished ({', '.join(done) or 'none'}); the "
                        "others did not, and the next batch runs them (finished seeds are reused)")
    for job in jobs:
        if job.status == "failed":
            reason = f"{job.reason}; " if job.reason else ""
            lines.append(f"FAILED {job.name}: {reason}executed notebook {job.executed}, log {job.log}")
        elif job.status == "interrupted":
            lines.append(f"INTERRUPTED {job.name} ({job.reason or 'stopped'}), log {job.log}")
        elif job.status in ("not run", "pending"):
            why = "the batch was stopped" if stopped else (halted or "the preprocessing failed")
            lines.append(f"NOT RUN {job.name} ({why})")
    return "\n".join(lines)
