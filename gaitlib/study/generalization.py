"""New people: leave one subject out (docs/study.md section 13).

For each held-out subject s, the targets (mean, SE) come from the other N-1 subjects at Case 1's
training tasks; every model is trained on them once, as usual, and scored against s's own mean
curve per task: RMSE over the 150 phase points and the largest absolute error, in degrees. The
floor is the N-1 subjects' own mean scored the same way: what a perfect population model would
get. The one training serves both settings, which differ by the condition alone:

* ``new-person``: tested on Case 1's training tasks of s (conditions seen, a person not);
* ``new-person-new-condition``: tested on Case 1's test tasks of s.

A fold writes ``loso/<setting>/<model>/<subject>/errors.csv`` (and ``params.yaml``) for every
model and setting, and, in the ``new-person`` folder, the model's curves at every grid task (``curves.npz``)
for personalization and its controller file per seed (``fold_controller_name``) for the estimation part;
``loso/<setting>/<model>/errors.csv`` gathers the
folds present (rewritten under a lock after each fold, so folds can run as parallel jobs).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, Task, load_case, load_profile, task_key
from gaitlib.common.locks import writes_output_folder
from gaitlib.common.profile import Profile, StudyPart
from gaitlib.common.runs import LOSO_BASELINES as BASELINES
from gaitlib.common.runs import (
    LOSO_COLUMNS,
    TIMING,
    Staging,
    check_setting,
    combine_loso,
    fold_dir,
    read_source,
    resolve_path,
    study_for,
    write_csv,
    write_yaml,
)
from gaitlib.common.runs import LOSO_SETTINGS as SETTINGS
from gaitlib.data import GaitData, load_study_gait
from gaitlib.data.preprocess import Targets, compute_targets, subject_curves, training_arrays
from gaitlib.deploy.controller_files import write_controller

TRAINING_CASE = 1  # a fold trains on this case's training tasks; its test tasks are the new conditions
PERSONAL_SETTING = "new-person"  # personalization reads the fold's curves from this setting's folder (docs/study.md 15)
def fold_controller_name(seed: int | None) -> str:
    """A fold model's controller file in its new-person folder: ``controller_seed<k>.npz`` per seed of a learned
    model, ``controller.npz`` for a baseline (one deterministic fit)."""
    return "controller.npz" if seed is None else f"controller_seed{int(seed)}.npz"


CURVES = "curves.npz"  # a fold's population curves at every grid task (seeds, T, 150, J), degrees


LOSO_STAGE = ("gaitlib.study.generalization",)  # the code a fold's result depends on


def loso_models(study: Study) -> tuple[str, ...]:
    return (*study.model_names, *BASELINES)


def check_models(model: str | list[str], study: Study) -> list[str]:
    """'all' (every learned model and the two baselines), one name, or a list of them."""
    names = list(loso_models(study)) if model in ("all", "", None) else (
        [model] if isinstance(model, str) else list(model))
    unknown = [m for m in names if m not in loso_models(study)]
    if unknown:
        raise ValueError(f"model={model!r}: unknown {unknown}; valid: 'all' or any of {', '.join(loso_models(study))}")
    return names


def setting_tasks(setting: str, study: Study) -> tuple[list[Task], list[Task]]:
    """(training tasks, test tasks) of a setting: the training tasks are Case 1's in both."""
    train = load_case(TRAINING_CASE, study)
    if check_setting(setting) == "new-person":
        return train, list(train)
    keys = {task_key(*t) for t in train}
    return train, [t for t in study.tasks if t not in keys]


@dataclass
class Fold:
    """One held-out subject: the N-1 subjects' targets and s's own mean curves (tasks, phase, joints)."""

    subject: str
    targets: Targets       # from the other N-1 subjects
    held_out: np.ndarray   # subject s's mean curve per task of ``targets.tasks`` (NaN where s lacks it)


def make_fold(gait: GaitData, subject: str, study: Study, curves: tuple[list[str], np.ndarray] | None = None) -> Fold:
    """The fold of ``subject``: targets from everyone else; the held-out curves after the same
    stepsout and outlier steps as the study's targets (outliers judged on all N subjects' strides)."""
    subjects, all_curves = curves if curves is not None else subject_curves(gait, study)
    targets = compute_targets(gait.without(subject), study)
    own = all_curves[subjects.index(subject)]
    order = [gait.tasks.index(t) for t in targets.tasks]
    return Fold(subject, targets, own[order])


def score_fold(fold: Fold, predictions: np.ndarray, tasks: list[Task], seed: int | None) -> pd.DataFrame:
    """errors.csv rows of one model in one fold: RMSE and max |error| (deg) against the held-out
    subject per task and joint, and the floor (the N-1 mean) scored the same way."""
    rows = [fold.targets.index(t) for t in tasks]
    truth, floor = fold.held_out[rows], fold.targets.mean[rows]
    error, floor_error = np.asarray(predictions) - truth, floor - truth
    frame = pd.DataFrame({
        "subject": fold.subject,
        "speed": np.repeat([t[0] for t in tasks], len(fold.targets.joints)),
        "incline": np.repeat([t[1] for t in tasks], len(fold.targets.joints)),
        "joint": np.tile(fold.targets.joints, len(tasks)),
        "seed": np.nan if seed is None else int(seed),
        "rmse": np.sqrt(np.mean(error ** 2, axis=1)).ravel(),
        "max_abs": np.max(np.abs(error), axis=1).ravel(),
        "floor_rmse": np.sqrt(np.mean(floor_error ** 2, axis=1)).ravel(),
        "floor_max_abs": np.max(np.abs(floor_error), axis=1).ravel(),
    })
    return frame[np.isfinite(frame["floor_rmse"])][LOSO_COLUMNS].reset_index(drop=True)


def _predict_learned(names: list[str], fold: Fold, train_tasks: list[Task], tasks: list[Task],
                     part: StudyPart, study: Study, label: str,
                     ) -> tuple[dict[tuple[str, int], np.ndarray], dict[str, float], dict[str, dict[int, dict]],
                                dict[tuple[str, int], tuple[dict, dict]]]:
    """{(model, seed): (tasks, phase, joints)} for the learned models asked for: each single model trained
    once per seed, its curves from its controller (not Keras' predict), each ensemble the mean of its members'
    curves; the seconds per model; each single model's convergence record per seed (docs/study.md 16); and
    {(model, seed): (spec, arrays)}, each one's controller file (an ensemble's averages its members)."""
    from gaitlib.deploy.controller_files import controller_of
    from gaitlib.evaluation.run_outputs import predict_tasks
    from gaitlib.models import ensemble_model
    from gaitlib.models.export import controller_content
    from gaitlib.models.training import configure_threads, set_seed

    from .progress import job_progress
    from .training import fit_model

    configure_threads(study.training_threads)
    singles = sorted({m for name in names for m in study.ensembles.get(name, (name,))},
                     key=list(study.model_names).index)
    arrays = training_arrays(fold.targets, train_tasks, study)
    predictions, seconds, convergence, trained, contents = {}, {}, {}, {}, {}
    progress, total = job_progress(), len(singles) * len(part.seeds)
    for number, name in enumerate(singles):
        start = time.perf_counter()
        for k, seed in enumerate(part.seeds):
            progress.training(number * len(part.seeds) + k, total, f"{name} seed {seed}")
            set_seed(seed)
            model, history = fit_model(name, "proposed", arrays, dict(part.training), seed, study,
                                       label=f"{label}{name} seed {seed} ", verbose=False)
            convergence.setdefault(name, {})[int(seed)] = history.attrs["convergence"]
            trained[name, seed] = model
            contents[name, seed] = controller_content(model, study, train_tasks=train_tasks)
            predictions[name, seed] = predict_tasks(controller_of(*contents[name, seed]), tasks, study)
        seconds[name] = round(time.perf_counter() - start, 1)
    progress.finished(total)
    for name in names:
        if name in study.ensembles:
            for seed in part.seeds:
                predictions[name, seed] = np.mean([predictions[m, seed] for m in study.ensembles[name]], axis=0)
                members = [trained[m, seed] for m in study.ensembles[name]]
                contents[name, seed] = controller_content(ensemble_model(name, members), study,
                                                          train_tasks=train_tasks)
            convergence[name] = {int(seed): {m: convergence[m][int(seed)] for m in study.ensembles[name]}
                                 for seed in part.seeds}
    return ({key: value for key, value in predictions.items() if key[0] in names}, seconds, convergence,
            {key: value for key, value in contents.items() if key[0] in names})


def _predict_baseline(name: str, fold: Fold, train_tasks: list[Task], tasks: list[Task],
                      study: Study) -> tuple[np.ndarray, dict[str, Any], tuple[dict, dict]]:
    """A baseline's curves at the fold's tasks from the controller it exports, as a learned model's are; its
    parameters; its controller file's (spec, arrays)."""
    from gaitlib.baselines import fit_baseline
    from gaitlib.baselines.export import baseline_controller_content
    from gaitlib.deploy.controller_files import controller_of
    from gaitlib.evaluation.run_outputs import predict_tasks

    model = fit_baseline(name, fold.targets, train_tasks, study)  # basis: orders by CV on these tasks
    content = baseline_controller_content(model, study, train_tasks=train_tasks)
    return predict_tasks(controller_of(*content), tasks, study), model.get_params(), content


@dataclass
class FoldModel:
    """What one model of a fold gives every later step, learned or baseline alike: its curves at the fold's tasks
    per seed (a baseline is one deterministic run, seed None), and what its params.yaml records of how it was made."""

    seeds: list[int | None]
    curves: np.ndarray  # (seeds, tasks, 150, joints) degrees
    record: dict[str, Any]
    timing: dict[str, Any] | None = None  # wall seconds, kept apart in timing.yaml: a refit fold's record is unchanged
    controllers: list[tuple[dict, dict]] = field(default_factory=list)  # per seed: its controller file's content


def fold_models(models: list[str], fold: Fold, train_tasks: list[Task], tasks: list[Task], profile: Profile,
                study: Study, label: str) -> dict[str, FoldModel]:
    """Every model asked for, fitted once on the fold's training tasks (the learned ones with the profile's LOSO
    part), as a ``FoldModel``."""
    part = profile.loso
    learned = [m for m in models if m not in BASELINES]
    predictions, seconds, convergence, contents = (
        _predict_learned(learned, fold, train_tasks, tasks, part, study, label) if learned else ({}, {}, {}, {}))
    found = {}
    for name in models:
        if name in BASELINES:
            pred, params, content = _predict_baseline(name, fold, train_tasks, tasks, study)
            found[name] = FoldModel([None], np.asarray(pred)[None], {"baseline_params": params},
                                    controllers=[content])
        else:
            record, timing = _without_wall_times(convergence.get(name) or {})
            found[name] = FoldModel(list(part.seeds), np.stack([predictions[name, seed] for seed in part.seeds]),
                                    {"profile": profile.name, "seeds": list(part.seeds),
                                     "training": dict(part.training), "convergence": record},
                                    {"seconds": seconds.get(name), "wall_s": timing},
                                    controllers=[contents[name, seed] for seed in part.seeds])
    return found


def _without_wall_times(convergence: dict[int, dict]) -> tuple[dict[int, dict], dict[int, Any]]:
    """A fold model's convergence record per seed without its wall times, and those apart (an ensemble's per
    member): the record goes in params.yaml, which a refit fold must reproduce byte for byte."""
    from gaitlib.models.recipe import without_wall_time

    record, wall = {}, {}
    for seed, entry in convergence.items():
        if "final_loss" in entry:  # one model's record
            record[seed], wall[seed] = without_wall_time(entry)
        else:  # an ensemble's: {member: record}
            split = {member: without_wall_time(member_record) for member, member_record in entry.items()}
            record[seed] = {member: kept for member, (kept, _) in split.items()}
            wall[seed] = {member: seconds for member, (_, seconds) in split.items()}
    return record, wall


def run_fold(output_dir: Path | str, gait: GaitData, subject: str, models: list[str], profile: Profile,
             study: Study, curves=None, record: dict[str, Any] | None = None,
             asked: list[str] | tuple[str, ...] = tuple(SETTINGS)) -> dict[tuple[str, str], pd.DataFrame]:
    """Train every model of one fold once, on Case 1's training tasks of the N-1 subjects; score it in each
    setting asked; write each (setting, model) fold folder; return its rows by (setting, model)."""
    asked = [check_setting(s) for s in asked]
    train_tasks = load_case(TRAINING_CASE, study)
    tasks = list(study.tasks)  # every grid task: the settings' test tasks and personalization's
    fold = make_fold(gait, subject, study, curves)
    label = f"[loso without {subject}] "
    print(f"{label}targets from {len(gait.subjects) - 1} subjects, {len(train_tasks)} training tasks (Case "
          f"{TRAINING_CASE}); one training per model and seed for {', '.join(SETTINGS[s] for s in asked)}",
          flush=True)
    fitted = fold_models(models, fold, train_tasks, tasks, profile, study, label)
    results = {}
    for setting in asked:
        test_tasks = setting_tasks(setting, study)[1]
        rows = [tasks.index(t) for t in test_tasks]
        for name, model in fitted.items():
            results[setting, name] = pd.concat([score_fold(fold, model.curves[k][rows], test_tasks, seed)
                                                for k, seed in enumerate(model.seeds)], ignore_index=True)
    for (setting, name), frame in results.items():  # written only once every model of the fold is done
        test_tasks = setting_tasks(setting, study)[1]
        model = fitted[name]
        with Staging(fold_dir(output_dir, setting, name, subject), checksums=True) as tmp:
            write_csv(frame, tmp / "errors.csv")
            if setting == PERSONAL_SETTING:  # what personalization needs, so that it never retrains a fold
                np.savez(tmp / CURVES, tasks=np.array(tasks, dtype=float), curves=model.curves,
                         seeds=np.array([0 if seed is None else seed for seed in model.seeds]),
                         train_tasks=np.array(train_tasks, dtype=float))
                for seed, content in zip(model.seeds, model.controllers):  # the estimation part's models
                    write_controller(tmp / fold_controller_name(seed), *content)
            write_yaml({"setting": SETTINGS[setting], "model": name, "held_out": subject,
                        "train_subjects": [s for s in gait.subjects if s != subject],
                        "train_tasks": [list(t) for t in train_tasks], "test_tasks": [list(t) for t in test_tasks],
                        "trained_for": [SETTINGS[s] for s in asked],  # one training serves these settings
                        **model.record,
                        **(record or {})}, tmp / "params.yaml")
            if model.timing is not None:
                write_yaml(model.timing, tmp / TIMING)
    return results


@dataclass
class LosoRun:
    settings: list[str]               # the settings run (folder names)
    subjects: list[str]
    errors: dict[tuple[str, str], pd.DataFrame]  # per (setting, model): the combined errors.csv (folds present)
    files: list[Path]


def check_settings(setting: str | list[str]) -> list[str]:
    """'all' (both settings, one job per held-out subject), one setting, or a list of them."""
    if setting in ("all", "", None):
        return list(SETTINGS)
    names = [setting] if isinstance(setting, str) else list(setting)
    return list(dict.fromkeys(check_setting(name) for name in names))


@writes_output_folder
def run_loso(data_path: str = "", output_dir: Path | str = "outputs", setting: str | list[str] = "all",
             model: str | list[str] = "all", profile: str = "quick", seeds: list[int] | None = None,
             subject: str | list[str] = "", overrides: dict[str, Any] | None = None) -> LosoRun:
    """Leave-one-subject-out for the models and settings asked for (``setting='all'``: both, from one
    training per model and fold): every fold (``subject=''``) or only the named held-out subject(s) (the
    batch runs one job per subject); then each model's combined errors.csv per setting."""
    from gaitlib.common.profile import parse_seeds
    from gaitlib.common.provenance import file_sha256, git_state, source_digest
    from gaitlib.common.runs import data_dir, resolve_data_path

    from .seed_reuse import _versions

    output_dir = resolve_path(output_dir)
    study = study_for(output_dir)
    asked = check_settings(setting)
    names = check_models(model, study)
    if any(name in BASELINES for name in names):
        from gaitlib.baselines import check_study_baseline_params
        from gaitlib.common.config import load_baseline_params

        check_study_baseline_params(load_baseline_params(study))  # as in the main study: no fixed basis orders
    # The LOSO part: the profile's training with its loso block on top, no search (a fold trains fixed values)
    checked = load_profile(profile, study, overrides)
    if seeds is not None:
        checked = dataclasses.replace(checked, loso=dataclasses.replace(
            checked.loso, seeds=tuple(parse_seeds(seeds, "seeds", "notebook/batch parameter"))))
    source = read_source(output_dir)
    gait = load_study_gait(output_dir, study)
    wanted = gait.subjects if subject in ("", None, []) else ([subject] if isinstance(subject, str) else list(subject))
    unknown = [s for s in wanted if s not in gait.subjects]
    if unknown:
        raise ValueError(f"subject={subject!r}: {unknown} not in the data ({', '.join(gait.subjects)})")
    record = {"data_path": resolve_data_path(data_path), "data_source": source["source"],
              "targets_sha256": file_sha256(data_dir(output_dir) / "targets.csv"),
              "gaitlib_source": source_digest(LOSO_STAGE), "git": git_state(), "versions": _versions(),
              "synthetic": bool(gait.synthetic)}
    curves = subject_curves(gait, study)
    for number, held_out in enumerate(wanted, 1):
        print(f"fold {number} of {len(wanted)}: {held_out} held out", flush=True)
        run_fold(output_dir, gait, held_out, names, checked, study, curves, record, asked)
    combined = {(setting, name): combine_loso(output_dir, setting, name, gait.subjects)
                for setting in asked for name in names}
    errors = {key: pd.read_csv(path) for key, path in combined.items() if path is not None}
    return LosoRun(asked, gait.subjects, errors, [f for f in combined.values() if f is not None])
