"""How the training recipe's thresholds were chosen (docs/convergence.md), rerunnable.

    python -m gaitlib.experiments.recipe_choice --output-dir outputs/recipe_choice [--candidates paper study]
    python -m gaitlib.experiments.recipe_choice --budget [--candidates 'budget-*-lr0.01-b64' converge-lr0.01-b64]
        [--runs lstm-case2 pool-failed] [--jobs 1]

Each candidate (a recipe, a learning rate, a batch size) trains the hardest runs of the quick study
(LSTM and BiGRU with the proposed loss, DNN with MAE; Case 2 and Case 1; seeds 1-5) on the case's
training tasks less two held back (``tuning.validation_split``, the search's own split), and reports
per seed: epochs run, why training stopped, the final training loss, the RMSE on the training tasks and
on the held-back ones, and the wall time. No test task is seen. One row per training in
``recipe_choice.csv``, appended as it goes; a candidate x run x seed already there is not rerun.

``--budget``: the budget recipe's choice (``budget_candidates``: linear or cosine decay, budgets of 40-120 epochs,
peak rates 0.01 and 0.003, batch 64 or 128, Adam's epsilon; and the converge recipe as the reference) on the hard
runs (``HARD_RUNS``: the LSTM on Case 2, the seed pool's failed seeds, DNN 8 and 14 and GRU 19 on Case 1, and the
BiGRU on Case 2 for the bidirectional family, all with the proposed loss), on the same split. One row per training
in docs/recipe_choice_budget.csv (its columns differ from the old table's: CPU seconds, the kept loss and the
references the failed-seed rule judges it by), appended as it goes and resumed; then the figure
docs/images/recipe_choice_budget.png and the table in docs/convergence.md (between the ``BUDGET_BEGIN`` and
``BUDGET_END`` markers). The kernel initialiser is a candidate too (``-he``: every layer's input kernel drawn again
from ``he_uniform`` after ``models.build_model`` has built the model with Keras' default ``glorot_uniform``; the
recurrent kernels stay orthogonal and the biases zero), for the seeds that fail.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import platform
import time
from dataclasses import dataclass, replace
from datetime import date
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import load_case, load_study
from gaitlib.common.runs import resolve_path, study_for

RUNS = (("lstm", "proposed"), ("dnn", "mae"), ("bigru", "proposed"))
CASES = (2, 1)
SEEDS = (1, 2, 3, 4, 5)
CAP = 300


def candidates(study) -> dict[str, tuple]:
    """name -> (recipe, learning rate, batch size): the old quick profile, and the recipe with variations."""
    from gaitlib.models.recipe import PAPER, load_recipe

    chosen = load_recipe("converge", study.recipe)
    bare = replace(chosen, warmup_epochs=0, hold_epochs=0)
    return {
        "paper": (PAPER, 0.003, 32),                   # the quick profile before the recipe: 300 fixed epochs
        "no-warmup-lr0.003": (bare, 0.003, 32),
        "no-warmup-lr0.01": (bare, 0.01, 32),
        "warmup-lr0.003": (chosen, 0.003, 32),
        "warmup-lr0.01-batch32": (chosen, 0.01, 32),
        "study": (chosen, 0.01, 64),                   # params/study.yaml's recipe with the quick profile
    }


# ---------------------------------------------------------------- the budget recipe's choice

DOCS = Path(__file__).resolve().parents[2] / "docs"
BUDGET_TABLE = DOCS / "recipe_choice_budget.csv"
BUDGET_FIGURE = DOCS / "images" / "recipe_choice_budget.png"
BUDGET_PAGE = DOCS / "convergence.md"
BUDGET_BEGIN, BUDGET_END = "<!-- recipe-choice-budget:begin -->", "<!-- recipe-choice-budget:end -->"
BUDGETS = (40, 60, 80, 120)
SHAPES = ("linear", "cosine")
PEAKS = (0.01, 0.003)
BATCHES = (64, 128)
EPSILONS = (1e-7, 1e-8)  # Keras' default, and a lower one
INITIALIZERS = ("glorot_uniform", "he_uniform")  # Keras' default (models.build_model's), and a candidate: ``-he``
LABELS = {"dnn": "DNN", "lstm": "LSTM", "gru": "GRU", "bilstm": "BiLSTM", "bigru": "BiGRU"}
LOSS = "proposed"        # the seed pool's loss (gaitlib.experiments.seed_pool)
# The hard runs, hardest first: (case, model, seeds), on the case's training tasks less 2 held back.
HARD_RUNS = {"lstm-case2": (2, "lstm", (1, 2, 3)),
             "pool-failed": ((1, "dnn", (8, 14)), (1, "gru", (19,))),
             "bigru-case2": (2, "bigru", (1, 2, 3))}  # the bidirectional family's
BUDGET_COLUMNS = ["candidate", "recipe", "schedule", "budget", "learning_rate", "batch_size", "epsilon",
                  "initializer", "case",
                  "model", "loss", "seed", "epochs_run", "stop_reason", "final_loss", "best_loss", "no_skill_loss",
                  "noise_floor", "train_rmse_deg", "validation_rmse_deg", "cpu_s", "wall_s"]


@dataclass(frozen=True)
class Candidate:
    recipe: object          # gaitlib.models.recipe.Recipe
    learning_rate: float
    batch_size: int
    schedule: str           # "converge" for the reference
    budget: int | None      # None: the converge recipe (epochs: CAP as its cap)
    initializer: str = INITIALIZERS[0]  # the input kernels' initialiser (``with_initializer``)


def budget_candidates(study) -> dict[str, Candidate]:
    """name -> candidate: the budget recipe (study.yaml's ``recipe.budget``, its warm-up, floor and clipping) at every
    shape x budget (the same for every family) x peak rate x batch x epsilon, and the converge recipe at each peak
    rate and batch as the reference; each also with ``he_uniform`` kernels (its name ending ``-he``)."""
    from gaitlib.models.recipe import FAMILIES, load_recipe

    base = load_recipe("budget", study.recipe)
    converge = load_recipe("converge", study.recipe)
    found = {}
    for rate in PEAKS:
        for batch in BATCHES:
            found[f"converge-lr{rate:g}-b{batch}"] = Candidate(converge, rate, batch, "converge", None)
            for shape in SHAPES:
                for budget in BUDGETS:
                    for epsilon in EPSILONS:
                        recipe = replace(base, schedule=shape, epsilon=epsilon,
                                         budgets={family: budget for family in FAMILIES})
                        name = (f"budget-{shape}-{budget}-lr{rate:g}-b{batch}"
                                f"{'' if epsilon == EPSILONS[0] else f'-eps{epsilon:g}'}")
                        found[name] = Candidate(recipe, rate, batch, shape, budget)
    return {**found, **{f"{name}-he": replace(candidate, initializer=INITIALIZERS[1])
                        for name, candidate in found.items()}}


def with_initializer(model, initializer: str, seed: int):
    """``model`` with every input kernel (a Dense layer's, an LSTM's or GRU's ``kernel``, both directions of a
    Bidirectional) drawn again from ``initializer``, seeded by ``seed``; the recurrent kernels and biases as built."""
    import keras

    if initializer == INITIALIZERS[0]:
        return model  # what build_model built
    kernels = [weight for weight in model.weights if weight.path.split("/")[-1] == "kernel"]
    for k, kernel in enumerate(kernels):
        kernel.assign(keras.initializers.get({"class_name": initializer, "config": {"seed": seed * 1000 + k}})(
            kernel.shape, dtype=kernel.dtype))
    return model


def pick(patterns: list[str], known: dict[str, Candidate]) -> list[str]:
    """The candidates named, or matched by shell patterns (``budget-*-lr0.01-b64``), in the order given."""
    chosen: list[str] = []
    for pattern in patterns:
        hits = [name for name in known if fnmatch.fnmatchcase(name, pattern)]
        if not hits:
            raise SystemExit(f"--candidates: {pattern!r} names no candidate; known: {', '.join(known)}")
        chosen += [name for name in hits if name not in chosen]
    return chosen


def hard_runs(names: list[str]) -> list[tuple[int, str, int]]:
    """(case, model, seed) of the named ``HARD_RUNS`` (or ``case:model:seed,seed``), in the order given."""
    found = []
    for name in names:
        if name in HARD_RUNS:
            spec = HARD_RUNS[name]
            groups = (spec,) if isinstance(spec[0], int) else spec
        else:
            try:
                case, model, seeds = name.split(":")
                groups = ((int(case), model, tuple(int(s) for s in seeds.split(","))),)
            except ValueError:
                raise SystemExit(f"--runs: {name!r}: expected one of {', '.join(HARD_RUNS)} or case:model:seeds "
                                 "(2:lstm:1,2,3)") from None
        found += [(case, model, seed) for case, model, seeds in groups for seed in seeds]
    return found


def train_budget_one(output_dir: str, name: str, case: int, model: str, seed: int) -> dict:
    """One training of a budget-choice candidate on the case's training tasks less 2 held back (the search's split):
    its table row. CPU seconds are the process's (``time.process_time``) over the fit alone."""
    from gaitlib.common.config import load_case
    from gaitlib.data.preprocess import load_targets, training_arrays
    from gaitlib.models import build_model
    from gaitlib.models.losses import no_skill_loss, noise_floor, pack_targets
    from gaitlib.models.training import configure_threads, fit, set_seed
    from gaitlib.models.tuning import validation_split

    study = load_study()
    configure_threads(study.training_threads)
    study = study_for(Path(output_dir), study)
    targets = load_targets(Path(output_dir), study)
    candidate = budget_candidates(study)[name]
    fitted, held = validation_split(load_case(case, study), 2, seed)
    x, y, se = training_arrays(targets, fitted, study)
    x_val, y_val, _ = training_arrays(targets, held, study)
    set_seed(seed)
    keras_model = with_initializer(build_model(model, study.hidden), candidate.initializer, seed)
    wall, cpu = time.perf_counter(), time.process_time()
    history = fit(keras_model, x, pack_targets(y, se), loss=LOSS, learning_rate=candidate.learning_rate,
                  batch_size=candidate.batch_size, epochs=CAP, verbose=False, seed=seed, recipe=candidate.recipe)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    ending = history.attrs["convergence"]
    return {"candidate": name, "recipe": candidate.recipe.name, "schedule": candidate.schedule,
            "budget": candidate.budget, "learning_rate": candidate.learning_rate, "batch_size": candidate.batch_size,
            "epsilon": getattr(candidate.recipe, "epsilon", None) if candidate.budget else None,
            "initializer": candidate.initializer, "case": case, "model": model, "loss": LOSS, "seed": seed,
            "epochs_run": ending["epochs_run"],
            "stop_reason": ending["stop_reason"], "final_loss": ending["final_loss"],
            "best_loss": ending["best_loss"], "no_skill_loss": no_skill_loss(y, se, LOSS, study.n_phase),
            "noise_floor": noise_floor(se, LOSS), "train_rmse_deg": _rmse(keras_model, x, y),
            "validation_rmse_deg": _rmse(keras_model, x_val, y_val), "cpu_s": round(cpu, 2),
            "wall_s": round(wall, 2)}


def run_budget(output_dir: Path, names: list[str], runs: list[tuple[int, str, int]], jobs: int = 1,
               table: Path = BUDGET_TABLE) -> pd.DataFrame:
    """Train every candidate x run not yet in ``table`` (hard runs first, then the next candidate), appending rows."""
    from gaitlib.common.training_env import job_environment
    from gaitlib.study.preprocessing import preprocess

    os.environ.update(job_environment(dict(os.environ), load_study().training_threads))
    if not (output_dir / "data" / "targets.csv").is_file():
        preprocess("", output_dir)
    done = pd.read_csv(table) if table.is_file() else pd.DataFrame(columns=BUDGET_COLUMNS)
    if table.is_file() and "initializer" not in done.columns:  # rows from before the initialiser was a candidate
        done.insert(BUDGET_COLUMNS.index("initializer"), "initializer", INITIALIZERS[0])
        done.to_csv(table, index=False)
    known = set(zip(done["candidate"], done["case"], done["model"], done["seed"]))
    todo = [(name, case, model, seed) for case, model, seed in runs for name in names
            if (name, case, model, seed) not in known]
    todo.sort(key=lambda item: runs.index(item[1:]))  # hardest run first, every candidate on it

    def write(row: dict) -> None:
        table.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame([row], columns=BUDGET_COLUMNS).to_csv(table, mode="a", header=not table.is_file(), index=False)
        print(f"{row['candidate']} case {row['case']} {row['model']} seed {row['seed']}: "
              f"{row['epochs_run']} epochs ({row['stop_reason']}), loss {row['best_loss']:.4g}, held-back RMSE "
              f"{row['validation_rmse_deg']:.3f} deg, {row['cpu_s']:.0f} CPU s, {row['wall_s']:.0f} s", flush=True)

    if jobs <= 1:
        for item in todo:
            write(train_budget_one(str(output_dir), *item))
    else:
        from concurrent.futures import as_completed

        from .seed_pool import worker_pool

        with worker_pool(jobs) as pool:
            for future in as_completed([pool.submit(train_budget_one, str(output_dir), *item) for item in todo]):
                write(future.result())
    return pd.read_csv(table)


def budget_summary(frame: pd.DataFrame) -> pd.DataFrame:
    """Per candidate and run (case, model): seeds, their kept losses, failed seeds (docs/study.md 16's rule, the
    siblings being the run's other seeds in the table: rule (c) only where there are at least two of them), those
    above the noise floor, held-back and training RMSE, final loss, epochs, and CPU and wall seconds per seed."""
    from gaitlib.evaluation.failures import SeedLoss, seed_failures

    rows = []
    for (name, case, model), group in frame.groupby(["candidate", "case", "model"], sort=False):
        siblings = len(group) >= 3
        losses = {row.seed: SeedLoss(float(row.best_loss), float(row.no_skill_loss),
                                     float(row.noise_floor) if siblings else float("nan"),
                                     row.stop_reason == "non-finite loss" or not np.isfinite(float(row.final_loss)))
                  for row in group.itertuples()}
        judged = seed_failures(losses)
        failed = [f"{seed} ({failure.rules})" for seed, failure in judged.items() if failure.failed]
        first = group.iloc[0]
        rows.append({"candidate": name, "recipe": first["recipe"], "schedule": first["schedule"],
                     "budget": first["budget"], "learning_rate": first["learning_rate"],
                     "batch_size": first["batch_size"], "case": case, "model": model,
                     "seeds": ",".join(str(int(s)) for s in group["seed"]),
                     "kept_losses": ", ".join(f"{float(v):.3g}" for v in group["best_loss"]),
                     "failed": "; ".join(failed) or "none",
                     "above_floor": int((group["best_loss"] > group["noise_floor"]).sum()),
                     "validation_rmse_median": group["validation_rmse_deg"].median(),
                     "validation_rmse_worst": group["validation_rmse_deg"].max(),
                     "train_rmse_median": group["train_rmse_deg"].median(),
                     "final_loss_median": group["final_loss"].median(),
                     "epochs": _span(group["epochs_run"]), "cpu_s_per_seed": group["cpu_s"].mean(),
                     "wall_s_per_seed": group["wall_s"].mean()})
    return pd.DataFrame(rows)


def _span(values: pd.Series) -> str:
    low, high = int(values.min()), int(values.max())
    return str(low) if low == high else f"{low}-{high}"


def machine() -> str:
    """The machine the choice was measured on, in words."""
    model = ""
    try:
        model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), "")
    except OSError:
        pass
    return f"{model or platform.processor() or platform.machine()}, {os.cpu_count()} cores, {platform.system()}"


def budget_markdown(summary: pd.DataFrame, measured: str) -> str:
    """The docs block: one table per run, the candidates by held-back RMSE, the converge reference marked."""
    lines = [f"\nMeasured {measured} (`--jobs 1`, one training thread, beside other jobs; CPU s: the process's CPU "
             "time over the fit, its compilation included). Written by `python -m gaitlib.experiments.recipe_choice "
             "--budget`; rows in `docs/recipe_choice_budget.csv`."]
    for (case, model), group in summary.groupby(["case", "model"], sort=False):
        lines += [f"\n**{LABELS.get(model, model)}, Case {case}** (proposed loss; seeds {group['seeds'].iloc[0]}; "
                  "held-back tasks of the search's split):\n",
                  "| candidate | held-back RMSE median (worst), deg | train RMSE median | kept loss per seed | "
                  "failed | above floor | epochs | CPU s / seed | wall s / seed |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for row in group.sort_values("validation_rmse_median").itertuples():
            reference = row.recipe == "converge" and not row.candidate.endswith("-he")  # today's recipe as it is
            name = f"**{row.candidate}** (reference)" if reference else row.candidate
            lines.append(f"| {name} | {row.validation_rmse_median:.3f} ({row.validation_rmse_worst:.3f}) | "
                         f"{row.train_rmse_median:.3f} | {row.kept_losses} | {row.failed} | "
                         f"{row.above_floor} | {row.epochs} | {row.cpu_s_per_seed:.1f} | {row.wall_s_per_seed:.1f} |")
    return "\n".join(lines) + "\n\n"


def budget_figure(frame: pd.DataFrame, path: Path = BUDGET_FIGURE) -> Path:
    """Held-back RMSE against the budget, one panel per run, a line per candidate family (shape, rate, batch,
    epsilon: the median over seeds, each seed a dot; one colour per family in every panel), the converge recipe's
    median level marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    frame = frame.copy()
    frame["family"] = frame["candidate"].str.replace(r"-\d+-", "-", regex=True).str.removeprefix("budget-")
    families = list(dict.fromkeys(frame.loc[frame["recipe"] == "budget", "family"]))
    colours = {family: plt.get_cmap("tab10")(k % 10) for k, family in enumerate(families)}
    runs = list(dict.fromkeys(zip(frame["case"], frame["model"])))
    columns = min(2, len(runs))
    rows = -(-len(runs) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6.2 * columns, 4.3 * rows), squeeze=False)
    for ax, (case, model) in zip(axes.ravel(), runs):
        mine = frame[(frame["case"] == case) & (frame["model"] == model)]
        for family, group in mine[mine["recipe"] == "budget"].groupby("family", sort=False):
            median = group.groupby("budget")["validation_rmse_deg"].median()
            ax.plot(median.index, median.to_numpy(), marker="o", color=colours[family], label=family)
            ax.scatter(group["budget"], group["validation_rmse_deg"], s=10, color=colours[family], alpha=0.45)
        for k, (name, group) in enumerate(mine[mine["recipe"] == "converge"].groupby("candidate", sort=False)):
            ax.axhline(group["validation_rmse_deg"].median(), color="black", ls=("--", ":", "-.")[k % 3], lw=1,
                       label=f"{name}: median (epochs {int(group['epochs_run'].min())}-"
                             f"{int(group['epochs_run'].max())})")
        ax.set_xticks(BUDGETS)
        ax.set_xlim(BUDGETS[0] - 8, BUDGETS[-1] + 8)
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("budget (epochs)")
        ax.set_ylabel("held-back RMSE (deg)")
        seeds = ",".join(str(int(seed)) for seed in sorted(set(mine["seed"])))
        ax.set_title(f"{LABELS.get(model, model)}, Case {case}, seeds {seeds} (line: median; dots: seeds)",
                     fontsize=10)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(runs):]:
        ax.set_visible(False)
    fig.suptitle("The budget recipe on the held-back training tasks (the search's split), proposed loss")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_budget_docs(frame: pd.DataFrame, page: Path = BUDGET_PAGE, figure: Path = BUDGET_FIGURE) -> str:
    """The figure and the page's measured block; returns the block."""
    from gaitlib.common.doc_blocks import write_between

    budget_figure(frame, figure)
    block = budget_markdown(budget_summary(frame), f"{date.today().isoformat()} on {machine()}")
    write_between(page, BUDGET_BEGIN, BUDGET_END, block)
    return block


def _rmse(model, inputs: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean((model.predict(inputs, verbose=0) - truth) ** 2)))


def run(output_dir: Path, names: list[str]) -> pd.DataFrame:
    from gaitlib.data.preprocess import load_targets, training_arrays
    from gaitlib.models import build_model
    from gaitlib.models.losses import pack_targets
    from gaitlib.models.training import configure_threads, fit, set_seed
    from gaitlib.models.tuning import validation_split
    from gaitlib.study.preprocessing import preprocess

    study = load_study()
    configure_threads(study.training_threads)
    if not (output_dir / "data" / "targets.csv").is_file():
        preprocess("", output_dir)
    study = study_for(output_dir, study)  # the folder's data and its grid
    targets = load_targets(output_dir, study)
    table = output_dir / "recipe_choice.csv"
    done = pd.read_csv(table) if table.is_file() else pd.DataFrame(columns=["candidate", "case", "model", "loss",
                                                                            "seed"])
    known = set(zip(done["candidate"], done["case"], done["model"], done["loss"], done["seed"]))
    options = candidates(study)
    unknown = [n for n in names if n not in options]
    if unknown:
        raise SystemExit(f"--candidates: unknown {unknown}; known: {', '.join(options)}")
    for name in names:
        recipe, learning_rate, batch_size = options[name]
        for case in CASES:
            for model, loss in RUNS:
                for seed in SEEDS:
                    if (name, case, model, loss, seed) in known:
                        continue
                    fitted, held = validation_split(load_case(case, study), 2, seed)
                    x, y, se = training_arrays(targets, fitted, study)
                    x_val, y_val, _ = training_arrays(targets, held, study)
                    set_seed(seed)
                    keras_model = build_model(model, study.hidden)
                    start = time.perf_counter()
                    history = fit(keras_model, x, pack_targets(y, se), loss=loss, learning_rate=learning_rate,
                                  batch_size=batch_size, epochs=CAP, verbose=False, seed=seed, recipe=recipe)
                    ending = history.attrs["convergence"]

                    row = {"candidate": name, "case": case, "model": model, "loss": loss, "seed": seed,
                           "learning_rate": learning_rate, "batch_size": batch_size,
                           "epochs_run": ending["epochs_run"], "stop_reason": ending["stop_reason"],
                           "final_loss": ending["final_loss"], "train_rmse_deg": _rmse(keras_model, x, y),
                           "validation_rmse_deg": _rmse(keras_model, x_val, y_val),
                           "wall_s": time.perf_counter() - start}
                    pd.DataFrame([row]).to_csv(table, mode="a", header=not table.is_file(), index=False)
                    print(row, flush=True)
    return pd.read_csv(table)


def summary(frame: pd.DataFrame) -> pd.DataFrame:
    """Per candidate and run: the worst seed's training RMSE, the median one, epochs and time."""
    grouped = frame.groupby(["candidate", "case", "model", "loss"], sort=False)
    return grouped.agg(seeds=("seed", "count"), train_rmse_median=("train_rmse_deg", "median"),
                       train_rmse_worst=("train_rmse_deg", "max"),
                       validation_rmse_median=("validation_rmse_deg", "median"),
                       validation_rmse_worst=("validation_rmse_deg", "max"),
                       epochs_median=("epochs_run", "median"), wall_s_total=("wall_s", "sum")).reset_index()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default="outputs/recipe_choice")
    parser.add_argument("--candidates", nargs="+", default=None,
                        help="names (or, with --budget, shell patterns); default: paper study, or with --budget "
                             "every shape and budget at rate 0.01 and batch 64, and the converge reference")
    parser.add_argument("--budget", action="store_true", help="the budget recipe's choice (docs/convergence.md)")
    parser.add_argument("--runs", nargs="+", default=["lstm-case2"],
                        help=f"with --budget: {', '.join(HARD_RUNS)} or case:model:seeds")
    parser.add_argument("--jobs", type=int, default=1, help="with --budget: trainings at once")
    parser.add_argument("--table", default=str(BUDGET_TABLE), help="with --budget: the rows' CSV")
    parser.add_argument("--no-docs", action="store_true", help="with --budget: leave the figure and page as they are")
    args = parser.parse_args(argv)
    if not args.budget:
        frame = run(resolve_path(args.output_dir), args.candidates or ["paper", "study"])
        print(summary(frame).round(3).to_markdown(index=False))
        return 0
    known = budget_candidates(load_study())
    names = pick(args.candidates or ["budget-*-lr0.01-b64", "converge-lr0.01-b64"], known)
    frame = run_budget(resolve_path(args.output_dir), names, hard_runs(args.runs), args.jobs, Path(args.table))
    print(budget_summary(frame).round(3).to_markdown(index=False))
    if not args.no_docs:
        write_budget_docs(frame)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
