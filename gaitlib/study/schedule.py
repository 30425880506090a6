"""Which batch job starts when: each job's expected cost, the jobs it waits for, and the order ready jobs start in.

A job waits for the jobs that write one of its inputs (an ensemble for its members, a personalization fold for
its LOSO fold, the report for everything). Among the jobs that are ready, the longest starts first, so that
the last job to finish is a short one and the cores stay busy to the end. A job's cost is its CPU seconds in
the last batch that ran it (``.batch/<job>.json``), else an estimate from its training's FLOPs: forward
multiply-accumulates per sample x 6 (forward and backward) x training rows x expected epochs x seeds, at the
fast path's measured throughput, plus a job's start-up and one compile per trained model. The expected epochs are
the budget recipe's epochs of the model's family (``recipe.budget.epochs`` in study.yaml), the cap under the
paper's recipe, else where the converge recipe stops. The estimate only orders jobs and drives the progress bar's
ETA; no result depends on it.
The ETA from these costs is ``eta``'s.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol

from gaitlib.common import budget

TRAINING_GFLOPS = 20.0    # the fast path at the study's batch size on one core, two jobs side by side (19-21 measured)
JOB_START_S = 15.0        # a papermill job before it computes: kernel start, TensorFlow import
COMPILE_S = 5.0           # the first epoch of a new trainer: XLA compiles it
WRITE_S = 1.0             # a seed's predictions, surface, controller and files
CONVERGED_EPOCHS = 170    # where the converge recipe stops on the quick profile (median of 120 seeds: 164)
# estimation: a LOSO fold's job (9 models, one subject), 130-173 s measured on 2026-12-25 (docs/estimation.md,
# "Status"); a main run's job, every seed on every subject, is many times that (not yet measured to its end).
SMALL_JOB_S = {"preprocess": 20.0, "baselines": 40.0, "personal": 30.0, "report": 60.0, "ensemble": 25.0,
               "estimation": 150.0}


class CostedJob(Protocol):
    name: str
    inputs: list[Path]
    outputs: list[Path]
    cost: float
    estimate: float


def forward_macs(model: str, hidden: Iterable[int], ensembles: dict[str, tuple[str, ...]], n_inputs: int = 3,
                 n_outputs: int = 3) -> int:
    """Multiply-accumulates per sample of one forward pass as the fast path computes it (one time step from a
    zero state: no recurrent matmul, an LSTM's forget gate unused; ``fast_plan.Plan.forward_macs``), without
    building the model (the batch never imports TensorFlow); an ensemble's is the sum of its members'."""
    if model in ensembles:
        return sum(forward_macs(m, hidden, ensembles, n_inputs, n_outputs) for m in ensembles[model])
    directions = 2 if model.startswith("bi") else 1
    gates = 1 if model == "dnn" else 3
    macs, width = 0, n_inputs
    for units in hidden:
        macs += directions * width * gates * units
        width = directions * units
    return macs + width * n_outputs


def budget_epochs(study, model: str) -> int:
    """The budget recipe's epochs of a single model: its family's in study.yaml's ``recipe.budget``;
    ParamsError naming the key when that block is not a budget's."""
    from gaitlib.common.config import ParamsError

    try:
        return budget.budget_epochs((study.recipe or {}).get("budget"), model, str(study.params_dir / "study.yaml"))
    except ValueError as error:
        raise ParamsError(str(error)) from None


def expected_epochs(settings: dict[str, Any], study=None, model: str = "") -> int:
    """Epochs a training of ``model`` (a single one) is expected to run: under ``recipe: budget`` exactly its
    family's budget from ``study``'s recipe block, the cap for the paper's recipe, else where converge stops."""
    if settings.get("recipe") == "budget":
        return budget_epochs(study, model)
    cap = int(settings["epochs"])
    return cap if settings.get("recipe") == "paper" else min(cap, CONVERGED_EPOCHS)


def training_seconds(models: Iterable[str], study, rows: int, seeds: int, settings: dict[str, Any],
                     n_inputs: int = 3) -> float:
    """Expected CPU seconds of training ``models`` for ``seeds`` seeds on ``rows`` rows each (an ensemble: its
    members', each at its own epochs)."""
    total = 0.0
    for model in models:
        singles = study.ensembles.get(model, (model,))
        flops = sum(6.0 * forward_macs(single, study.hidden, study.ensembles, n_inputs) * rows
                    * expected_epochs(settings, study, single) for single in singles)
        total += COMPILE_S + seeds * (flops / (TRAINING_GFLOPS * 1e9) + WRITE_S)
    return total


def previous_cost(state_file: Path) -> float | None:
    """The CPU seconds (else the wall seconds) the job took when it last succeeded; None without a record."""
    try:
        record = json.loads(state_file.read_text())
    except (OSError, ValueError):
        return None
    value = record.get("cpu_seconds", record.get("seconds"))
    return float(value) if isinstance(value, (int, float)) and value > 0 else None


def dependencies(jobs: list[CostedJob]) -> dict[str, set[str]]:
    """{job: the jobs that write one of its inputs}."""
    writer = {path: job.name for job in jobs for path in job.outputs}
    return {job.name: {writer[p] for p in job.inputs if p in writer and writer[p] != job.name} for job in jobs}


def start_order(ready: list[CostedJob]) -> list[CostedJob]:
    """Ready jobs, longest expected first (ties: in plan order)."""
    return sorted(ready, key=lambda job: -job.cost)


# ---- the ETA -----------------------------------------------------------------------------------------------------
# The pace's weight, as a share of the plan's expected cost, against the jobs finished in this batch: a pace
# measured on this machine is trusted longer than one calibrated elsewhere.
