"""What the notebooks run: preprocessing a data file, and training and scoring one model on one case."""

from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .config import ParamsError, Study, Task, case_number, load_case, load_profile, load_study
from .data import GaitData, load_incline_experiment
from .metrics import errors_frame, predictions_frame
from .preprocess import Targets, compute_targets, model_inputs, surface_frame, task_inputs, training_arrays
from .runs import (Staging, data_dir, load_targets, run_dir, write_csv, write_figure, write_json,
                   write_yaml)


# ---------------------------------------------------------------- preprocessing

def synthetic_path(output_dir: Path | str, seed: int) -> Path:
    return data_dir(output_dir) / f"InclineExperiment_synthetic_seed{seed}.mat"


def load_gait_data(data_path: str, output_dir: Path | str, study: Study, seed: int) -> GaitData:
    """The real file when a path is given, else the synthetic stand-in (written, then read back)."""
    if data_path:
        return load_incline_experiment(data_path, side=study.side, joints=study.joints)
    from .synth import write_synthetic

    path = write_synthetic(synthetic_path(output_dir, seed), study, seed=seed)
    return load_incline_experiment(path, side=study.side, joints=study.joints)


@dataclass
class Preprocessed:
    gait: GaitData
    targets: Targets
    files: list[Path]


def preprocess(data_path: str = "", output_dir: Path | str = "outputs", seed: int | None = None,
               study: Study | None = None) -> Preprocessed:
    """Write data/targets.csv, data/source.json and figures F2 and the task overview."""
    from . import plots

    study = study or load_study()
    seed = study.seed if seed is None else int(seed)
    gait = load_gait_data(data_path, output_dir, study, seed)
    targets = compute_targets(gait, study)
    missing = sorted(set(study.tasks) - set(targets.tasks))
    if missing:
        print(f"warning: {gait.source} lacks tasks {missing}; they are left out of the targets")
    # Everything is computed before anything is written, so a failure leaves old outputs alone.
    f2 = plots.mean_se_figure(targets, (1.0, 0.0)) if (1.0, 0.0) in targets.tasks else None
    overview = plots.task_overview_figure(targets)
    out = data_dir(output_dir)
    figures = Path(output_dir) / "figures"
    files = [write_csv(targets.to_frame(), out / "targets.csv"),
             write_json({"synthetic": gait.synthetic, "data_path": str(data_path), "source": gait.source,
                         "side": study.side, "subjects": gait.subjects,
                         "seed": None if data_path else seed},
                        out / "source.json"),
             write_figure(overview, figures / "tasks_overview.png")]
    if f2 is not None:
        files.append(write_figure(f2, figures / "F2_mean_se.png"))
    return Preprocessed(gait, targets, files)


# ---------------------------------------------------------------- training

@dataclass
class TrainedRun:
    folder: Path
    params: dict[str, Any]
    history: pd.DataFrame | None
    predictions: pd.DataFrame
    errors: pd.DataFrame
    targets: Targets


def resolve_run(case: int | str, model: str, loss: str, profile: str, seed: int,
                overrides: dict[str, Any] | None = None, study: Study | None = None) -> dict[str, Any]:
    """Check every name before any work, and return the run's full settings."""
    from .losses import LOSS_NAMES
    from .models import check_model_name

    study = study or load_study()
    check_model_name(model)
    if loss not in LOSS_NAMES:
        raise ValueError(f"unknown loss {loss!r}; valid losses: {', '.join(LOSS_NAMES)}")
    number = case_number(case)
    load_case(number, study)  # raises with the file at fault
    if int(seed) == 0:
        raise ParamsError("seed=0: use a non-zero seed (KerasTuner turns seed 0 into a random one)")
    settings = load_profile(profile, study, overrides)
    return {"case": number, "model": model, "loss": loss, "profile": profile, "seed": int(seed),
            "training": settings}


def _check_tasks(targets: Targets, tasks: list[Task], case: int, study: Study) -> None:
    lacking = [t for t in tasks if t not in targets.tasks]
    if lacking:
        raise ParamsError(f"{study.params_dir / 'cases' / f'case{case}.yaml'}: names tasks "
                          f"{[list(t) for t in lacking]} that the data lack")


def _versions() -> dict[str, str]:
    import keras
    import tensorflow as tf

    return {"python": platform.python_version(), "tensorflow": tf.__version__, "keras": keras.__version__,
            "numpy": np.__version__, "machine": platform.machine()}


def train_run(data_path: str = "", output_dir: Path | str = "outputs", case: int | str = 1, model: str = "dnn",
              loss: str = "proposed", profile: str = "quick", seed: int = 42,
              overrides: dict[str, Any] | None = None) -> TrainedRun:
    """Train (or, for an ensemble, combine) one model on one case and write its run folder."""
    from .models import ENSEMBLES, ensemble_model

    study = load_study()
    params = resolve_run(case, model, loss, profile, seed, overrides, study)
    params["data_path"] = str(data_path)
    targets = load_targets(output_dir, study)
    train_tasks = load_case(params["case"], study)
    _check_tasks(targets, train_tasks, params["case"], study)
    folder = run_dir(output_dir, params["case"], model, loss)
    if model in ENSEMBLES:
        members = [_ensure_member(member, data_path, output_dir, params, overrides) for member in ENSEMBLES[model]]
        return _write_run(folder, params, study, targets, train_tasks, ensemble_model(model, members), None)
    keras_model, history, best = _fit_single(params, study, targets, train_tasks, output_dir)
    if best:
        params["tuned"] = best
    return _write_run(folder, params, study, targets, train_tasks, keras_model, history)


def _fit_single(params, study, targets, train_tasks, output_dir):
    from .losses import pack_targets
    from .models import build_model
    from .training import fit, set_seed
    from .tuning import bayesian_search, search_project, validation_split

    settings = params["training"]
    set_seed(params["seed"])
    best = None
    label = f"[case{params['case']} {params['model']}-{params['loss']}] "
    if settings.get("tune"):
        fitted, held = validation_split(train_tasks, int(settings["validation_tasks"]), params["seed"])
        x_fit, y_fit, se_fit = training_arrays(targets, fitted, study)
        x_val, y_val, se_val = training_arrays(targets, held, study)
        fit_data = (x_fit, pack_targets(y_fit, se_fit))
        val_data = (x_val, pack_targets(y_val, se_val))
        project = search_project(Path(output_dir) / "tuning", params["case"], params["model"], params["loss"],
                                 settings["search"], params["seed"], *fit_data, *val_data)
        print(f"{label}Bayesian search, {settings['search']['max_trials']} trials, validation tasks "
              f"{[list(t) for t in held]}, tuner folder {project}", flush=True)
        best = bayesian_search(params["model"], params["loss"], study.hidden, settings["search"], fit_data,
                               val_data, project, params["seed"], fast=bool(settings.get("fast", True)))
        best["validation_tasks"] = [list(t) for t in held]
        print(f"{label}best: {best}", flush=True)
        settings = {**settings, **{k: best[k] for k in ("epochs", "learning_rate", "batch_size")}}
        set_seed(params["seed"])
    x, y, se = training_arrays(targets, train_tasks, study)
    keras_model = build_model(params["model"], study.hidden)
    history = fit(keras_model, x, pack_targets(y, se), fast=bool(settings.get("fast", True)), loss=params["loss"],
                  learning_rate=float(settings["learning_rate"]), batch_size=int(settings["batch_size"]),
                  epochs=int(settings["epochs"]), label=label)
    return keras_model, history, best


def _ensure_member(member: str, data_path, output_dir, params, overrides):
    """A member's trained model, training it first when its run folder has none."""
    from .models import load_model

    path = run_dir(output_dir, params["case"], member, params["loss"]) / "model.keras"
    if not path.is_file():
        print(f"member {member} has no trained model at {path}: training it first", flush=True)
        train_run(data_path, output_dir, params["case"], member, params["loss"], params["profile"],
                  params["seed"], overrides)
    return load_model(path)


def predict_tasks(keras_model, tasks: list[Task], study: Study) -> np.ndarray:
    """(tasks, 150, joints) predictions in degrees."""
    pred = keras_model.predict(task_inputs(tasks, study), batch_size=4096, verbose=0)
    return pred.reshape(len(tasks), study.n_phase, len(study.joints))


def _write_run(folder, params, study, targets, train_tasks, keras_model, history) -> TrainedRun:
    from .export import export_controller
    from .models import save_model

    pred = predict_tasks(keras_model, targets.tasks, study)
    predictions = predictions_frame(targets, pred)
    errors = errors_frame(targets, pred, train_tasks)
    surface = surface_frame(lambda phase, incline, speed: keras_model.predict(
        model_inputs(phase, incline, speed, study), batch_size=8192, verbose=0), study)
    params = {**params, "versions": _versions(), "synthetic": targets.synthetic}
    with Staging(folder) as tmp:
        save_model(keras_model, tmp / "model.keras")
        export_controller(keras_model, tmp / "controller.npz", study)
        if history is not None:
            write_csv(history, tmp / "history.csv")
        write_csv(predictions, tmp / "predictions.csv")
        write_csv(errors, tmp / "errors.csv")
        write_csv(surface, tmp / "surface.csv")
        write_yaml(params, tmp / "params.yaml")
        if params.get("tuned"):
            write_yaml(params["tuned"], tmp / "best_hyperparameters.yaml")
    return TrainedRun(folder, params, history, predictions, errors, targets)
