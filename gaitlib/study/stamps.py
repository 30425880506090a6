"""What each job's result depends on, and the record of its last success: whether the batch may skip it.

A job's stamp is its notebook, parameters, the params files, the ``gaitlib`` source its notebook imports, its
inputs' content (the data file's for preprocessing) and the environment; its record (``.batch/<job>.json``) holds
the stamp it ran with and its outputs' digests as it left them. A job is skipped only when both still match, so a
code fix, a replaced data file or a hand-edited output reruns what depends on it, and the reason says which.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from gaitlib.common.config import Study, load_profile
from gaitlib.common.provenance import data_identity, environment_digest, files_digest, notebook_modules, source_digest
from gaitlib.common.runs import REPO, write_json

from .job_plan import Job

NOTEBOOKS = REPO / "notebooks"
LOCATIONS = ("output_dir", "data_path")  # where, not what: the data file's content is its own stamp entry
# params/estimation.yaml: the estimation part's settings and the stand-in's walks (written by preprocessing); only
# these notebooks read it, so editing it reruns no other job
ESTIMATION_NOTEBOOKS = ("01_preprocess.ipynb", "08_estimation.ipynb")


class Stamps:
    """The stamps and success records of the jobs writing into ``output_dir``; ``force`` reruns every job."""

    def __init__(self, output_dir: Path, study: Study, force: bool = False):
        self.output_dir, self.study, self.force = Path(output_dir), study, force
        self.state = self.output_dir / ".batch"
        self.data_cache = self.state / "data_hashes.json"
        # The same for every job of this batch: read once, when the batch starts.
        self.params_digests: dict[str, str] = {}
        self.environment = environment_digest()

    def params_digest(self, profile: str | None) -> str:
        """The params a job reads: study.yaml, the cases, baselines.yaml, and its profile's settings as resolved,
        without the parallelism ones (other profiles, and how a run is spread, never rerun it)."""
        key = profile or ""
        if key not in self.params_digests:
            folder = self.study.params_dir
            read = [folder / "study.yaml", folder / "baselines.yaml", *sorted(folder.glob("cases/*.yaml"))]
            files = files_digest(read, root=folder)
            settings = load_profile(profile, self.study).record if profile else {}
            self.params_digests[key] = json.dumps({"files": files, "profile": settings}, sort_keys=True, default=str)
        return self.params_digests[key]

    def stamp(self, job: Job) -> dict:
        """What the job's result depends on, part by part, so a rerun can say what changed. Paths are hashed
        relative to the repository or the output folder, so moving either reruns nothing."""
        notebook = NOTEBOOKS / job.notebook
        stamp = {"notebook": files_digest([notebook], root=REPO),
                "parameters": json.dumps({k: v for k, v in job.parameters.items() if k not in LOCATIONS},
                                         sort_keys=True, default=str),
                "params files": self.params_digest(job.parameters.get("profile")),
                "gaitlib source": source_digest(notebook_modules(notebook)),
                "inputs": files_digest(list(job.inputs), root=self.output_dir),
                "data file": (data_identity(job.data_file, self.data_cache)["sha256"]
                              if job.data_file and Path(job.data_file).is_file() else job.data_file),
                "environment": self.environment}
        if job.notebook in ESTIMATION_NOTEBOOKS:
            stamp["estimation params"] = self.estimation_digest()
        return stamp

    def estimation_digest(self) -> str:
        """params/estimation.yaml's digest (``ESTIMATION_NOTEBOOKS``)."""
        from gaitlib.evaluation.estimation import PARAMS_FILE

        folder = self.study.params_dir
        return json.dumps(files_digest([folder / PARAMS_FILE], root=folder), sort_keys=True, default=str)

    def record_file(self, job: Job) -> Path:
        """Where the job's last success is recorded."""
        return self.state / f"{job.slug}.json"

    def why(self, job: Job) -> str:
        """'' when the job can be skipped, else what changed since its last success."""
        job.stamp = self.stamp(job)
        if self.force:
            return "--force"
        if not all(p.is_file() for p in job.outputs) or not job.executed.is_file():
            return "outputs missing"
        try:
            state = json.loads(self.record_file(job).read_text())
        except (OSError, ValueError):
            return "no record of a finished run"
        changed = [k for k, v in job.stamp.items() if state.get("stamp", {}).get(k) != v]
        reasons = [", ".join(changed) + " changed"] if changed else []
        if state.get("outputs") != files_digest(job.outputs, root=self.output_dir):  # named, whatever else changed
            edited = [name for name, sha in state.get("files", {}).items()
                      if files_digest([self.output_dir / name], root=self.output_dir) != sha]
            reasons.append("outputs changed since the job finished" + (f": {', '.join(edited)}" if edited else ""))
        return "; ".join(reasons)

    def record(self, job: Job) -> None:
        """Remember a success: the stamp the job ran with and its outputs' digest as it left them."""
        state = {"stamp": job.stamp or self.stamp(job), "outputs": files_digest(job.outputs, root=self.output_dir),
                 # each output's own digest, so that a rerun names the files that changed
                 "files": {p.relative_to(self.output_dir).as_posix(): files_digest([p], root=self.output_dir)
                           for p in job.outputs if p.is_relative_to(self.output_dir)},
                 "finished": time.strftime("%Y-%m-%d %H:%M:%S %z"), "seconds": round(job.seconds, 1)}
        if job.cpu_seconds is not None:
            state["cpu_seconds"] = round(job.cpu_seconds, 1)
        # Atomic: a batch killed while it writes the record leaves the old one or none, never half of one.
        write_json(state, self.record_file(job))
