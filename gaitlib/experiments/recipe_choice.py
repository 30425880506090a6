"""How the training recipe's thresholds were chosen (docs/convergence.md), rerunnable.

    python -m gaitlib.experiments.recipe_choice --output-dir outputs/recipe_choice [--candidates paper study]

Each candidate (a recipe, a learning rate, a batch size) trains the hardest runs of the quick study
(LSTM and BiGRU with the proposed loss, DNN with MAE; Case 2 and Case 1; seeds 1-5) on the case's
training tasks less two held back (``tuning.validation_split``, the search's own split), and reports
per seed: epochs run, why training stopped, the final training loss, the RMSE on the training tasks and
on the held-back ones, and the wall time. No test task is seen. One row per training in
``recipe_choice.csv``, appended as it goes; a candidate x run x seed already there is not rerun.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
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
    parser.add_argument("--candidates", nargs="+", default=["paper", "study"])
    args = parser.parse_args(argv)
    frame = run(resolve_path(args.output_dir), args.candidates)
    print(summary(frame).round(3).to_markdown(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
