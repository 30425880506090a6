"""The batch runner: every notebook of the study as a papermill job, resumable and fault-tolerant.

    python -m gaitlib.batch --profile quick            # the whole study (what `make study` runs)
    python -m gaitlib.batch --models dnn lstm --cases 1 --profile smoke --seeds 2

A job starts once the jobs that write its inputs are done (``gaitlib.study.schedule``: preprocessing
first; an ensemble after its members; a personalisation fold after its LOSO fold; the report last), the
longest ready job first, up to ``--jobs`` papermill processes at a time (default: one per core); the
progress bar's ETA comes from the jobs' expected costs. Every training job uses the
same fixed thread count (``training_threads`` in params/study.yaml), so results never depend
on ``--jobs``. A job is skipped only when its stamp matches: its notebook, parameters, the
params files, the ``gaitlib`` source, its inputs' content (the data file's for preprocessing)
and its outputs' content as they were when it finished; so an interrupted batch resumes, and
a code fix, a replaced data file or a hand-edited output reruns what depends on it. Each job
executes into a scratch notebook and moves it next to its outputs only when it succeeds; a
failing job does not stop the others, and the batch ends with a summary and a non-zero exit.
One batch at a time may use an output folder (a lock in ``<output_dir>/.batch/lock``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from gaitlib.baselines import BASELINE_NAMES
from gaitlib.common.config import ParamsError, load_profile, load_study
from gaitlib.common.processes import with_xla_cache
from gaitlib.common.provenance import data_identity, environment_digest, files_digest, notebook_modules, source_digest
from gaitlib.common.runs import (
    ERRORS_SEEDS,
    GRID_FILE,
    PROPOSED,
    REPO,
    TOKEN_VARIABLE,
    BatchLock,
    BatchLocked,
    resolve_data_path,
    resolve_path,
    run_dir,
    seed_dir,
    study_for,
    study_runs,
)
from gaitlib.common.validation import PARALLELISM_SETTINGS

from .cluster import CANCELLED

NOTEBOOKS = REPO / "notebooks"
BASELINE_OUTPUTS = ("errors.csv", "continuity.csv", "predictions.csv", "surface.csv", "params.yaml")
LOCATIONS = ("output_dir", "data_path")  # where, not what: the data file's content is its own stamp entry
SEED_OUTPUTS = ("errors.csv", "continuity.csv", "predictions.csv", "surface.csv", "history.csv", "controller.npz",
                "params.yaml", "model.keras")  # every file of a seed the report or an ensemble reads


@dataclass
class Job:
    name: str                 # e.g. "train case1 dnn-proposed"
    notebook: str             # file under notebooks/
    parameters: dict
    executed: Path            # where the executed notebook goes on success
    outputs: list[Path]       # files that must exist for the job to count as done
    inputs: list[Path] = field(default_factory=list)  # files whose content the job depends on
    wave: int = 0
    data_file: str = ""       # the data file whose identity the job depends on (preprocessing)
    status: str = "pending"
    seconds: float = 0.0
    log: Path | None = None
    why: str = ""             # why it ran: what changed since its last success
    stamp: dict | None = None  # what it ran with, taken before it started
    attempts: int = 0         # papermill runs: more than 1 when a kernel never started (``ran_no_cell``)
    cost: float = 0.0         # expected CPU seconds (gaitlib.study.schedule): the start order and the ETA
    cpu_seconds: float | None = None  # the papermill process's CPU time, its kernel's included (local runs)

    @property
    def slug(self) -> str:
        return self.name.replace(" ", "_").replace("/", "_")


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


PARTS = ("main", "continuity", "loso", "personal")  # --only: the paper's study; the periodic ablation; leave one
# subject out; personalisation inside its folds (docs/study.md 15)


def _train_job(out: Path, common: dict, study, case: int, model: str, loss: str, profile: str, seeds: list[int],
               encoding: str, targets: Path, settings: dict) -> Job:
    """One model x loss x case (x phase encoding) over its seeds; ensembles wait for their members."""
    from gaitlib.common.config import load_case

    from .schedule import JOB_START_S, SMALL_JOB_S, training_seconds

    folder = run_dir(out, case, model, loss, encoding)
    members = study.ensembles.get(model, ())
    names = [n for n in SEED_OUTPUTS if not (members and n == "history.csv")]  # an ensemble is never trained
    outputs = [folder / ERRORS_SEEDS] + [seed_dir(out, case, model, loss, s, encoding) / name
                                         for s in seeds for name in names]
    member_inputs = [run_dir(out, case, m, loss, encoding) / ERRORS_SEEDS for m in members]
    member_inputs += [seed_dir(out, case, m, loss, s, encoding) / name for m in members
                      for s in seeds for name in ("params.yaml", "model.keras")]
    parameters = {**common, "case": case, "model": model, "loss": loss, "profile": profile, "seeds": list(seeds)}
    if encoding != "linear":
        parameters["phase_encoding"] = encoding
    rows = len(load_case(case, study)) * study.n_phase
    cost = SMALL_JOB_S["ensemble"] if members else JOB_START_S + training_seconds(
        [model], study, rows, len(seeds), settings, n_inputs=4 if encoding == "periodic" else 3)
    return Job(f"train case{case} {folder.name}", "02_train.ipynb", parameters, folder / "02_train.ipynb", outputs,
               [targets, *member_inputs], wave=2 if members else 1, cost=cost)


def loso_subjects(data_path: str, study) -> list[str]:
    """The held-out subjects, one fold job each: the data file's subjects, or the synthetic file's."""
    from gaitlib.data import DataFileError, data_subjects
    from gaitlib.data.synth import subject_names as synthetic_subjects

    if not data_path:
        return synthetic_subjects(study)
    try:
        return data_subjects(data_path)
    except (DataFileError, OSError) as err:  # the preprocessing job reports the file's fault
        print(f"warning: no leave-one-subject-out jobs: {err}", file=sys.stderr)
        return []


def plan(output_dir: Path, profile: str, data_path: str, cases: list[int], models: list[str],
         seeds: list[int], data_seed: int | None = None, parts: tuple[str, ...] = PARTS,
         subjects: list[str] | None = None) -> list[Job]:
    """The study's jobs: preprocessing; ``main``: every model x case x loss (all seeds in one job) and
    the baselines; ``continuity``: every learned model with the periodic phase encoding (the
    profile's ``periodic`` seeds); ``loso``: one job per held-out subject, both settings (notebook 05;
    ``subjects``: only those folds, default every subject of the data); then the report."""
    from gaitlib.common.config import list_cases, load_case
    from gaitlib.common.runs import LOSO_BASELINES, fold_dir, loso_dir
    from gaitlib.common.runs import LOSO_SETTINGS as SETTINGS
    from gaitlib.evaluation.study_tables import table_files
    from gaitlib.study.generalization import CURVES, PERSONAL_SETTING, TRAINING_CASE, loso_settings

    from .schedule import JOB_START_S, SMALL_JOB_S, training_seconds

    study = load_study()
    out = Path(output_dir)
    targets = out / "data" / "targets.csv"
    common = {"output_dir": str(out), "data_path": data_path}
    data_seed = study.seed if data_seed is None else data_seed
    jobs = [Job("preprocess", "01_preprocess.ipynb", {**common, "seed": data_seed},
                out / "data" / "01_preprocess.ipynb",
                [targets, out / "data" / "source.json", out / "data" / "continuity.csv",
                 out / "data" / GRID_FILE], wave=0,
                data_file=data_path, cost=SMALL_JOB_S["preprocess"])]
    settings = load_profile(profile, study)
    if "main" in parts:
        jobs += [_train_job(out, common, study, case, model, loss, profile, seeds, "linear", targets, settings)
                 for case, model, loss in study_runs(study, cases, models)]
        for case in cases:
            folder = out / "baselines" / f"case{case}"
            jobs.append(Job(f"baselines case{case}", "03_baselines.ipynb", {**common, "case": case},
                            folder / "03_baselines.ipynb",
                            [folder / b / name for b in BASELINE_NAMES for name in BASELINE_OUTPUTS]
                            + [folder / "basis" / "cv.csv", folder / "basis" / "orders.yaml"],
                            [targets], wave=1, cost=SMALL_JOB_S["baselines"]))
    if "continuity" in parts:
        periodic_seeds = (settings["periodic"] or {"seeds": settings["seeds"]})["seeds"]  # none given: all
        jobs += [_train_job(out, common, study, case, model, PROPOSED, profile, periodic_seeds, "periodic", targets,
                            settings) for case in cases for model in models]
    if "loso" in parts:
        loso_models = [*models, *LOSO_BASELINES]
        folds = loso_subjects(data_path, study) if subjects is None else list(subjects)
        fold_settings = loso_settings(profile, study)
        singles = dict.fromkeys(m for name in models for m in study.ensembles.get(name, (name,)))
        fold_cost = JOB_START_S + training_seconds(singles, study, len(load_case(TRAINING_CASE, study)) * study.n_phase,
                                                   len(fold_settings["seeds"]), fold_settings["training"])
        for subject in folds:  # one job per held-out subject: one training serves both settings
            outputs = [fold_dir(out, setting, m, subject) / name for setting in SETTINGS for m in loso_models
                       for name in ("errors.csv", "params.yaml")]
            outputs += [fold_dir(out, PERSONAL_SETTING, m, subject) / CURVES for m in loso_models]
            jobs.append(Job(f"loso {subject}", "05_generalization.ipynb",
                            {**common, "setting": "all", "model": loso_models, "profile": profile,
                             "subject": subject}, out / "loso" / "folds" / f"{subject}.ipynb",
                            outputs, [targets, out / "data" / "source.json"], wave=1, cost=fold_cost))
    if "personal" in parts:
        personal_models = [*models, *LOSO_BASELINES]
        folds = loso_subjects(data_path, study) if subjects is None else list(subjects)
        for subject in folds:  # after its LOSO fold, whose population curves it reads (never retrains)
            outputs = [out / "personal" / m / subject / name for m in personal_models
                       for name in ("errors.csv", "params.yaml")]
            curves = [fold_dir(out, PERSONAL_SETTING, m, subject) / CURVES for m in personal_models]
            jobs.append(Job(f"personal {subject}", "06_personalization.ipynb",
                            {**common, "model": personal_models, "subject": subject},
                            out / "personal" / "folds" / f"{subject}.ipynb", outputs,
                            [targets, out / "data" / "source.json", *curves], wave=2, cost=SMALL_JOB_S["personal"]))
    # The report reads every result file (and each run's params.yaml, for like with like); it writes every
    # table, and rebuilds the combined LOSO files from the folds: all of them watched, edited or deleted.
    results = [o for job in jobs[1:] for o in job.outputs if o.suffix in (".csv", ".yaml")]
    tables_written = [out / "tables" / name for name in table_files(sorted(set(list_cases(study)) | set(cases)))]
    combined = [loso_dir(out, s, m) / "errors.csv" for s in SETTINGS for m in [*models, *LOSO_BASELINES]
                ] if "loso" in parts else []
    jobs.append(Job("report", "04_report.ipynb", {"output_dir": str(out)}, out / "tables" / "04_report.ipynb",
                    [*tables_written, *combined], [targets, out / "data" / "continuity.csv", *results], wave=3,
                    cost=SMALL_JOB_S["report"]))
    return jobs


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
                settings = {k: v for k, v in load_profile(profile, self.study).items() if k not in PARALLELISM_SETTINGS}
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


def resolve_seeds(values: list[str] | None, profile_seeds: list[int]) -> list[int]:
    """``--seeds N`` takes the profile's first N; ``--seeds 1 2 3`` or ``--seeds 7,`` lists them."""
    from gaitlib.common.validation import check_seeds

    if not values:
        return list(profile_seeds)
    parts = [p for value in values for p in str(value).split(",") if p.strip()]
    try:
        numbers = [int(p) for p in parts]
    except ValueError:
        raise ParamsError(f"--seeds {' '.join(values)}: expected a count or a list of integers") from None
    if len(values) == 1 and "," not in values[0]:
        count = numbers[0]
        if not 1 <= count <= len(profile_seeds):
            raise ParamsError(f"--seeds {count}: a count must be between 1 and the profile's "
                              f"{len(profile_seeds)} seeds {profile_seeds}; give a list (e.g. --seeds 1 2 3 "
                              "or --seeds 7,) for other seeds")
        return list(profile_seeds[:count])
    return check_seeds(numbers, "--seeds")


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
    study = load_study()
    parser = argparse.ArgumentParser(prog="python -m gaitlib.batch", description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="quick", help="params/profiles/<name>.yaml (default: quick)")
    parser.add_argument("--data-path", default="", help="InclineExperiment.mat; empty: the synthetic stand-in")
    parser.add_argument("--output-dir", default="outputs", help="relative paths start at the repository root")
    parser.add_argument("--cases", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--models", nargs="+", default=list(study.model_names),
                        help="models to train (default: all seven); the DNN also runs the mae/mse ablation")
    parser.add_argument("--seeds", nargs="+", default=None,
                        help="N: the profile's first N seeds; or a list, e.g. --seeds 1 2 3 (--seeds 7, for one)")
    parser.add_argument("--jobs", type=int, default=_cores(),
                        help=f"papermill processes at once (default: one per core, here {_cores()})")
    parser.add_argument("--data-seed", type=int, default=study.seed, help="seed of the synthetic data")
    parser.add_argument("--force", action="store_true", help="rerun jobs even if their outputs are complete")
    parser.add_argument("--kernel", default=os.environ.get("GAITLIB_KERNEL", "gaitlib"))
    parser.add_argument("--only", nargs="+", choices=PARTS, default=list(PARTS), metavar="PART",
                        help="main: the paper's study (runs, baselines); continuity: the periodic phase-encoding "
                             "ablation (T9, F7); loso: leave one subject out; personal: personalisation inside "
                             "the LOSO folds, which it reads (T10, F8) (default: all four; preprocessing and the "
                             "report always run)")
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
        seeds = resolve_seeds(args.seeds, load_profile(args.profile, study)["seeds"])
        if not (args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")):  # a cluster's workers have their own
            check_kernel(args.kernel)
    except ParamsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    jobs = plan(output_dir, args.profile, data_path, args.cases, models, seeds, args.data_seed, tuple(args.only),
                args.loso_subjects)
    client, scheduler = None, None
    try:
        client, scheduler = _connect_cluster(args.scheduler, output_dir)
    except RuntimeError as err:  # gaitlib.common.processes.ClusterError: unreachable, no workers, a mismatched worker
        print(f"error: {err}", file=sys.stderr)
        return 2
    lock = BatchLock(output_dir)
    try:
        lock.acquire()
    except BatchLocked as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    try:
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
                    return 3
                print(f"note: cancelled {len(cancelled)} job(s) of that batch still running on the cluster: "
                      + ", ".join(cancelled))
        at_once = f"{args.jobs} job(s) at a time" if client is None else "one job per worker slot on the cluster"
        print(f"batch: profile {args.profile}, seeds {seeds}, parts {', '.join(args.only)}, {at_once}, "
              f"{study.training_threads} thread(s) per training, output {output_dir}", flush=True)
        start = time.perf_counter()
        runner = Runner(output_dir, args.kernel, args.jobs, args.force, client, scheduler)
        runner.lock_fds = (lock.handle.fileno(),)
        runner.lock_token = lock.token
        runner.run(jobs)
        seconds = time.perf_counter() - start
        _write_batch_record(output_dir, args.profile, seeds, data_path, args.jobs, seconds, jobs)
        runner.render_reports(jobs)
    finally:
        lock.release()
        if client is not None:
            client.close()
    print(summary(jobs, seconds))
    return 1 if any(job.status in ("failed", "not run") for job in jobs) else 0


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


def _write_batch_record(output_dir: Path, profile: str, seeds: list[int], data_path: str, parallel: int,
                        seconds: float, jobs: list[Job]) -> None:
    """The settings and timing of the last batch that ran anything, for the report's summary."""
    from gaitlib.common.runs import write_json

    if not any(job.status in ("ok", "failed") for job in jobs):
        return

    write_json({"profile": profile, "seeds": seeds, "data_path": data_path or "(synthetic stand-in)",
                "jobs": parallel, "seconds": round(seconds, 1), "finished": time.strftime("%Y-%m-%d %H:%M:%S %z"),
                "status": {job.name: job.status for job in jobs},
                "job_seconds": {job.name: round(job.seconds, 1) for job in jobs if job.status == "ok"},
                "job_cpu_seconds": {job.name: round(job.cpu_seconds, 1) for job in jobs
                                    if job.status == "ok" and job.cpu_seconds is not None},
                "expected_cost_s": {job.name: round(job.cost, 1) for job in jobs}},
               output_dir / "batch.json")


if __name__ == "__main__":
    sys.exit(main())
