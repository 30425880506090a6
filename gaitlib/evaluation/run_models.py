"""Every model of a study's output folder, learned or baseline, by one interface: a run's controllers (one per
seed; a baseline is one deterministic fit, its seed None) and its curves at given tasks, from those controllers.

The explorer, the benchmark and the run-folder contract test read runs through ``find_run_models``; each run folder's
``predictions.csv`` is what its ``RunModel.curves`` gives (``evaluation.run_outputs`` wrote it that way)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaitlib.common.config import Study, Task
from gaitlib.common.runs import run_folder_name
from gaitlib.deploy import controller as controller_module
from gaitlib.deploy.controller import Controller

from .labels import label
from .run_outputs import predict_tasks
from .runs_found import ENCODINGS, find_runs

CONTROLLER = "controller.npz"


@dataclass(frozen=True)
class RunModel:
    """One model on one case: a learned model with its loss and phase encoding (a controller per seed), or a
    baseline (``loss`` '', one controller, seed None)."""

    case: int
    model: str
    loss: str
    encoding: str
    seeds: tuple[int | None, ...]
    controller_files: tuple[Path, ...]

    @property
    def kind(self) -> str:
        return "baseline" if not self.loss else "model"

    @property
    def name(self) -> str:
        """The run's folder name: ``dnn-proposed``, ``gru-proposed-periodic``, or the baseline's name."""
        return self.model if self.kind == "baseline" else run_folder_name(self.model, self.loss, self.encoding)

    @property
    def label(self) -> str:
        if self.kind == "baseline":
            return f"{label(self.model)} (baseline), case {self.case}"
        periodic = ", periodic phase" if self.encoding == "periodic" else ""
        return f"{label(self.model)} ({self.loss}{periodic}), case {self.case}"

    def controller(self, seed: int | None = None, **options) -> Controller:
        """One seed's controller (a baseline's only one: seed None); ``options`` go to ``controller.load``."""
        if seed is None and len(self.seeds) == 1:
            seed = self.seeds[0]
        if seed not in self.seeds:
            raise ValueError(f"{self.label}: seed {seed!r} not trained (seeds {list(self.seeds)})")
        return controller_module.load(self.controller_files[self.seeds.index(seed)], **options)

    def controllers(self, **options) -> list[Controller]:
        return [controller_module.load(path, **options) for path in self.controller_files]

    def curves(self, tasks: list[Task], study: Study) -> np.ndarray:
        """(seeds, tasks, 150, joints) degrees: each seed's controller at every phase sample of the tasks."""
        return np.stack([predict_tasks(c, tasks, study) for c in self.controllers()])


def find_run_models(output_dir: Path | str) -> list[RunModel]:
    """Every run of the output folder with a controller: the learned runs (by case, each encoding; only their
    seeds with a controller.npz, stale runs left out as the tables leave them), then the baselines."""
    found, baselines = [], []
    for encoding in ENCODINGS:
        for run in find_runs(output_dir, encoding).itertuples():
            folder = Path(run.path)
            if run.kind == "model":
                seeds = sorted((int(p.name.removeprefix("seed")), p / CONTROLLER) for p in folder.glob("seed*")
                               if p.name.removeprefix("seed").isdigit() and (p / CONTROLLER).is_file())
                if seeds:
                    found.append(RunModel(int(run.case), run.model, run.loss, encoding,
                                          tuple(s for s, _ in seeds), tuple(f for _, f in seeds)))
            elif encoding == "linear" and (folder / CONTROLLER).is_file():
                baselines.append(RunModel(int(run.case), run.model, "", "linear", (None,), (folder / CONTROLLER,)))
    return sorted(found, key=lambda r: (r.case, r.encoding != "linear")) + baselines
