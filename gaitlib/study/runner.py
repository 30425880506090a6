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
failing job does not stop the others. SIGINT (Ctrl-C) or SIGTERM asks the batch to stop (``StopSignals``): its
loop ends the running jobs and starts no other.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from gaitlib.common.config import load_study
from gaitlib.common.locks import TOKEN_VARIABLE
from gaitlib.common.processes import end_process_tree, with_parent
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


def start_child(command: list[str], log, env: dict, pass_fds: tuple[int, ...]) -> subprocess.Popen:
    """``command`` started with its output in ``log``, told this process's PID (``with_parent``): the job's
    process (``kernel_watch``) arms its own SIGKILL on the batch's death at its start, so a killed batch leaves no
    job holding its lock (nothing runs between the fork and the exec: this process runs threads)."""
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=with_parent(env), pass_fds=pass_fds)


def watch_child(child: subprocess.Popen, limit_s: float | None = None) -> tuple[int, float, bool]:
    """Wait for ``child``: its return code, its CPU seconds (user + system, with those of the children it waited
    for, such as papermill's kernel) and whether ``limit_s`` ended it: past ``limit_s`` seconds it is ended with
    every process it started (``end_process_tree``: its kernel too, even a stopped one)."""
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


def _say(text: str) -> None:
    """``text`` on stderr in one ``os.write``, as a signal handler may: no buffer of Python's, nothing raised."""
    try:
        os.write(2, text.encode())
    except OSError:
        pass


class StopSignals:
    """SIGINT (Ctrl-C) and SIGTERM as a request to stop the batch, inside ``with StopSignals():``.

    The handler only notes the first signal's name (``name``) and says so on stderr (``_say``): it neither prints
    (a print can land inside the main thread's own write to the same stream, and raise there) nor raises (the
    exception would come out of whatever the main thread was doing, a ``finally`` or the summary included). The
    runner's loop sees the request within ``POLL_S`` and ends the running jobs (``Runner.check_stop``); the batch's
    ``main`` returns 128 + the signal's number (``status``), wherever it was. A signal after the first is said and
    ignored: a second Ctrl-C loses nothing.

    On leaving, the caller's own handlers are back, so that Ctrl-C works again in a Python session that called the
    batch. With ``keep_ignored`` (the command line, whose process exits next) a stopped batch leaves both signals
    ignored instead: a repeat during the interpreter's exit would end it by the signal (a status of -N to a
    supervisor, not 128 + N). Outside the main thread, where Python sets no handler, it does nothing."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM), keep_ignored: bool = False):
        self.signals, self.keep_ignored = tuple(signals), keep_ignored
        self.name = ""  # the first signal's name, once one came
        self.previous: dict[int, object] = {}

    def handle(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if self.name:
            _say(f"{name}: already stopping the running jobs\n")
            return
        self.name = name
        _say(f"\n{name}: stopping the running jobs\n")

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for number in self.signals:
                self.previous[number] = signal.signal(number, self.handle)
        return self

    def __exit__(self, *exc) -> None:
        for number, handler in self.previous.items():
            if self.keep_ignored and self.name:
                handler = signal.SIG_IGN
            # None: a handler not set from Python, which cannot be set back from Python: the default then.
            signal.signal(number, signal.SIG_DFL if handler is None else handler)
        self.previous = {}

    def status(self, code: int) -> int:
        """``code``, or 128 + the signal's number once one came (130 for Ctrl-C, 143 for SIGTERM)."""
        return 128 + signal.Signals[self.name].value if self.name else code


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
                 scheduler: str | None = None, time_limit: float = JOB_TIME_LIMIT, signals: StopSignals | None = None):
        self.output_dir, self.kernel, self.parallel = Path(output_dir), kernel, max(1, jobs)
        self.time_limit = time_limit  # the profile's job_time_limit: a multiple of each job's expected cost
        self.children: dict[str, subprocess.Popen] = {}  # the running jobs' processes, for ``stop``
        self.stopping = ""  # the signal that stops the batch, once ``stop`` began
        self.signals = signals  # where a stop is asked for (``StopSignals``): the loop looks every POLL_S
        self._starting = threading.Lock()  # a job starts and is registered, or a stop takes the children: not both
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
            ours = job.reason or self.asked()  # its time limit or a stop ended it: never a start that failed
            settled = returncode in (0, CLUSTER_FAILED, CANCELLED) or ours or not ran_no_cell(scratch)
            if settled or job.attempts == KERNEL_ATTEMPTS:
                break
            with open(job.log, "a") as log:
                log.write(f"\n# gaitlib.batch: the kernel ran no cell (it did not start; papermill exit code "
                          f"{returncode}): attempt {job.attempts + 1} of {KERNEL_ATTEMPTS}\n")
            scratch.unlink(missing_ok=True)
        job.seconds = time.perf_counter() - start if ran is None else ran
        stopped = self.asked()
        if returncode == 0 and all(p.is_file() for p in job.outputs) and not stopped:
            job.executed.parent.mkdir(parents=True, exist_ok=True)
            os.replace(scratch, job.executed)
            self.stamps.record(job)
            job.status = "ok"
        else:
            failed = self.logs / f"{job.slug}.ipynb"
            if scratch.exists():
                os.replace(scratch, failed)
            job.executed = failed
            job.status = "interrupted" if stopped else "failed"
            job.reason = f"stopped by {stopped}" if stopped else failure_reason(job, returncode, self.output_dir)
        return job

    def stop(self, why: str) -> None:
        """End every running job's processes (their kernels too) and start no other: ``why`` (e.g. 'SIGINT')
        names the cause in their lines and the summary. A job being started meanwhile is registered before this
        takes the children, or sees ``stopping`` and never starts (``_execute``)."""
        with self._starting:
            self.stopping = self.stopping or why
            children = list(self.children.values())
        for child in children:
            end_process_tree(child.pid)

    def asked(self) -> str:
        """The signal that stops the batch ('SIGINT'), once one came (``signals``) or ``stop`` began; else ''."""
        return self.stopping or (self.signals.name if self.signals is not None else "")

    def check_stop(self) -> None:
        """Once a stop was asked for: end the running jobs (``stop``) and raise Stopped with the signal's name."""
        why = self.asked()
        if why:
            self.stop(why)
            raise Stopped(why)

    def _execute(self, job: Job, command: list[str], scratch: Path, append: bool) -> tuple[int, Path, float | None]:
        """One papermill run of ``job``: its return code, scratch notebook and, on a cluster, its seconds there."""
        if self.client is not None:
            if self.asked():  # a stop came between the plan and this start
                return -15, scratch, None
            return self._run_on_cluster(job, command, append)
        limit = time_limit(job, self.time_limit)
        env = self._environment(job)
        with self._starting:  # atomic with a stop: the stop ends this child, or this child never starts
            if self.asked():  # a stop came between the plan and this start
                return -15, scratch, None
            with open(job.log, "a" if append else "w") as log:
                # The child holds the batch's lock too: while it lives, no other batch takes the folder over.
                child = start_child(command, log, env, self.lock_fds)
            self.children[job.name] = child
        try:
            returncode, cpu, timed_out = watch_child(child, limit)
        finally:
            with self._starting:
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
        from .eta import machine_pace
        from .progress_line import ProgressLine
        from .schedule import dependencies, previous_cost, start_order

        self.check_stop()  # one asked for while the batch took its folder over: nothing starts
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
                tick = time.monotonic() + poll_s
                while pending or running:
                    self.check_stop()  # a stop: the running jobs ended, the pending ones left (the pool waits)
                    ready = start_order([job for job in pending if needs[job.name] <= finished])
                    for job in ready[:slots - len(running)]:
                        pending.remove(job)
                        line.start(job)
                        running[pool.submit(self.run_job, job)] = job
                    if not running:
                        raise RuntimeError(f"jobs wait for each other: {', '.join(j.name for j in pending)}")
                    done, _ = wait(running, timeout=POLL_S, return_when=FIRST_COMPLETED)  # a stop is seen soon
                    if not done and time.monotonic() >= tick:
                        tick = time.monotonic() + poll_s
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
