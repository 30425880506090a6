"""What notebooks/02_train runs: one model x loss x case trained (or an ensemble combined) over its seeds,
each seed's folder reused only when its fingerprint matches, and scored."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from gaitlib.common.config import (
    ParamsError,
    Study,
    Task,
    case_number,
    load_case,
    load_profile,
    load_study,
)
from gaitlib.common.locks import writes_output_folder
from gaitlib.common.runs import (
    TIMING,
    Staging,
    data_dir,
    run_dir,
    seed_dir,
    study_for,
    write_csv,
    write_yaml,
)
from gaitlib.data.preprocess import (
    Targets,
    load_targets,
    training_arrays,
)
from gaitlib.evaluation.metrics import predictions_array
from gaitlib.evaluation.run_outputs import RunOutputs

from .progress import job_progress
from .seed_reuse import _differences, _finished_params, _versions, _write_checksums, fingerprint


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
    """One model x loss x case over its seeds (docs/study.md section 12)."""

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


def chosen_seeds(seed: int | None, seeds: list[int] | int | None, profile_seeds: tuple[int, ...]) -> list[int]:
    """``seeds`` (one or a list) wins over ``seed`` (one), which wins over the profile's main seeds."""
    from gaitlib.common.profile import parse_seeds

    if seeds is not None:
        return parse_seeds(seeds, "seeds", "notebook/batch parameter")
    if seed is not None:
        return parse_seeds(seed, "seed", "notebook/batch parameter")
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
    train_tasks = load_case(number, study)  # raises with the file at fault
    main = load_profile(profile, study, overrides).main
    training = dict(main.training)  # the parts beyond the paper keep their own blocks: these runs never read them
    if training["tune"] and not 0 < training["validation_tasks"] < len(train_tasks):
        # Held back from the case's training tasks to score the search: at least one must be left to fit.
        raise ParamsError(f"validation_tasks = {training['validation_tasks']} (profile {profile!r}): must be between "
                          f"1 and {len(train_tasks) - 1}, the case {number} training tasks less one")
    return {"case": number, "model": model, "loss": loss, "phase_encoding": phase_encoding, "profile": profile,
            "seeds": chosen_seeds(seed, seeds, main.seeds), "training": training}


def _check_tasks(targets: Targets, tasks: list[Task], case: int, study: Study) -> None:
    lacking = [t for t in tasks if t not in targets.tasks]
    if lacking:
        raise ParamsError(f"{study.params_dir / 'cases' / f'case{case}.yaml'}: names tasks "
                          f"{[list(t) for t in lacking]} that the data lack")


TRAINING_STAGE = ("gaitlib.study.training",)  # the code a seed's result depends on: this module and its imports


@writes_output_folder
def train_run(data_path: str = "", output_dir: Path | str = "outputs", case: int | str = 1, model: str = "dnn",
              loss: str = "proposed", profile: str = "quick", seed: int | None = None,
              overrides: dict[str, Any] | None = None, seeds: list[int] | None = None,
              resume: bool = True, phase_encoding: str = "linear") -> TrainedRun:
    """Train (or, for an ensemble, combine) one model on one case for each seed, and write
    ``runs/case<k>/<model>-<loss>/seed<s>/`` per seed and ``errors_seeds.csv`` over them
    (``<model>-<loss>-periodic/`` with ``phase_encoding='periodic'``, docs/study.md 14).

    With ``resume``, a seed whose folder is complete and was made with the very same settings,
    targets, code and library versions is reused, so adding seeds later trains only the new ones.
    """
    from gaitlib.common.provenance import file_sha256, files_digest, git_state, source_digest
    from gaitlib.common.runs import ERRORS_SEEDS, resolve_data_path, resolve_path

    output_dir = resolve_path(output_dir)
    study = study_for(output_dir)
    base = resolve_run(case, model, loss, profile, seed, overrides, study, seeds, phase_encoding)
    targets_path = data_dir(output_dir) / "targets.csv"
    targets = load_targets(output_dir, study)
    train_tasks = load_case(base["case"], study)
    _check_tasks(targets, train_tasks, base["case"], study)
    # The study's facts (sizes, ranges, joints) and the case's split decide the model as much as the profile.
    study_files = [study.params_dir / "study.yaml", study.params_dir / "cases" / f"case{base['case']}.yaml"]
    base.update(data_path=resolve_data_path(data_path), train_tasks=[list(t) for t in train_tasks],
                study_params=files_digest(study_files, root=study.params_dir), targets_sha256=file_sha256(targets_path),
                gaitlib_source=source_digest(TRAINING_STAGE), git=git_state(), versions=_versions(),
                synthetic=bool(targets.synthetic), recipe=study_recipe(base["training"], study).record())
    folder = run_dir(output_dir, base["case"], model, base["loss"], phase_encoding)
    done = []
    personal = _Personal(output_dir, study, targets.tasks)
    progress = job_progress()  # the batch's progress line: which seed, which epoch (nothing when run by hand)
    for number, run_seed in enumerate(base["seeds"], 1):
        print(f"[case{base['case']} {folder.name}] seed {run_seed} ({number} of {len(base['seeds'])})", flush=True)
        progress.training(number - 1, len(base["seeds"]), f"seed {run_seed}")
        done.append(train_seed(output_dir, base, run_seed, study, targets, train_tasks, resume, personal))
    progress.finished(len(done))
    errors_seeds = pd.concat([s.errors.assign(seed=s.seed) for s in done], ignore_index=True)
    write_csv(errors_seeds, folder / ERRORS_SEEDS)
    return TrainedRun(folder, base, done, errors_seeds, targets)


class _Personal:
    """The subjects' curves every controller.npz of a run carries for personalization, read once when needed."""

    def __init__(self, output_dir: Path, study: Study, tasks: list[Task]):
        self.output_dir, self.study, self.tasks, self._arrays, self._read = output_dir, study, tasks, None, False

    def arrays(self) -> dict | None:
        if not self._read:
            from gaitlib.data.preprocess import personal_reference_of

            self._arrays, self._read = personal_reference_of(self.output_dir, self.study, self.tasks), True
        return self._arrays


def train_seed(output_dir: Path, base: dict[str, Any], seed: int, study: Study, targets: Targets,
               train_tasks: list[Task], resume: bool = True, personal: _Personal | None = None) -> TrainedSeed:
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
    timing = None
    if members is not None:
        from gaitlib.models import load_model

        keras_model = ensemble_model(model, [load_model(path) for path, _ in members.values()])
        history = None
    else:
        keras_model, history, best = _fit_single(params, study, targets, train_tasks, output_dir)
        from gaitlib.models.recipe import without_wall_time

        # How training ended (epochs run, why it stopped, best and final loss) in params.yaml; its wall time,
        # which differs from run to run, in timing.yaml, so that a retrained seed's params.yaml is unchanged.
        params["convergence"], wall_s = without_wall_time(history.attrs["convergence"])
        timing = {"wall_s": wall_s}
        if best:
            params["tuned"] = best
    personal = personal or _Personal(output_dir, study, targets.tasks)
    return _write_seed(folder, params, study, targets, train_tasks, keras_model, history, personal.arrays(), timing,
                       [path.parent for path, _ in members.values()] if members is not None else None)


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
        recipe = study_recipe(settings, study)
        project = search_project(Path(output_dir) / "tuning", params["case"], params["model"], params["loss"],
                                 settings["search"], params["seed"], *fit_data, *val_data, recipe=recipe,
                                 kernel_initializer=settings.get("kernel_initializer", "glorot_uniform"))
        print(f"{label}Bayesian search, {settings['search']['max_trials']} trials, validation tasks "
              f"{[list(t) for t in held]}, tuner folder {project}", flush=True)
        best = bayesian_search(params["model"], params["loss"], study.hidden, settings["search"], fit_data,
                               val_data, project, params["seed"], fast=bool(settings.get("fast", True)),
                               shuffle=settings.get("shuffle", "epoch"),
                               search_workers=int(settings.get("search_workers", 0)),
                               scheduler=os.environ.get("DASK_SCHEDULER_ADDRESS") or None, recipe=recipe,
                               kernel_initializer=settings.get("kernel_initializer", "glorot_uniform"))
        best["validation_tasks"] = [list(t) for t in held]
        print(f"{label}best: {best}", flush=True)
        settings = {**settings, **{k: best[k] for k in ("epochs", "learning_rate", "batch_size")}}
        set_seed(params["seed"])
    keras_model, history = fit_model(params["model"], params["loss"], training_arrays(targets, train_tasks, study,
                                                                                      encoding),
                                     settings, int(params["seed"]), study, label)
    return keras_model, history, best


def study_recipe(settings: dict[str, Any], study: Study):
    """The profile's training recipe (``recipe``: converge, with study.yaml's thresholds, or paper)."""
    from gaitlib.models.recipe import load_recipe

    try:
        return load_recipe(settings.get("recipe", "converge"), study.recipe, str(study.params_dir / "study.yaml"))
    except ValueError as err:
        raise ParamsError(str(err)) from None


def fit_model(model: str, loss: str, arrays: tuple[np.ndarray, np.ndarray, np.ndarray], settings: dict[str, Any],
              seed: int, study: Study, label: str = "", verbose: bool = True):
    """Build one single model for the inputs' width and train it on (X, mean, SE) with ``settings``'
    recipe, epochs (a cap under the converge recipe), learning rate, batch size, path and shuffle; the
    caller has set the seed. The history's ``attrs["convergence"]`` says how training ended, with the
    no-skill loss and the noise floor of these targets that its loss is judged against (docs/study.md 16)."""
    from gaitlib.models import build_model
    from gaitlib.models.losses import no_skill_loss, noise_floor, pack_targets
    from gaitlib.models.training import fit

    x, y, se = arrays
    keras_model = build_model(model, study.hidden, n_inputs=x.shape[1],
                              kernel_initializer=settings.get("kernel_initializer", "glorot_uniform"))
    history = fit(keras_model, x, pack_targets(y, se), fast=bool(settings.get("fast", True)), loss=loss,
                  learning_rate=float(settings["learning_rate"]), batch_size=int(settings["batch_size"]),
                  epochs=int(settings["epochs"]), label=label, shuffle=settings.get("shuffle", "epoch"),
                  seed=int(seed), verbose=verbose, recipe=study_recipe(settings, study),
                  progress=job_progress().epoch)
    # Recorded with the seed (main runs and LOSO folds alike), so the report judges it without the targets.
    history.attrs["convergence"] = {**history.attrs["convergence"],
                                    "no_skill_loss": no_skill_loss(y, se, loss, study.n_phase),
                                    "noise_floor": noise_floor(se, loss)}
    return keras_model, history


def _ensure_member(member: str, output_dir: Path, params: dict[str, Any], study: Study, targets: Targets,
                   train_tasks: list[Task]) -> tuple[Path, dict[str, Any]]:
    """A member's trained seed (model path, its recorded settings), made with the ensemble's own
    profile, training settings, seed, targets and code. A member seed that does not exist yet is trained
    first; one that exists but was made otherwise (or is incomplete, or was changed by hand) is never
    retrained or rewritten by the ensemble: ParamsError names the member and the fields. Never a silent
    average of mismatched members."""
    folder = seed_dir(output_dir, params["case"], member, params["loss"], params["seed"], params["phase_encoding"])
    wanted = {**params, "model": member}
    wanted.pop("members", None)
    found = _finished_params(folder)
    if found is not None:
        differ = _differences(fingerprint(wanted), fingerprint(found))
        if not differ:
            return folder / "model.keras", _member_record(folder, found)
        raise ParamsError(f"ensemble {params['model']}: member {member} seed {params['seed']} at {folder} was made "
                          f"with other {', '.join(differ)}; the ensemble never retrains or rewrites a member made "
                          f"otherwise: run {member} with these settings first, or the ensemble with the member's")
    if folder.exists():
        raise ParamsError(f"ensemble {params['model']}: member {member} seed {params['seed']} at {folder} is "
                          "incomplete or was changed by hand; rerun the member first")
    print(f"  member {member} seed {params['seed']} has no run at {folder}: training it first", flush=True)
    trained = train_seed(output_dir, {**wanted, "seeds": [params["seed"]]}, params["seed"], study, targets,
                         train_tasks, resume=False)
    return trained.folder / "model.keras", _member_record(trained.folder, trained.params)


def _member_record(folder: Path, params: dict[str, Any]) -> dict[str, Any]:
    from gaitlib.common.provenance import file_sha256

    return {"folder": str(folder), **{k: params.get(k) for k in ("profile", "seed", "training", "study_params",
                                                                   "targets_sha256", "gaitlib_source")},
            "errors_sha256": file_sha256(folder / "errors.csv")}


def _mean_of_members(members: list[Path], name: str) -> pd.DataFrame:
    """A member-averaged file (``predictions.csv``, ``surface.csv``): an ensemble's output is its members' mean,
    so it is read from their saved files, never predicted again."""
    frames = [pd.read_csv(folder / name) for folder in members]
    keys = [c for c in frames[0].columns if c != "pred"]
    for folder, frame in zip(members[1:], frames[1:]):
        if not frame[keys].equals(frames[0][keys]):
            raise ValueError(f"{folder / name}: its rows differ from {members[0] / name}'s; rerun the members")
    return frames[0].assign(pred=np.mean([f["pred"].to_numpy() for f in frames], axis=0))


def _write_seed(folder, params, study, targets, train_tasks, keras_model, history, personal=None,
                timing=None, members: list[Path] | None = None) -> TrainedSeed:
    """A seed's folder from its trained Keras model (an ensemble's: ``members``, its members' seed folders).
    The predictions come from the controller it exports (or the members' saved ones), not Keras' predict."""
    from gaitlib.deploy.controller_files import controller_of, write_controller
    from gaitlib.models import save_model
    from gaitlib.models.export import check_against_model, controller_content

    encoding = params.get("phase_encoding", "linear")
    spec, arrays = controller_content(keras_model, study, train_tasks=train_tasks, phase_encoding=encoding,
                                      personal=personal)
    controller = controller_of(spec, arrays)
    check_against_model(controller, keras_model, encoding, str(folder / "controller.npz"))
    if members:
        predictions = _mean_of_members(members, "predictions.csv")
        outputs = RunOutputs.of_predictions(targets, train_tasks, predictions_array(predictions, targets),
                                            _mean_of_members(members, "surface.csv"), predictions)
    else:
        outputs = RunOutputs.of_controller(controller, targets, train_tasks, study)
    if not np.all(np.isfinite(outputs.pred)):
        raise FloatingPointError(f"{params['model']}-{params['loss']} seed {params['seed']}: the trained model "
                                 f"predicts NaN or inf; nothing was written to {folder}")
    with Staging(folder) as tmp:
        save_model(keras_model, tmp / "model.keras")
        write_controller(tmp / "controller.npz", spec, arrays)
        if history is not None:
            write_csv(history, tmp / "history.csv")
        outputs.write(tmp)
        write_yaml(params, tmp / "params.yaml")
        if timing is not None:
            write_yaml(timing, tmp / TIMING)
        if params.get("tuned"):
            write_yaml(params["tuned"], tmp / "best_hyperparameters.yaml")
        _write_checksums(tmp)
    return TrainedSeed(folder, int(params["seed"]), params, history, outputs.predictions, outputs.errors)


