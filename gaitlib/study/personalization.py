"""What notebooks/06_personalization runs: docs/study.md section 15's protocol inside each leave-one-subject-out fold.

For a held-out subject s: the population models are the LOSO fold's own, trained on Case 1's training tasks
of the other N-1 (its learned models at their first seed, basis and interpolation: their curves at every grid
task, ``curves.npz`` of the fold, so nothing is retrained); the training subjects are the other N-1, their own
mean curves and pooled stride SD; the calibration strides are k of s's kept strides at the calibration task
(``personalization`` in params/study.yaml), drawn without replacement, seeded, R draws per k. Every method of
``gaitlib.personalization`` is scored against s's own mean curve at each of the other tasks: RMSE over the
150 phase points and the largest absolute error per task and joint, with the population model's RMSE beside
and whether the population model trained on that task (``trained``).

Writes ``personal/<model>/<subject>/errors.csv`` (and ``params.yaml``) per fold and model, and
``personal/<model>/errors.csv`` over the folds present.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, Task, task_key
from gaitlib.common.locks import writes_output_folder
from gaitlib.common.runs import (
    Staging,
    combine_folds,
    fold_dir,
    resolve_path,
    study_for,
    write_csv,
    write_yaml,
)
from gaitlib.data import load_study_gait
from gaitlib.data.preprocess import kept_strides_of, pooled_stride_sd, subject_curves
from gaitlib.deploy.personal import CHOICES, recommended_method
from gaitlib.deploy.personal import personalize as personalize_curves

from .generalization import CURVES, PERSONAL_SETTING, check_models

PERSONAL_COLUMNS = ["subject", "model", "method", "k", "draw", "speed", "incline", "trained", "joint", "rmse",
                    "max_abs", "population_rmse"]  # trained: the population model trained on that task
PERSONAL_STAGE = ("gaitlib.study.personalization",)


def personal_dir(output_dir: Path | str, model: str) -> Path:
    return Path(output_dir) / "personal" / model


@dataclass(frozen=True)
class Protocol:
    calibration_task: Task
    strides: tuple          # k values: integers and 'all'
    draws: int


def protocol(study: Study) -> Protocol:
    """docs/study.md 15's settings from params/study.yaml ``personalization``; ValueError naming the key at fault."""
    where = f"{study.params_dir / 'study.yaml'}: personalization"
    block = study.personalization
    if not isinstance(block, dict) or {"calibration_task", "strides", "draws"} - set(block):
        raise ValueError(f"{where}: expected a mapping with calibration_task, strides and draws")
    task = block["calibration_task"]
    if not (isinstance(task, list) and len(task) == 2) or task_key(*task) not in study.tasks:
        raise ValueError(f"{where}.calibration_task={task!r}: not a task of the grid "
                         f"(speeds {list(study.speeds)}, inclines {list(study.inclines)})")
    strides = tuple(block["strides"])
    if not strides or any(k != "all" and (isinstance(k, bool) or not isinstance(k, int) or k < 1) for k in strides):
        raise ValueError(f"{where}.strides={block['strides']!r}: expected integers >= 1 and/or 'all'")
    if isinstance(block["draws"], bool) or not isinstance(block["draws"], int) or block["draws"] < 1:
        raise ValueError(f"{where}.draws={block['draws']!r}: expected an integer >= 1")
    return Protocol(task_key(*task), strides, int(block["draws"]))


def _population(output_dir: Path, model: str, subject: str, tasks: list[Task]) -> tuple[np.ndarray, set[Task]]:
    """The fold's population curves (T, J, 150) at ``tasks`` (its first seed's, from the LOSO fold's curves.npz)
    and the tasks it trained on."""
    path = fold_dir(output_dir, PERSONAL_SETTING, model, subject) / CURVES
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no population curves of {model} for the fold without {subject}; "
                                "run its leave-one-subject-out fold first (notebook 05, or --only loso)")
    with np.load(path) as saved:
        keys = [task_key(*t) for t in saved["tasks"]]
        curves = saved["curves"][0]                     # (T, 150, J), the first seed
        if "train_tasks" not in saved:
            raise ValueError(f"{path}: no train_tasks (written before a fold trained once for both settings); "
                             "rerun its leave-one-subject-out fold")
        trained = {task_key(*t) for t in saved["train_tasks"]}
    missing = [t for t in tasks if t not in keys]
    if missing:
        raise ValueError(f"{path}: lacks tasks {missing}")
    return np.transpose(curves[[keys.index(t) for t in tasks]], (0, 2, 1)), trained


def _draws(n: int, k: int | str, draws: int, seed: tuple[int, ...]) -> list[np.ndarray]:
    if k == "all":
        return [np.arange(n)]
    if k > n:
        return []
    rng = np.random.default_rng(list(seed))
    return [np.sort(rng.choice(n, size=k, replace=False)) for _ in range(draws)]


def personalize_fold(output_dir: Path, gait, subject: str, models: list[str], study: Study, setup: Protocol,
                     curves=None) -> tuple[dict[str, pd.DataFrame], dict[str, dict]]:
    """errors.csv rows per model for one held-out subject, and what each k's ``recommended`` chose."""
    subjects, all_curves = curves if curves is not None else subject_curves(gait, study)
    tasks = list(gait.tasks)
    own = all_curves[subjects.index(subject)]                                 # (T, 150, J)
    others = np.transpose(np.delete(all_curves, subjects.index(subject), axis=0), (0, 1, 3, 2))
    others = others[np.all(np.isfinite(others), axis=(1, 2, 3))]              # (S, T, J, 150)
    stride_sd = pooled_stride_sd(gait.without(subject), study)
    strides = np.transpose(kept_strides_of(gait, study, subject, setup.calibration_task), (0, 2, 1))  # (n, J, P)
    c = tasks.index(setup.calibration_task)
    scored = [t for t in range(len(tasks)) if t != c and np.all(np.isfinite(own[t]))]
    truth = np.transpose(own[scored], (0, 2, 1))                              # (T', J, P)
    joints, n_tasks = list(study.joints), len(scored)
    speed = np.repeat([tasks[t][0] for t in scored], len(joints))
    incline = np.repeat([tasks[t][1] for t in scored], len(joints))
    joint = np.tile(joints, n_tasks)
    results, chosen = {}, {}
    for name in models:
        population, trained = _population(output_dir, name, subject, tasks)
        seen = np.repeat([tasks[t] in trained for t in scored], len(joints))
        population_rmse = np.sqrt(np.mean((population[scored] - truth) ** 2, axis=-1)).ravel()
        rows, picks = [], {}
        for k in setup.strides:
            n_used = len(strides) if k == "all" else int(k)
            picks[str(k)] = recommended_method(population, others, c, stride_sd, n_used)
            for draw, pick in enumerate(_draws(len(strides), k, setup.draws,
                                               (study.seed, subjects.index(subject), n_used))):
                for method in CHOICES:
                    # recommended's choice depends on k, not on the strides drawn: made once per k, above
                    used = picks[str(k)] if method == "recommended" else method
                    person = personalize_curves(population, others, strides[pick], c, used, stride_sd=stride_sd)
                    error = person[scored] - truth
                    rows.append(pd.DataFrame({
                        "subject": subject, "model": name, "method": method, "k": str(k), "draw": draw,
                        "speed": speed, "incline": incline, "trained": seen, "joint": joint,
                        "rmse": np.sqrt(np.mean(error ** 2, axis=-1)).ravel(),
                        "max_abs": np.max(np.abs(error), axis=-1).ravel(), "population_rmse": population_rmse}))
        results[name] = pd.concat(rows, ignore_index=True)[PERSONAL_COLUMNS]
        chosen[name] = picks
    return results, chosen


def combine_personal(output_dir: Path | str, model: str) -> Path | None:
    """personal/<model>/errors.csv from its folds' errors.csv, under a lock (fold jobs run side by side)."""
    return combine_folds(personal_dir(output_dir, model), PERSONAL_COLUMNS)


@dataclass
class PersonalRun:
    subjects: list[str]
    errors: dict[str, pd.DataFrame]   # per model: the combined errors.csv (folds present)
    chosen: dict[str, dict[str, dict[str, str]]]  # subject -> model -> k -> the recommended method
    files: list[Path]


@writes_output_folder
def run_personal(data_path: str = "", output_dir: Path | str = "outputs", model: str | list[str] = "all",
                 subject: str | list[str] = "") -> PersonalRun:
    """docs/study.md 15 inside the LOSO folds of these subjects ('': every fold) for these models ('all': the
    seven learned models, basis and interpolation); then each model's combined errors.csv."""
    from gaitlib.common.provenance import file_sha256, git_state, source_digest
    from gaitlib.common.runs import data_dir, resolve_data_path

    output_dir = resolve_path(output_dir)
    study = study_for(output_dir)
    setup = protocol(study)
    names = check_models(model, study)
    gait = load_study_gait(output_dir, study)
    wanted = gait.subjects if subject in ("", None, []) else ([subject] if isinstance(subject, str) else list(subject))
    unknown = [s for s in wanted if s not in gait.subjects]
    if unknown:
        raise ValueError(f"subject={subject!r}: {unknown} not in the data ({', '.join(gait.subjects)})")
    record: dict[str, Any] = {
        "calibration_task": list(setup.calibration_task), "strides": [str(k) for k in setup.strides],
        "draws": setup.draws, "methods": list(CHOICES), "data_path": resolve_data_path(data_path),
        "targets_sha256": file_sha256(data_dir(output_dir) / "targets.csv"),
        "gaitlib_source": source_digest(PERSONAL_STAGE), "git": git_state(), "synthetic": bool(gait.synthetic)}
    curves = subject_curves(gait, study)
    chosen = {}
    for number, held_out in enumerate(wanted, 1):
        print(f"fold {number} of {len(wanted)}: {held_out} held out, calibration at "
              f"{setup.calibration_task[0]} m/s, {setup.calibration_task[1]} deg", flush=True)
        results, chosen[held_out] = personalize_fold(output_dir, gait, held_out, names, study, setup, curves)
        for name, frame in results.items():  # written only once every model of the fold is done
            with Staging(personal_dir(output_dir, name) / held_out, checksums=True) as tmp:
                write_csv(frame, tmp / "errors.csv")
                write_yaml({"model": name, "held_out": held_out, "population": f"loso/{PERSONAL_SETTING}/{name}/"
                            f"{held_out}/{CURVES} (first seed)", "recommended": chosen[held_out][name],
                            **record}, tmp / "params.yaml")
    files = {name: combine_personal(output_dir, name) for name in names}
    errors = {name: pd.read_csv(path) for name, path in files.items() if path is not None}
    return PersonalRun(gait.subjects, errors, chosen, [p for p in files.values() if p is not None])
