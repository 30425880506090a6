"""What the notebooks run: preprocessing a data file, and training and scoring one model on one case."""

from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd

from gaitlib.baselines import (
    BASELINE_NAMES,
    BasisModel,
    BasisSelection,
    check_baseline_name,
    cv_tolerance,
    default_cv_grid,
    fit_baseline,
    predict_targets,
)
from gaitlib.common.config import (
    ParamsError,
    Study,
    Task,
    case_number,
    load_baseline_params,
    load_case,
    load_profile,
    load_study,
    load_yaml,
)
from gaitlib.common.runs import (
    Staging,
    baseline_dir,
    data_dir,
    run_dir,
    seed_dir,
    write_csv,
    write_figure,
    write_json,
    write_yaml,
)
from gaitlib.data import GaitData, load_incline_experiment
from gaitlib.data.preprocess import (
    Targets,
    compute_targets,
    load_targets,
    model_inputs,
    surface_frame,
    task_inputs,
    training_arrays,
)
from gaitlib.evaluation.metrics import continuity_frame, errors_frame, predictions_frame

# ---------------------------------------------------------------- preprocessing

def synthetic_path(output_dir: Path | str, seed: int) -> Path:
    return data_dir(output_dir) / f"InclineExperiment_synthetic_seed{seed}.mat"


def load_gait_data(data_path: str, output_dir: Path | str, study: Study, seed: int) -> GaitData:
    """The real file when a path is given, else the synthetic stand-in (written, then read back)."""
    if data_path:
        return load_incline_experiment(data_path, side=study.side, joints=study.joints)
    from gaitlib.data.synth import write_synthetic

    path = write_synthetic(synthetic_path(output_dir, seed), study, seed=seed)
    return load_incline_experiment(path, side=study.side, joints=study.joints)


@dataclass
class Preprocessed:
    gait: GaitData
    targets: Targets
    files: list[Path]


def preprocess(data_path: str = "", output_dir: Path | str = "outputs", seed: int | None = None,
               study: Study | None = None) -> Preprocessed:
    """Write data/targets.csv, data/continuity.csv, data/source.json and figures F2 and the task overview."""
    from gaitlib.common.provenance import data_identity, git_state
    from gaitlib.common.runs import resolve_data_path, resolve_path
    from gaitlib.report import plots

    study = study or load_study()
    seed = study.seed if seed is None else int(seed)
    output_dir = resolve_path(output_dir)
    data_path = resolve_data_path(data_path)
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
             # the data's own stride-boundary gap: what a model's jump is measured against (STUDY.md 14)
             write_csv(continuity_frame(targets, targets.mean), out / "continuity.csv"),
             write_json({"synthetic": gait.synthetic, "data_path": str(data_path), "source": gait.source,
                         "side": study.side, "subjects": gait.subjects,
                         "seed": None if data_path else seed,
                         "data_file": (data_identity(data_path, Path(output_dir) / ".batch" / "data_hashes.json")
                                       if data_path else None),
                         "git": git_state()},
                        out / "source.json"),
             write_figure(overview, figures / "tasks_overview.png")]
    if f2 is not None:
        files.append(write_figure(f2, figures / "F2_mean_se.png"))
    return Preprocessed(gait, targets, files)


# ---------------------------------------------------------------- training

@dataclass
class TrainedSeed:
    folder: Path
    seed: int
    params: dict[str, Any]
    history: pd.DataFrame | None
    predictions: pd.DataFrame
    errors: pd.DataFrame
    reused: bool = False


@dataclass
class TrainedRun:
    """One model x loss x case over its seeds (STUDY.md section 12)."""

    folder: Path
    params: dict[str, Any]
    seeds: list[TrainedSeed]
    errors_seeds: pd.DataFrame
    targets: Targets

    @property
    def errors(self) -> pd.DataFrame:
        """The first seed's errors.csv (what a single-seed run shows)."""
        return self.seeds[0].errors

    @property
    def history(self) -> pd.DataFrame | None:
        return self.seeds[0].history


# What must agree for a seed folder to be reused, or for an ensemble to average a member.
FINGERPRINT_KEYS = ("case", "model", "loss", "phase_encoding", "profile", "seed", "training", "train_tasks",
                    "study_params", "targets_sha256", "gaitlib_source", "versions")


PART_SETTINGS = ("periodic", "loso")  # profile blocks of STUDY.md 14 and 13, not training settings


def resolve_seeds(seed: int | None, seeds: list[int] | int | None, profile_seeds: list[int]) -> list[int]:
    """``seeds`` (a list) wins over ``seed`` (one), which wins over the profile's list."""
    from gaitlib.common.validation import check_seeds

    if seeds is not None:
        return check_seeds(seeds, "notebook/batch parameter")
    if seed is not None:
        return check_seeds(seed, "notebook/batch parameter", name="seed")
    return list(profile_seeds)


def resolve_run(case: int | str, model: str, loss: str, profile: str, seed: int | None = None,
                overrides: dict[str, Any] | None = None, study: Study | None = None,
                seeds: list[int] | None = None, phase_encoding: str = "linear") -> dict[str, Any]:
    """Check every name and setting before any work, and return the run's full settings."""
    from gaitlib.data.preprocess import check_phase_encoding
    from gaitlib.models import check_model_name
    from gaitlib.models.losses import LOSS_NAMES

    study = study or load_study()
    check_model_name(model)
    check_phase_encoding(phase_encoding)
    if loss not in LOSS_NAMES:
        raise ValueError(f"unknown loss {loss!r}; valid losses: {', '.join(LOSS_NAMES)}")
    number = case_number(case)
    load_case(number, study)  # raises with the file at fault
    settings = load_profile(profile, study, overrides)
    run_seeds = resolve_seeds(seed, seeds, settings["seeds"])
    # The parts beyond the paper keep their own settings: changing them never retrains these runs.
    training = {k: v for k, v in settings.items() if k not in ("seeds", "name", *PART_SETTINGS)}
    return {"case": number, "model": model, "loss": loss, "phase_encoding": phase_encoding, "profile": profile,
            "seeds": run_seeds, "training": training}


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


def fingerprint(params: dict[str, Any]) -> dict[str, Any]:
    return {key: params.get(key) for key in FINGERPRINT_KEYS}


def _differences(expected: dict[str, Any], found: dict[str, Any]) -> list[str]:
    return [key for key in FINGERPRINT_KEYS if expected.get(key) != found.get(key)]


def _read_params(folder: Path) -> dict[str, Any] | None:
    import yaml

    path = folder / "params.yaml"
    try:
        return yaml.safe_load(path.read_text()) if path.is_file() else None
    except (OSError, yaml.YAMLError):
        return None


def _finished_params(folder: Path) -> dict[str, Any] | None:
    """The params.yaml of a seed folder that is complete and unchanged since it was written, else None."""
    if all((folder / name).is_file() for name in SEED_FILES) and _intact(folder):
        return _read_params(folder)
    return None


CHECKSUMS = "checksums.json"


def _write_checksums(folder: Path) -> None:
    """sha256 of every file a seed folder holds, as written: a later change by hand is then seen."""
    import json

    from gaitlib.common.provenance import file_sha256

    sums = {p.name: file_sha256(p) for p in sorted(folder.iterdir()) if p.is_file() and p.name != CHECKSUMS}
    (folder / CHECKSUMS).write_text(json.dumps(sums, indent=1))


def _intact(folder: Path) -> bool:
    """Whether a seed folder's files are exactly those it was written with."""
    import json

    from gaitlib.common.provenance import file_sha256

    try:
        sums = json.loads((folder / CHECKSUMS).read_text())
    except (OSError, ValueError):
        return False
    present = {p.name for p in folder.iterdir() if p.is_file() and p.name != CHECKSUMS}
    return present == set(sums) and all(file_sha256(folder / name) == sha for name, sha in sums.items())


SEED_FILES = ("model.keras", "controller.npz", "params.yaml", "predictions.csv", "errors.csv", "continuity.csv")


def train_run(data_path: str = "", output_dir: Path | str = "outputs", case: int | str = 1, model: str = "dnn",
              loss: str = "proposed", profile: str = "quick", seed: int | None = None,
              overrides: dict[str, Any] | None = None, seeds: list[int] | None = None,
              resume: bool = True, phase_encoding: str = "linear") -> TrainedRun:
    """Train (or, for an ensemble, combine) one model on one case for each seed, and write
    ``runs/case<k>/<model>-<loss>/seed<s>/`` per seed and ``errors_seeds.csv`` over them
    (``<model>-<loss>-periodic/`` with ``phase_encoding='periodic'``, STUDY.md 14).

    With ``resume``, a seed whose folder is complete and was made with the very same settings,
    targets, code and library versions is reused, so adding seeds later trains only the new ones.
    """
    from gaitlib.common.provenance import file_sha256, files_digest, git_state, source_digest
    from gaitlib.common.runs import ERRORS_SEEDS, resolve_data_path, resolve_path

    study = load_study()
    output_dir = resolve_path(output_dir)
    base = resolve_run(case, model, loss, profile, seed, overrides, study, seeds, phase_encoding)
    targets_path = data_dir(output_dir) / "targets.csv"
    targets = load_targets(output_dir, study)
    train_tasks = load_case(base["case"], study)
    _check_tasks(targets, train_tasks, base["case"], study)
    # The study's facts (sizes, ranges, joints) and the case's split decide the model as much as the profile.
    study_files = [study.params_dir / "study.yaml", study.params_dir / "cases" / f"case{base['case']}.yaml"]
    base.update(data_path=resolve_data_path(data_path), train_tasks=[list(t) for t in train_tasks],
                study_params=files_digest(study_files), targets_sha256=file_sha256(targets_path),
                gaitlib_source=source_digest(), git=git_state(), versions=_versions(),
                synthetic=targets.synthetic)
    folder = run_dir(output_dir, base["case"], model, base["loss"], phase_encoding)
    done = []
    for number, run_seed in enumerate(base["seeds"], 1):
        print(f"[case{base['case']} {folder.name}] seed {run_seed} ({number} of {len(base['seeds'])})", flush=True)
        done.append(train_seed(output_dir, base, run_seed, study, targets, train_tasks, resume))
    errors_seeds = pd.concat([s.errors.assign(seed=s.seed) for s in done], ignore_index=True)
    write_csv(errors_seeds, folder / ERRORS_SEEDS)
    return TrainedRun(folder, base, done, errors_seeds, targets)


def train_seed(output_dir: Path, base: dict[str, Any], seed: int, study: Study, targets: Targets,
               train_tasks: list[Task], resume: bool = True) -> TrainedSeed:
    """One seed's folder: reused when its fingerprint matches, else trained and written atomically."""
    from gaitlib.models import ENSEMBLES, ensemble_model

    params = {**{k: v for k, v in base.items() if k != "seeds"}, "seed": int(seed)}
    model = params["model"]
    folder = seed_dir(output_dir, params["case"], model, params["loss"], seed, params["phase_encoding"])
    members = None
    if model in ENSEMBLES:
        members = {name: _ensure_member(name, output_dir, params, study, targets, train_tasks)
                   for name in ENSEMBLES[model]}
        params["members"] = {name: info for name, (_, info) in members.items()}
    old = _finished_params(folder) if resume else None
    if old is not None:
        if not _differences(fingerprint(params), fingerprint(old)) and old.get("members") == params.get("members"):
            print(f"  seed {seed}: reusing {folder} (same settings, targets, code and versions)", flush=True)
            return TrainedSeed(folder, seed, old, _maybe_csv(folder / "history.csv"),
                               pd.read_csv(folder / "predictions.csv"), pd.read_csv(folder / "errors.csv"),
                               reused=True)
    if members is not None:
        from gaitlib.models import load_model

        keras_model = ensemble_model(model, [load_model(path) for path, _ in members.values()])
        history = None
    else:
        keras_model, history, best = _fit_single(params, study, targets, train_tasks, output_dir)
        if best:
            params["tuned"] = best
    return _write_seed(folder, params, study, targets, train_tasks, keras_model, history)


def _maybe_csv(path: Path) -> pd.DataFrame | None:
    return pd.read_csv(path) if path.is_file() else None


def _fit_single(params, study, targets, train_tasks, output_dir):
    import os

    from gaitlib.models.losses import pack_targets
    from gaitlib.models.training import configure_threads, set_seed
    from gaitlib.models.tuning import bayesian_search, search_project, validation_split

    settings = params["training"]
    configure_threads(study.training_threads)
    set_seed(params["seed"])
    best = None
    encoding = params.get("phase_encoding", "linear")
    label = (f"[case{params['case']} {params['model']}-{params['loss']}"
             f"{'-periodic' if encoding == 'periodic' else ''} seed {params['seed']}] ")
    if settings.get("tune"):
        fitted, held = validation_split(train_tasks, int(settings["validation_tasks"]), params["seed"])
        x_fit, y_fit, se_fit = training_arrays(targets, fitted, study, encoding)
        x_val, y_val, se_val = training_arrays(targets, held, study, encoding)
        fit_data = (x_fit, pack_targets(y_fit, se_fit))
        val_data = (x_val, pack_targets(y_val, se_val))
        project = search_project(Path(output_dir) / "tuning", params["case"], params["model"], params["loss"],
                                 settings["search"], params["seed"], *fit_data, *val_data)
        print(f"{label}Bayesian search, {settings['search']['max_trials']} trials, validation tasks "
              f"{[list(t) for t in held]}, tuner folder {project}", flush=True)
        best = bayesian_search(params["model"], params["loss"], study.hidden, settings["search"], fit_data,
                               val_data, project, params["seed"], fast=bool(settings.get("fast", True)),
                               shuffle=settings.get("shuffle", "epoch"),
                               search_workers=int(settings.get("search_workers", 0)),
                               scheduler=os.environ.get("DASK_SCHEDULER_ADDRESS") or None)
        best["validation_tasks"] = [list(t) for t in held]
        print(f"{label}best: {best}", flush=True)
        settings = {**settings, **{k: best[k] for k in ("epochs", "learning_rate", "batch_size")}}
        set_seed(params["seed"])
    keras_model, history = fit_model(params["model"], params["loss"], training_arrays(targets, train_tasks, study,
                                                                                      encoding),
                                     settings, int(params["seed"]), study, label)
    return keras_model, history, best


def fit_model(model: str, loss: str, arrays: tuple[np.ndarray, np.ndarray, np.ndarray], settings: dict[str, Any],
              seed: int, study: Study, label: str = "", verbose: bool = True):
    """Build one single model for the inputs' width and train it on (X, mean, SE) with ``settings``'
    epochs, learning rate, batch size, path and shuffle; the caller has set the seed."""
    from gaitlib.models import build_model
    from gaitlib.models.losses import pack_targets
    from gaitlib.models.training import fit

    x, y, se = arrays
    keras_model = build_model(model, study.hidden, n_inputs=x.shape[1])
    history = fit(keras_model, x, pack_targets(y, se), fast=bool(settings.get("fast", True)), loss=loss,
                  learning_rate=float(settings["learning_rate"]), batch_size=int(settings["batch_size"]),
                  epochs=int(settings["epochs"]), label=label, shuffle=settings.get("shuffle", "epoch"),
                  seed=int(seed), verbose=verbose)
    return keras_model, history


def _ensure_member(member: str, output_dir: Path, params: dict[str, Any], study: Study, targets: Targets,
                   train_tasks: list[Task]) -> tuple[Path, dict[str, Any]]:
    """A member's trained seed (model path, its recorded settings), made with the ensemble's own
    profile, training settings, seed, targets and code; a member missing or made otherwise is
    retrained first, saying which field differed. Never a silent average of mismatched members."""
    folder = seed_dir(output_dir, params["case"], member, params["loss"], params["seed"], params["phase_encoding"])
    wanted = {**params, "model": member}
    wanted.pop("members", None)
    found = _finished_params(folder)
    if found is None:
        print(f"  member {member} seed {params['seed']} has no complete, unchanged run at {folder}: training it first",
              flush=True)
    else:
        differ = _differences(fingerprint(wanted), fingerprint(found))
        if not differ:
            return folder / "model.keras", _member_record(folder, found)
        print(f"  member {member} seed {params['seed']} at {folder} differs from this ensemble in "
              f"{', '.join(differ)}: retraining it", flush=True)
    trained = train_seed(output_dir, {**wanted, "seeds": [params["seed"]]}, params["seed"], study, targets,
                         train_tasks, resume=False)
    return trained.folder / "model.keras", _member_record(trained.folder, trained.params)


def _member_record(folder: Path, params: dict[str, Any]) -> dict[str, Any]:
    from gaitlib.common.provenance import file_sha256

    return {"folder": str(folder), **{k: params.get(k) for k in ("profile", "seed", "training", "study_params",
                                                                   "targets_sha256", "gaitlib_source")},
            "errors_sha256": file_sha256(folder / "errors.csv")}


def predict_tasks(keras_model, tasks: list[Task], study: Study, encoding: str = "linear") -> np.ndarray:
    """(tasks, 150, joints) predictions in degrees."""
    pred = keras_model.predict(task_inputs(tasks, study, encoding), batch_size=4096, verbose=0)
    return pred.reshape(len(tasks), study.n_phase, len(study.joints))


def _write_seed(folder, params, study, targets, train_tasks, keras_model, history) -> TrainedSeed:
    from gaitlib.models import save_model
    from gaitlib.models.export import export_controller

    encoding = params.get("phase_encoding", "linear")
    pred = predict_tasks(keras_model, targets.tasks, study, encoding)
    if not np.all(np.isfinite(pred)):
        raise FloatingPointError(f"{params['model']}-{params['loss']} seed {params['seed']}: the trained model "
                                 f"predicts NaN or inf; nothing was written to {folder}")
    predictions = predictions_frame(targets, pred)
    errors = errors_frame(targets, pred, train_tasks)
    continuity = continuity_frame(targets, pred, train_tasks)
    surface = surface_frame(lambda phase, incline, speed: keras_model.predict(
        model_inputs(phase, incline, speed, study, encoding), batch_size=8192, verbose=0), study)
    with Staging(folder) as tmp:
        save_model(keras_model, tmp / "model.keras")
        export_controller(keras_model, tmp / "controller.npz", study, train_tasks=train_tasks,
                          phase_encoding=encoding)
        if history is not None:
            write_csv(history, tmp / "history.csv")
        write_csv(predictions, tmp / "predictions.csv")
        write_csv(errors, tmp / "errors.csv")
        write_csv(continuity, tmp / "continuity.csv")
        write_csv(surface, tmp / "surface.csv")
        write_yaml(params, tmp / "params.yaml")
        if params.get("tuned"):
            write_yaml(params["tuned"], tmp / "best_hyperparameters.yaml")
        _write_checksums(tmp)
    return TrainedSeed(folder, int(params["seed"]), params, history, predictions, errors)


# --------------------------------------------------------------------------- the baselines' run folders

class BaselineResults(dict):
    """What ``run_baselines`` returns: ``{name: errors frame}`` (as before), plus the basis model's CV.

    ``selection``: the BasisSelection (None when the basis model was not run); ``cv``: its
    table (as written to cv.csv); ``orders``: the chosen orders (as in orders.yaml).
    """

    def __init__(self, errors: dict[str, pd.DataFrame], selection: BasisSelection | None = None):
        super().__init__(errors)
        self.selection = selection

    @property
    def cv(self) -> pd.DataFrame | None:
        return None if self.selection is None else self.selection.table

    @property
    def orders(self) -> dict[str, Any] | None:
        return None if self.selection is None else self.selection.summary()


def run_baselines(output_dir: Path | str, case: int | str, study: Study,
                  names: Iterable[str] = BASELINE_NAMES, params: dict[str, Any] | None = None,
                  targets: Targets | None = None) -> BaselineResults:
    """Fit each baseline on the case's training tasks; write baselines/case<k>/<name>/; return errors frames.

    The basis model's orders are cross-validated on this case's training tasks within
    params' ``cv`` grid in every run (``select_basis_orders``); its folder also gets
    ``cv.csv`` (the CV table, ``chosen`` marking the pick) and ``orders.yaml``. Each folder
    is written through a scratch folder that replaces the old one only when complete.
    """
    names = list(names)
    for name in names:
        check_baseline_name(name)  # fail before writing anything
    params = load_baseline_params(study) if params is None else params
    if "basis" in names:
        if "basis" in params:
            raise ParamsError("baseline params: fixed 'basis' orders are no longer read; the orders are chosen "
                              "by cross-validation in every run within the 'cv' grid (give one value per "
                              "list there to fix them)")
        default_cv_grid(params)  # fail on a bad grid or tolerance before writing anything
        cv_tolerance(params)
    targets = load_targets(output_dir, study) if targets is None else targets
    train_tasks = load_case(case, study)
    errors, selection = {}, None
    for name in names:
        model = fit_baseline(name, targets, train_tasks, study, params)
        predictions = predict_targets(model, targets)
        errors[name] = errors_frame(targets, predictions, train_tasks)
        final = baseline_dir(output_dir, case, name)
        final.parent.mkdir(parents=True, exist_ok=True)
        with Staging(final) as tmp:
            write_csv(predictions_frame(targets, predictions), tmp / "predictions.csv")
            write_csv(errors[name], tmp / "errors.csv")
            write_csv(continuity_frame(targets, predictions, train_tasks), tmp / "continuity.csv")
            write_csv(surface_frame(model.predict, study), tmp / "surface.csv")
            run_params = model.get_params()
            if isinstance(model, BasisModel):
                # Imported here: gaitlib.models.export needs Keras, this module otherwise does not.
                from gaitlib.models.export import export_basis

                selection = model.selection
                export_basis(model, tmp / "controller.npz", study, train_tasks=train_tasks)
                write_csv(selection.table, tmp / "cv.csv")
                write_yaml(selection.summary(), tmp / "orders.yaml")
                run_params = {**run_params, "orders": "chosen by cross-validation: cv.csv, orders.yaml"}
            write_yaml({"baseline": name, "case": str(case), "synthetic": bool(targets.synthetic),
                        "train_tasks": [list(t) for t in train_tasks], "params": run_params},
                       tmp / "params.yaml")
    return BaselineResults(errors, selection)


def load_basis_selection(output_dir: Path | str, case: int | str) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A finished run's basis-model CV: (cv.csv as a frame, orders.yaml as a dict)."""
    folder = baseline_dir(output_dir, case, "basis")
    for name in ("cv.csv", "orders.yaml"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: not found; run notebooks/03_baselines.ipynb "
                                    f"with output_dir={str(output_dir)!r}, case={case!r} first")
    return pd.read_csv(folder / "cv.csv"), load_yaml(folder / "orders.yaml")
