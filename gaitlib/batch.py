"""The batch runner: every notebook of the study as a papermill job, resumable and fault-tolerant.

    python -m gaitlib.batch --profile quick            # the whole study (what `make study` runs)
    python -m gaitlib.batch --models dnn lstm --cases 1 --profile smoke

Jobs run in waves (preprocessing; single models and baselines; ensembles; report), up to
``--jobs`` papermill processes at a time. A job whose outputs exist and whose parameters and
inputs are unchanged is skipped, so an interrupted batch resumes. Each job executes into a
scratch notebook and moves it next to its outputs only when it succeeds; a failing job does
not stop the others, and the batch ends with a summary and a non-zero exit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from .baselines import BASELINE_NAMES
from .config import load_study
from .runs import run_dir, study_runs

REPO = Path(__file__).resolve().parent.parent
NOTEBOOKS = REPO / "notebooks"


@dataclass
class Job:
    name: str                 # e.g. "train case1 dnn-proposed"
    notebook: str             # file under notebooks/
    parameters: dict
    executed: Path            # where the executed notebook goes on success
    outputs: list[Path]       # files that must exist for the job to count as done
    inputs: list[Path] = field(default_factory=list)  # files whose content the job depends on
    wave: int = 0
    status: str = "pending"
    seconds: float = 0.0
    log: Path | None = None

    @property
    def slug(self) -> str:
        return self.name.replace(" ", "_").replace("/", "_")


def _digest(paths: list[Path]) -> str:
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(str(path).encode())
        digest.update(path.read_bytes() if path.is_file() else b"<missing>")
    return digest.hexdigest()


def _stamp(job: Job, params_dir: Path) -> str:
    """What the job's result depends on: its notebook, parameters, the params files and its inputs."""
    content = {"notebook": _digest([NOTEBOOKS / job.notebook]), "parameters": job.parameters,
               "params": _digest(sorted(params_dir.rglob("*.yaml"))), "inputs": _digest(list(job.inputs))}
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def plan(output_dir: Path, profile: str, data_path: str, cases: list[int], models: list[str],
         seed: int) -> list[Job]:
    """The study's jobs: preprocessing, every model x case x loss, the baselines and the report."""
    study = load_study()
    out = Path(output_dir)
    targets = out / "data" / "targets.csv"
    common = {"output_dir": str(out), "data_path": data_path}
    jobs = [Job("preprocess", "01_preprocess.ipynb", {**common, "seed": seed}, out / "data" / "01_preprocess.ipynb",
                [targets, out / "data" / "source.json"], wave=0)]
    for case, model, loss in study_runs(study, cases, models):
        folder = run_dir(out, case, model, loss)
        member_inputs = [run_dir(out, case, m, loss) / "model.keras" for m in study.ensembles.get(model, ())]
        jobs.append(Job(f"train case{case} {model}-{loss}", "02_train.ipynb",
                        {**common, "case": case, "model": model, "loss": loss, "profile": profile, "seed": seed},
                        folder / "02_train.ipynb", [folder / "errors.csv", folder / "predictions.csv"],
                        [targets, *member_inputs], wave=2 if model in study.ensembles else 1))
    for case in cases:
        folder = out / "baselines" / f"case{case}"
        jobs.append(Job(f"baselines case{case}", "03_baselines.ipynb", {**common, "case": case},
                        folder / "03_baselines.ipynb", [folder / b / "errors.csv" for b in BASELINE_NAMES],
                        [targets], wave=1))
    error_files = [o for job in jobs[1:] for o in job.outputs if o.name == "errors.csv"]
    jobs.append(Job("report", "04_report.ipynb", {"output_dir": str(out)}, out / "tables" / "04_report.ipynb",
                    [out / "tables" / "claims.csv"], error_files, wave=3))
    return jobs


class Runner:
    def __init__(self, output_dir: Path, kernel: str, jobs: int, force: bool):
        self.output_dir, self.kernel, self.parallel, self.force = Path(output_dir), kernel, max(1, jobs), force
        self.state = self.output_dir / ".batch"
        self.logs = self.output_dir / "logs"
        self.params_dir = load_study().params_dir

    def _done(self, job: Job) -> bool:
        stamp_file = self.state / f"{job.slug}.stamp"
        return (not self.force and all(p.is_file() for p in job.outputs) and job.executed.is_file()
                and stamp_file.is_file() and stamp_file.read_text() == _stamp(job, self.params_dir))

    def _environment(self) -> dict:
        env = dict(os.environ)
        # Parallel jobs share the cores instead of each grabbing all of them.
        threads = str(max(1, (os.cpu_count() or 1) // self.parallel))
        if self.parallel > 1:
            env.update(TF_NUM_INTRAOP_THREADS=threads, TF_NUM_INTEROP_THREADS="1", OMP_NUM_THREADS=threads)
        env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
        return env

    def run_job(self, job: Job) -> Job:
        if self._done(job):
            job.status = "skipped"
            return job
        self.logs.mkdir(parents=True, exist_ok=True)
        scratch = self.state / "running" / f"{job.slug}.ipynb"
        scratch.parent.mkdir(parents=True, exist_ok=True)
        job.log = self.logs / f"{job.slug}.log"
        command = [sys.executable, "-m", "papermill", str(NOTEBOOKS / job.notebook), str(scratch),
                   "-k", self.kernel, "--cwd", str(REPO), "--no-progress-bar", "-y", json.dumps(job.parameters)]
        start = time.perf_counter()
        with open(job.log, "w") as log:
            result = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=self._environment())
        job.seconds = time.perf_counter() - start
        if result.returncode == 0 and all(p.is_file() for p in job.outputs):
            job.executed.parent.mkdir(parents=True, exist_ok=True)
            os.replace(scratch, job.executed)
            (self.state / f"{job.slug}.stamp").write_text(_stamp(job, self.params_dir))
            job.status = "ok"
        else:
            failed = self.logs / f"{job.slug}.ipynb"
            if scratch.exists():
                os.replace(scratch, failed)
            job.executed = failed
            job.status = "failed"
        return job

    def run(self, jobs: list[Job]) -> list[Job]:
        bar = tqdm(total=len(jobs), unit="job", desc="study", file=sys.stdout)
        for wave in sorted({job.wave for job in jobs}):
            batch = [job for job in jobs if job.wave == wave]
            if wave == 0:
                for job in batch:
                    self._finish(self.run_job(job), bar)
                if any(job.status == "failed" for job in batch):  # nothing can run without targets
                    for job in jobs:
                        if job.status == "pending":
                            job.status = "not run"
                            bar.update(1)
                    break
                continue
            with ThreadPoolExecutor(self.parallel) as pool:
                for future in as_completed([pool.submit(self.run_job, job) for job in batch]):
                    self._finish(future.result(), bar)
            if wave == max(job.wave for job in jobs):
                self._render_reports(batch)
        bar.close()
        return jobs

    def _finish(self, job: Job, bar) -> None:
        timing = f" in {job.seconds:.0f} s" if job.status != "skipped" else ""
        bar.write(f"{job.status:>7}  {job.name}{timing}")
        bar.update(1)

    def _render_reports(self, report_jobs: list[Job]) -> None:
        """HTML for every executed notebook, and the index page (after the report notebook)."""
        fresh = any(job.status == "ok" for job in report_jobs)
        if not fresh and (self.output_dir / "reports" / "index.html").is_file():
            return
        if not any(job.status in ("ok", "skipped") for job in report_jobs):
            return
        from .report import build_reports

        index = build_reports(self.output_dir)
        print(f"report: {index}")


def summary(jobs: list[Job]) -> str:
    counts = {s: sum(j.status == s for j in jobs) for s in ("ok", "skipped", "failed", "not run")}
    lines = [", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" of {len(jobs)} jobs"]
    for job in jobs:
        if job.status == "failed":
            lines.append(f"FAILED {job.name}: executed notebook {job.executed}, log {job.log}")
        elif job.status == "not run":
            lines.append(f"NOT RUN {job.name} (the preprocessing failed)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    study = load_study()
    parser = argparse.ArgumentParser(prog="python -m gaitlib.batch", description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="quick", help="params/profiles/<name>.yaml (default: quick)")
    parser.add_argument("--data-path", default="", help="InclineExperiment.mat; empty: the synthetic stand-in")
    parser.add_argument("--output-dir", default="outputs", type=Path)
    parser.add_argument("--cases", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--models", nargs="+", default=list(study.model_names),
                        help="models to train (default: all seven); the DNN also runs the mae/mse ablation")
    parser.add_argument("--jobs", type=int, default=1, help="papermill processes at once")
    parser.add_argument("--seed", type=int, default=study.seed)
    parser.add_argument("--force", action="store_true", help="rerun jobs even if their outputs are complete")
    parser.add_argument("--kernel", default=os.environ.get("GAITLIB_KERNEL", "gaitlib"))
    args = parser.parse_args(argv)
    models = [m for part in args.models for m in part.split(",") if m]
    jobs = plan(args.output_dir.resolve(), args.profile, args.data_path, args.cases, models, args.seed)
    Runner(args.output_dir.resolve(), args.kernel, args.jobs, args.force).run(jobs)
    shutil.rmtree(args.output_dir.resolve() / ".batch" / "running", ignore_errors=True)
    text = summary(jobs)
    print(text)
    return 1 if any(job.status in ("failed", "not run") for job in jobs) else 0


if __name__ == "__main__":
    sys.exit(main())
