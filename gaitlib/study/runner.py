"""Runs the batch's jobs (``job_plan.Job``), resumable and fault-tolerant.

A job starts once the jobs that write its inputs are done (``gaitlib.study.schedule``: preprocessing
first; an ensemble after its members; a personalization fold after its LOSO fold; the report last), the
longest ready job first, up to ``jobs`` papermill processes at a time (or on a Dask cluster); the
progress bar's ETA comes from the jobs' expected costs. Every training job uses the
same fixed thread count (``training_threads`` in params/study.yaml), so results never depend
on how many run at once. A job is skipped only when its stamp matches: its notebook, parameters, the
params files, the ``gaitlib`` source, its inputs' content (the data file's for preprocessing)
and its outputs' content as they were when it finished; so an interrupted batch resumes, and
a code fix, a replaced data file or a hand-edited output reruns what depends on it. Each job
executes into a scratch notebook and moves it next to its outputs only when it succeeds; a
failing job does not stop the others.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from tqdm import tqdm

from gaitlib.common.config import load_profile, load_study
from gaitlib.common.processes import with_xla_cache
from gaitlib.common.provenance import data_identity, environment_digest, files_digest, notebook_modules, source_digest
from gaitlib.common.runs import REPO, TOKEN_VARIABLE, study_for

from .cluster import CANCELLED
from .job_plan import Job

NOTEBOOKS = REPO / "notebooks"
LOCATIONS = ("output_dir", "data_path")  # where, not what: the data file's content is its own stamp entry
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


def run_child(command: list[str], log, env: dict, pass_fds: tuple[int, ...]) -> tuple[int, float]:
    """Run ``command`` to its end with its output in ``log``: its return code and its CPU seconds (user + system,
    with those of the children it waited for, such as papermill's kernel)."""
    child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, pass_fds=pass_fds)
    try:
        _, status, usage = os.wait4(child.pid, 0)
    except BaseException:
        child.kill()
        child.wait()
        raise
    child.returncode = os.waitstatus_to_exitcode(status)
    return child.returncode, usage.ru_utime + usage.ru_stime


def progress_bar(jobs: list[Job]) -> tqdm:
    """A bar over the jobs' expected cost, so that its ETA weighs a long training more than a report."""
    bar = tqdm(total=round(sum(job.cost for job in jobs), 1), desc=f"study: 0/{len(jobs)} jobs", file=sys.stdout,
               unit="cost-s", bar_format="{desc}, {percentage:3.0f}% of the expected cost |{bar:20}| "
                                         "[{elapsed} elapsed, ETA {remaining}]")
    bar.jobs_done, bar.jobs_total = 0, len(jobs)
    return bar


class Runner:
    def __init__(self, output_dir: Path, kernel: str, jobs: int, force: bool, client=None,
                 scheduler: str | None = None):
        self.output_dir, self.kernel, self.parallel, self.force = Path(output_dir), kernel, max(1, jobs), force
        # With a Dask client every job is a task on the cluster (gaitlib.study.cluster); without, a local process.
        self.client, self.scheduler = client, scheduler
        self.workers: dict[str, str] = {}  # job name -> the Dask worker it ran on
        self.state = self.output_dir / ".batch"
        self.logs = self.output_dir / "logs"
        self.scratch = self.state / f"running-{os.getpid()}"
        self.study = load_study()
        self.data_cache = self.state / "data_hashes.json"
        self.lock_fds: tuple[int, ...] = ()
        self.lock_token = ""  # the batch's lock token: its jobs write under its lock (gaitlib.common.runs)
        # The same for every job of this batch: read once, when the batch starts.
        self.params_digests: dict[str, str] = {}
        self.environment = environment_digest()

    def _params_digest(self, profile: str | None) -> str:
        """The params a job reads: study.yaml, the cases, baselines.yaml, and its profile's settings as resolved,
        without the parallelism ones (other profiles, and how a run is spread, never rerun it)."""
        key = profile or ""
        if key not in self.params_digests:
            folder = self.study.params_dir
            read = [folder / "study.yaml", folder / "baselines.yaml", *sorted(folder.glob("cases/*.yaml"))]
            files = files_digest(read, root=folder)
            settings = {}
            if profile:
                settings = load_profile(profile, self.study).record
            self.params_digests[key] = json.dumps({"files": files, "profile": settings}, sort_keys=True, default=str)
        return self.params_digests[key]

    def _stamp(self, job: Job) -> dict:
        """What the job's result depends on, part by part, so a rerun can say what changed. Paths are hashed
        relative to the repository or the output folder, so moving either reruns nothing."""
        notebook = NOTEBOOKS / job.notebook
        return {"notebook": files_digest([notebook], root=REPO),
                "parameters": json.dumps({k: v for k, v in job.parameters.items() if k not in LOCATIONS},
                                         sort_keys=True, default=str),
                "params files": self._params_digest(job.parameters.get("profile")),
                "gaitlib source": source_digest(notebook_modules(notebook)),
                "inputs": files_digest(list(job.inputs), root=self.output_dir),
                "data file": (data_identity(job.data_file, self.data_cache)["sha256"]
                              if job.data_file and Path(job.data_file).is_file() else job.data_file),
                "environment": self.environment}

    def _state_file(self, job: Job) -> Path:
        return self.state / f"{job.slug}.json"

    def why(self, job: Job) -> str:
        """'' when the job can be skipped, else what changed since its last success."""
        job.stamp = self._stamp(job)
        if self.force:
            return "--force"
        if not all(p.is_file() for p in job.outputs) or not job.executed.is_file():
            return "outputs missing"
        try:
            state = json.loads(self._state_file(job).read_text())
        except (OSError, ValueError):
            return "no record of a finished run"
        changed = [k for k, v in job.stamp.items() if state.get("stamp", {}).get(k) != v]
        if changed:
            return ", ".join(changed) + " changed"
        if state.get("outputs") != files_digest(job.outputs, root=self.output_dir):
            return "outputs changed since the job finished"
        return ""

    def record(self, job: Job) -> None:
        """Remember a success: the stamp the job ran with and its outputs' digest as it left them."""
        state = {"stamp": job.stamp or self._stamp(job), "outputs": files_digest(job.outputs, root=self.output_dir),
                 "finished": time.strftime("%Y-%m-%d %H:%M:%S %z"), "seconds": round(job.seconds, 1)}
        if job.cpu_seconds is not None:
            state["cpu_seconds"] = round(job.cpu_seconds, 1)
        self.state.mkdir(parents=True, exist_ok=True)
        self._state_file(job).write_text(json.dumps(state, indent=1))

    def _environment(self) -> dict:
        env = dict(os.environ)
        # Every job, on any --jobs, gets the same thread counts: floating-point sums, and so the
        # trained weights, depend on them. Parallelism comes from running jobs side by side.
        threads = str(self.study.training_threads)
        env.update(TF_NUM_INTRAOP_THREADS=threads, TF_NUM_INTEROP_THREADS=threads, OMP_NUM_THREADS=threads,
                   OPENBLAS_NUM_THREADS=threads, MKL_NUM_THREADS=threads)
        env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
        if self.client is None:  # a job reuses the epochs earlier jobs compiled (same numbers, fewer seconds); a
            env = with_xla_cache(env)  # cluster worker names its own cache, for its own CPU (cluster.run_job)
        if self.lock_token:
            env[TOKEN_VARIABLE] = self.lock_token
        return env

    def run_job(self, job: Job) -> Job:
        job.why = self.why(job)
        if not job.why:
            job.status = "skipped"
            return job
        self.logs.mkdir(parents=True, exist_ok=True)
        self.scratch.mkdir(parents=True, exist_ok=True)
        scratch = self.scratch / f"{job.slug}.ipynb"
        job.log = self.logs / f"{job.slug}.log"
        command = [sys.executable, "-m", "papermill", str(NOTEBOOKS / job.notebook), str(scratch),
                   "-k", self.kernel, "--cwd", str(REPO), "--no-progress-bar", "--start-timeout",
                   str(START_TIMEOUT_S), "-y", json.dumps(job.parameters)]
        start = time.perf_counter()
        for job.attempts in range(1, KERNEL_ATTEMPTS + 1):
            returncode, scratch, ran = self._execute(job, command, scratch, append=job.attempts > 1)
            settled = returncode in (0, CLUSTER_FAILED, CANCELLED) or not ran_no_cell(scratch)
            if settled or job.attempts == KERNEL_ATTEMPTS:
                break
            with open(job.log, "a") as log:
                log.write(f"\n# gaitlib.batch: the kernel ran no cell (it did not start; papermill exit code "
                          f"{returncode}): attempt {job.attempts + 1} of {KERNEL_ATTEMPTS}\n")
            scratch.unlink(missing_ok=True)
        job.seconds = time.perf_counter() - start if ran is None else ran
        if returncode == 0 and all(p.is_file() for p in job.outputs):
            job.executed.parent.mkdir(parents=True, exist_ok=True)
            os.replace(scratch, job.executed)
            self.record(job)
            job.status = "ok"
        else:
            failed = self.logs / f"{job.slug}.ipynb"
            if scratch.exists():
                os.replace(scratch, failed)
            job.executed = failed
            job.status = "failed"
        return job

    def _execute(self, job: Job, command: list[str], scratch: Path, append: bool) -> tuple[int, Path, float | None]:
        """One papermill run of ``job``: its return code, scratch notebook and, on a cluster, its seconds there."""
        if self.client is not None:
            return self._run_on_cluster(job, command, append)
        with open(job.log, "a" if append else "w") as log:
            # The child holds the batch's lock too: while it lives, no other batch takes the folder over.
            returncode, cpu = run_child(command, log, self._environment(), self.lock_fds)
        job.cpu_seconds = (job.cpu_seconds or 0.0) + cpu
        return returncode, scratch, None

    def _run_on_cluster(self, job: Job, command: list[str], append: bool = False) -> tuple[int, Path, float | None]:
        """The job's command as a Dask task (gaitlib.study.cluster.run_job): its return code, scratch notebook, seconds.

        The worker runs its own interpreter, with its own environment plus what ours sets for jobs (the thread
        counts, the scheduler's address for a distributed search); a remote process cannot hold our lock.
        """
        from .cluster import ADDRESS_VARIABLE, ClusterError, submit_job

        env = {k: v for k, v in self._environment().items() if os.environ.get(k) != v}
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
        from .schedule import dependencies, previous_cost, start_order

        for job in jobs:  # the last batch's measured time beats the estimate
            job.cost = previous_cost(self._state_file(job)) or job.cost
        needs = dependencies(jobs)
        finished: set[str] = set()
        pending = list(jobs)
        # On a cluster the scheduler decides how many run at once (one per worker slot).
        slots = self.parallel if self.client is None else max(1, len(jobs))
        bar = progress_bar(jobs)
        try:
            with ThreadPoolExecutor(slots) as pool:
                running: dict = {}
                while pending or running:
                    ready = start_order([job for job in pending if needs[job.name] <= finished])
                    for job in ready[:slots - len(running)]:
                        pending.remove(job)
                        running[pool.submit(self.run_job, job)] = job
                    if not running:
                        raise RuntimeError(f"jobs wait for each other: {', '.join(j.name for j in pending)}")
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for future in done:
                        job = running.pop(future)
                        self._finish(future.result(), bar)
                        finished.add(job.name)
                        if job.wave == 0 and job.status == "failed":  # nothing can run without targets
                            for other in pending:
                                other.status = "not run"
                                self._advance(other, bar)
                            pending = []
        finally:
            bar.close()
            shutil.rmtree(self.scratch, ignore_errors=True)
        return jobs

    @staticmethod
    def _advance(job: Job, bar) -> None:
        """The bar moves by the job's expected cost; its postfix counts jobs."""
        bar.jobs_done += 1
        bar.set_description_str(f"study: {bar.jobs_done}/{bar.jobs_total} jobs", refresh=False)
        bar.update(job.cost)

    def _finish(self, job: Job, bar) -> None:
        retried = f"; its kernel started at attempt {job.attempts}" if job.attempts > 1 else ""
        detail = "" if job.status == "skipped" else f" in {job.seconds:.0f} s ({job.why}{retried})"
        if job.name in self.workers:
            detail += f" on {self.workers[job.name]}"
        bar.write(f"{job.status:>7}  {job.name}{detail}")
        self._advance(job, bar)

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


def summary(jobs: list[Job], seconds: float | None = None) -> str:
    counts = {s: sum(j.status == s for j in jobs) for s in ("ok", "skipped", "failed", "not run")}
    took = f" in {seconds / 60:.1f} min" if seconds is not None else ""
    lines = [", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" of {len(jobs)} jobs{took}"]
    for job in jobs:
        if job.status == "failed":
            lines.append(f"FAILED {job.name}: executed notebook {job.executed}, log {job.log}")
        elif job.status == "not run":
            lines.append(f"NOT RUN {job.name} (the preprocessing failed)")
    return "\n".join(lines)
