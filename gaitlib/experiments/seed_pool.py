"""A pool of real training seeds: how often the study's 5-seed intervals and verdicts hold up (docs/reproducibility.md).

Trains seeds 1..20 of DNN, LSTM, GRU and BiGRU on Case 1 with the quick profile's recipe (``train_run``, the
study's own road: run folders under ``--output-dir``), records each seed's E, its failure flags and, every 10
epochs, its E on the test tasks through the model's current weights. That last curve is for analysis only: the
recipe never sees it (``gaitlib.models.training.watching``). Not part of ``make study``.

    python -m gaitlib.experiments.seed_pool                # train the pool (resumes), then --analyse
    python -m gaitlib.experiments.seed_pool --analyse      # docs/seed_pool*.csv -> figures and the docs block

The analysis (``gaitlib.experiments.seed_pool_analysis``) reads the CSVs only.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.machine import cpu_description

from .seed_pool_analysis import EPOCHS_CSV, RECORD_JSON, SEEDS_CSV
from .seed_pool_page import write_docs

MODELS = ("dnn", "lstm", "gru", "bigru")
CASE, LOSS, PROFILE = 1, "proposed", "quick"
SEEDS = 20
WATCH_EVERY = 10          # epochs between two recordings of E on the test tasks
BUDGET_MIN = 40.0         # the pool's wall-time budget on 2 cores; over it, BiGRU trains fewer seeds
DOCS = Path(__file__).resolve().parents[2] / "docs"
SEED_COLUMNS = ["model", "seed", "E", "failed", "failed_rule", "epochs", "best_epoch", "stop_reason", "best_loss",
                "wall_s", "cpu_s"]


class TestE:
    """The analysis watch: every WATCH_EVERY epochs, E on the case's test tasks from the current weights."""

    def __init__(self, output_dir: Path, case: int = CASE):
        from gaitlib.common.config import load_case
        from gaitlib.common.runs import study_for
        from gaitlib.data.preprocess import load_targets, task_inputs

        study = study_for(output_dir)
        train = {tuple(t) for t in load_case(case, study)}
        targets = load_targets(output_dir, study)
        tests = [t for t in targets.tasks if tuple(t) not in train]
        self.targets = targets.select(tests)
        self.inputs = task_inputs(tests, study)
        self.curve: list[tuple[int, float]] = []

    def __call__(self, done: int, predict) -> None:
        if done % WATCH_EVERY:
            return
        pred = np.asarray(predict(self.inputs), dtype=np.float64).reshape(self.targets.mean.shape)
        g = np.max(np.abs(self.targets.mean - pred) / self.targets.se, axis=1)  # eq. 13, (tasks, joints)
        self.curve.append((done, float(g.mean())))


def train_one(output_dir: str, model: str, seed: int, profile: str = PROFILE, case: int = CASE,
              recipe: str | None = None, kernel_initializer: str | None = None) -> dict:
    """One seed of the pool, in a worker process: its run folder, E, record and E against epochs."""
    from gaitlib.common.runs import read_params
    from gaitlib.evaluation.e_statistic import seed_errors
    from gaitlib.models.training import watching
    from gaitlib.study.training import train_run

    watch = TestE(Path(output_dir), case)
    began, cpu_began = time.perf_counter(), time.process_time()  # the worker's own CPU: its training alone
    with watching(watch):
        run = train_run(output_dir=output_dir, case=case, model=model, loss=LOSS, profile=profile, seeds=[seed],
                        overrides={"recipe": recipe, "kernel_initializer": kernel_initializer})
    wall_s, cpu_s = time.perf_counter() - began, time.process_time() - cpu_began
    trained = run.seeds[0]
    errors = trained.errors.assign(case=case, model=model, loss=LOSS, kind="model", seed=seed)
    record = read_params(trained.folder).get("convergence", {})
    return {"model": model, "seed": seed, "E": float(seed_errors(errors)["E"].iloc[0]), "record": record,
            "wall_s": wall_s, "cpu_s": cpu_s, "curve": watch.curve, "reused": trained.reused}


def seed_output(output_dir: Path, model: str, seed: int) -> Path:
    """Each seed its own output folder (a folder is one training's at a time: its lock), with the pool's data."""
    import shutil

    folder = output_dir / f"{model}-seed{seed}"
    if not (folder / "data").is_dir():
        shutil.copytree(output_dir / "data", folder / "data")
    return folder


def _environment() -> None:
    """The batch's job environment (``study.runner``): one thread everywhere, the CPU pins, the XLA cache; set
    before the workers start, so that their TensorFlow starts with it."""
    from gaitlib.common.config import load_study
    from gaitlib.common.training_env import job_environment

    os.environ.update(job_environment(dict(os.environ), load_study().training_threads))


def _bigru_seeds(first: dict[str, float], seeds: int, jobs: int, budget_min: float) -> int:
    """How many BiGRU seeds fit the budget, from one measured seed per model (at least 5, at most ``seeds``)."""
    others = sum(cost for model, cost in first.items() if model != "bigru")
    left_s = budget_min * 60 * jobs - seeds * others
    return int(np.clip(left_s // max(first.get("bigru", 1.0), 1.0), 5, seeds))


def worker_pool(jobs: int) -> ProcessPoolExecutor:
    """``jobs`` fresh interpreters (spawned: TensorFlow does not survive a fork), each killed when this process dies,
    so that a killed pool leaves no training running."""
    from gaitlib.common.processes import die_with

    # Armed in each worker as it starts (after its exec: safe there), with this process's PID to check against.
    return ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"), initializer=die_with,
                               initargs=(os.getpid(),))


def train_pool(output_dir: Path, seeds: int = SEEDS, jobs: int = 2, budget_min: float = BUDGET_MIN,
               bigru_seeds: int | None = None, docs: Path = DOCS, models: tuple[str, ...] = MODELS,
               profile: str = PROFILE, case: int = CASE, recipe: str | None = None,
               kernel_initializer: str | None = None) -> pd.DataFrame:
    """Train the pool (seed 1 of every model first, to measure its cost), write docs/seed_pool*.csv."""
    from gaitlib.evaluation.failures import seed_failures, seed_loss
    from gaitlib.study.preprocessing import preprocess

    output_dir = Path(output_dir)
    if not (output_dir / "data" / "targets.csv").is_file():
        preprocess(output_dir=output_dir)
    _environment()
    began = time.perf_counter()
    results: list[dict] = []
    with worker_pool(jobs) as pool:
        def run(tasks: list[tuple[str, int]]) -> None:
            futures = [pool.submit(train_one, str(seed_output(output_dir, model, seed)), model, seed, profile, case,
                                   recipe, kernel_initializer)
                       for model, seed in tasks]
            for future in as_completed(futures):
                done = future.result()
                results.append(done)
                print(f"seed pool: {done['model']} seed {done['seed']}: E {done['E']:.3f}, "
                      f"{done['wall_s']:.0f} s ({len(results)} done)", flush=True)

        run([(model, 1) for model in models])
        first = {r["model"]: r["wall_s"] for r in results}
        n_bigru = bigru_seeds or _bigru_seeds(first, seeds, jobs, budget_min)
        planned = {model: (n_bigru if model == "bigru" else seeds) for model in models}
        expected_min = sum(first[m] * (planned[m] - 1) for m in models) / jobs / 60
        print(f"seed pool: one seed costs {', '.join(f'{m} {s:.0f} s' for m, s in first.items())}; "
              f"seeds {planned}, about {expected_min:.0f} min more with {jobs} jobs", flush=True)
        # The longest first, so that the last minutes are not one BiGRU alone.
        later = sorted(((m, s) for m in models for s in range(2, planned[m] + 1)), key=lambda t: -first[t[0]])
        run(later)
    wall_min = (time.perf_counter() - began) / 60
    rows, curves = [], []
    for model in models:
        mine = sorted((r for r in results if r["model"] == model), key=lambda r: r["seed"])
        judged = seed_failures({r["seed"]: seed_loss(r["record"], LOSS) for r in mine})
        for r in mine:
            record = r["record"]
            rows.append({"model": model, "seed": r["seed"], "E": r["E"], "failed": judged[r["seed"]].failed,
                         "failed_rule": judged[r["seed"]].rules, "epochs": record.get("epochs_run"),
                         "best_epoch": record.get("best_epoch"),
                         "stop_reason": record.get("stop_reason"), "best_loss": record.get("best_loss"),
                         "wall_s": round(r["wall_s"], 1), "cpu_s": round(r["cpu_s"], 1)})
            curves += [{"model": model, "seed": r["seed"], "epoch": epoch, "E": E} for epoch, E in r["curve"]]
    table = pd.DataFrame(rows, columns=SEED_COLUMNS)
    docs.mkdir(parents=True, exist_ok=True)
    table.to_csv(docs / SEEDS_CSV, index=False, float_format="%.6g")
    pd.DataFrame(curves, columns=["model", "seed", "epoch", "E"]).to_csv(docs / EPOCHS_CSV, index=False,
                                                                         float_format="%.6g")
    import platform

    (docs / RECORD_JSON).write_text(json.dumps({
        "wall_min": round(wall_min, 1), "jobs": jobs, "seeds": planned, "first_seed_s": first,
        "reused_seeds": sum(bool(r["reused"]) for r in results), "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(), "profile": profile, "case": case, "recipe": recipe or "the profile's",
        "kernel_initializer": kernel_initializer or "the profile's",
        "cpu": cpu_description(), "watch_every": WATCH_EVERY}, indent=1))
    print(f"seed pool: {len(table)} seeds in {wall_min:.1f} min -> {docs / SEEDS_CSV}", flush=True)
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default="outputs/seed_pool", help="where the pool's run folders go")
    parser.add_argument("--seeds", type=int, default=SEEDS)
    parser.add_argument("--bigru-seeds", type=int, default=None, help="BiGRU's seeds (default: what fits the budget)")
    parser.add_argument("--budget-min", type=float, default=BUDGET_MIN)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--models", default=",".join(MODELS), help="comma-separated (default: the four)")
    parser.add_argument("--profile", default=PROFILE, help="the recipe's profile (quick; smoke for a trial)")
    parser.add_argument("--case", type=int, default=CASE, help="the case trained and scored (default: 1)")
    parser.add_argument("--recipe", default=None, help="a recipe instead of the profile's (e.g. budget)")
    parser.add_argument("--kernel-initializer", default=None,
                        help="the input kernels' initialiser instead of the profile's (e.g. he_uniform)")
    parser.add_argument("--docs", default=str(DOCS), help="where the CSVs, figures and page are")
    parser.add_argument("--analyse", action="store_true", help="only analyse the CSVs")
    parser.add_argument("--train-only", action="store_true", help="train, write the CSVs, analyse nothing")
    args = parser.parse_args(argv)
    docs = Path(args.docs)
    if not args.analyse:
        train_pool(Path(args.output_dir), args.seeds, args.jobs, args.budget_min, args.bigru_seeds, docs,
                   tuple(args.models.split(",")), args.profile, args.case, args.recipe, args.kernel_initializer)
    if not args.train_only:
        write_docs(docs)


if __name__ == "__main__":
    main()
