"""What notebooks/08_estimation runs: every model as the measurement model of the online estimator, on continuous
walks (docs/estimation.md; the filter and its scores: ``gaitlib.evaluation.estimation``).

* ``loso``, per held-out subject s: the leave-one-subject-out fold's models (``new-person``: trained on Case 1's
  training tasks of the other subjects; a learned model at each of the fold's seeds, basis and interpolation)
  estimate s's continuous walks (every walk of s in the file data/source.json names; a profile may take fewer);
  R from the fold's own training strides (the other subjects' at Case 1's training tasks).
* ``main``, per case: each main run's seeds (``runs/case<c>/<model>-proposed/seed<k>/controller.npz``) and the
  baselines basis and interpolation estimate every subject's constant walks at the case's test tasks
  (data/grid.json); R from every subject's strides at the case's training tasks.

Writes, per model, ``estimation/loso/<model>/<subject>/`` or ``estimation/case<c>/<model>/``: ``walks.csv`` (a row
per walk, seed and measurement set), ``subjects.csv`` (per subject), ``kidnap.csv`` (per kidnap trial),
``trace.csv`` (one walk's truth beside its estimate, for the figure) and ``params.yaml`` (R and Q per seed and
set, the settings, what was read). A data file without continuous walks (a LocoHub file) writes the same files,
empty, with ``result: no continuous walks in <file>``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from gaitlib.common.config import load_case, task_key
from gaitlib.common.locks import writes_output_folder
from gaitlib.common.runs import (
    ERRORS_SEEDS,
    GRID_FILE,
    LOSO_BASELINES,
    PROPOSED,
    Staging,
    baseline_dir,
    data_dir,
    fold_dir,
    read_source,
    resolve_path,
    run_dir,
    seed_dir,
    study_for,
    write_csv,
    write_yaml,
)
from gaitlib.evaluation import estimation as scores

from .generalization import PERSONAL_SETTING, TRAINING_CASE, check_models

ESTIMATION_STAGE = ("gaitlib.study.estimation",)
RESULT_FILES = ("walks.csv", "subjects.csv", "kidnap.csv", "trace.csv", "params.yaml")
KEYS = ["part", "model", "seed", "set"]
PARTS = ("loso", "main")
FOLD_CONTROLLER = re.compile(r"^controller(?:_seed(?P<seed>\d+))?\.npz$")  # a fold's: one, or one per seed
NO_WALKS = "no continuous walks in {file}"


def estimation_dir(output_dir: Path | str, part: str, model: str, subject: str = "") -> Path:
    """Where one model's results go: estimation/loso/<model>/<subject>/ or estimation/case<c>/<model>/."""
    root = Path(output_dir) / "estimation"
    return root / "loso" / model / subject if part == "loso" else root / part / model


def part_name(part: str, case: int | None) -> str:
    """'loso', or 'case<c>' for the main runs of case c (the ``part`` column of every result)."""
    if part not in PARTS:
        raise ValueError(f"part={part!r}: expected one of {', '.join(PARTS)}")
    if part == "main":
        if case is None or isinstance(case, bool) or not str(case).isdigit():
            raise ValueError(f"case={case!r}: the main part needs a case number (1, 2)")
        return f"case{int(case)}"
    return "loso"


def fold_controllers(output_dir: Path | str, model: str, subject: str) -> dict[int | None, Path]:
    """{seed: controller file} of a model's fold without ``subject`` (the ``new-person`` folder, whose training
    serves both settings): ``controller_seed<k>.npz`` per seed of a learned model, ``controller.npz`` for a
    baseline (seed None)."""
    folder = fold_dir(output_dir, PERSONAL_SETTING, model, subject)
    found: dict[int | None, Path] = {}
    for path in sorted(folder.glob("controller*.npz")) if folder.is_dir() else []:
        match = FOLD_CONTROLLER.match(path.name)
        if match:
            found[int(match["seed"]) if match["seed"] else None] = path
    if not found:
        raise FileNotFoundError(f"{folder}: no controller of {model} for the fold without {subject}; run its "
                                "leave-one-subject-out fold first (notebook 05, or --only loso)")
    return dict(sorted(found.items(), key=lambda item: -1 if item[0] is None else item[0]))


def main_controllers(output_dir: Path | str, case: int, model: str) -> dict[int | None, Path]:
    """{seed: controller file} of a main run (its seeds in errors_seeds.csv: those that finished) or a baseline."""
    if model in LOSO_BASELINES:
        path = baseline_dir(output_dir, case, model) / "controller.npz"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found; run the baselines of case {case} first (notebook 03)")
        return {None: path}
    gathered = run_dir(output_dir, case, model, PROPOSED) / ERRORS_SEEDS
    if not gathered.is_file():
        raise FileNotFoundError(f"{gathered}: not found; train case {case} {model}-{PROPOSED} first (notebook 02)")
    seeds = sorted({int(s) for s in pd.read_csv(gathered, usecols=["seed"])["seed"]})
    return {seed: seed_dir(output_dir, case, model, PROPOSED, seed) / "controller.npz" for seed in seeds}


def first_seeds(controllers: dict[int | None, Path], seeds: int | None) -> dict[int | None, Path]:
    """A profile's first ``seeds`` seeds of a learned model (None: all; a baseline's one file is kept)."""
    return controllers if seeds is None else dict(list(controllers.items())[:seeds])


def walks_file(output_dir: Path | str) -> str:
    """The data file the study read (data/source.json): the real file's continuous walks, or the stand-in's."""
    return str(read_source(output_dir)["source"])


def case_test_tasks(output_dir: Path | str, case: int) -> list[tuple[float, float]]:
    """The case's test tasks, as preprocessing recorded them (data/grid.json)."""
    path = data_dir(output_dir) / GRID_FILE
    grid = json.loads(path.read_text())
    if f"case{case}" not in grid.get("cases", {}):
        raise ValueError(f"{path}: no case{case} (cases: {', '.join(grid.get('cases', {}))})")
    return [task_key(*t) for t in grid["cases"][f"case{case}"]["test"]]


def select_walks(walks: list, sizes: scores.Sizes, tasks: list[tuple[float, float]] | None = None) -> list:
    """The walks a profile runs: per subject (the first ``sizes.subjects`` subjects), its first ``sizes.walks``
    walks, constant and ramped ones taking turns; with ``tasks``, only constant walks at those tasks."""
    if tasks is not None:
        wanted = set(tasks)
        walks = [w for w in walks if not w.ramped
                 and task_key(float(np.mean(w.speed_mps)), float(np.mean(w.incline_deg))) in wanted]
    subjects = sorted({w.subject for w in walks})[:sizes.subjects]
    chosen = []
    for subject in subjects:
        mine = scores.interleaved([w for w in walks if w.subject == subject])
        chosen += mine[:sizes.walks]
    return [scores.cut_walk(walk, sizes.samples) for walk in chosen]


@dataclass
class ModelResult:
    walks: pd.DataFrame
    subjects: pd.DataFrame
    kidnap: pd.DataFrame
    trace: pd.DataFrame
    noise: dict[str, dict[str, Any]]  # 'seed <k> <set>': its R and Q


def estimate_model(controllers: dict[int | None, Path], walks: list, strides, settings: scores.Settings,
                   sets: tuple[str, ...], trials: int, part: str, model: str) -> ModelResult:
    """Every seed's controller and measurement set over ``walks`` (one batch of filters each)."""
    from gaitlib.deploy.controller import load

    frames, kidnaps, traces, noise = [], [], [], {}
    shown = scores.shown_walk(walks)
    for number, (seed, path) in enumerate(controllers.items()):
        controller = load(path)  # in its own precision, as a device runs it
        for name in sets:
            joints = settings.measurement_sets[name]
            run = scores.run_filters(controller, joints, walks, strides, settings, trials)
            keys = {"part": part, "model": model, "seed": np.nan if seed is None else seed, "set": name}
            walk_rows, kidnap_rows = scores.score_run(run, settings)
            frames.append(walk_rows.assign(**keys))
            kidnaps.append(kidnap_rows.assign(**keys))
            if number == 0:
                traces.append(scores.trace_frame(run, shown).assign(**keys))
            noise[f"seed {seed} {name}"] = {
                "rows": list(run.rows), "R": [float(v) for v in run.measurement_r],
                "Q_per_s": [float(v) for v in run.process_q],
                "skipped": int(run.skipped.sum()), "covariance_resets": int(run.resets.sum())}
    walks_frame = pd.concat(frames, ignore_index=True)
    kidnap_frame = pd.concat(kidnaps, ignore_index=True)
    subjects = scores.subject_scores(walks_frame, kidnap_frame, settings, KEYS)
    return ModelResult(walks_frame[[*KEYS, *scores.WALK_COLUMNS]], subjects,
                       kidnap_frame[[*KEYS, *scores.kidnap_columns(settings)]],
                       pd.concat(traces, ignore_index=True)[[*KEYS, *scores.TRACE_COLUMNS]], noise)


def empty_result(settings: scores.Settings) -> ModelResult:
    """The files of a model with no walks to estimate: headers only."""
    return ModelResult(pd.DataFrame(columns=[*KEYS, *scores.WALK_COLUMNS]),
                       pd.DataFrame(columns=scores.subject_columns(settings, KEYS)),
                       pd.DataFrame(columns=[*KEYS, *scores.kidnap_columns(settings)]),
                       pd.DataFrame(columns=[*KEYS, *scores.TRACE_COLUMNS]), {})


def write_result(folder: Path, result: ModelResult, record: dict[str, Any]) -> list[Path]:
    """One model's files, all or none (``Staging``)."""
    with Staging(folder, checksums=True) as tmp:
        write_csv(result.walks, tmp / "walks.csv")
        write_csv(result.subjects, tmp / "subjects.csv")
        write_csv(result.kidnap, tmp / "kidnap.csv")
        write_csv(result.trace, tmp / "trace.csv")
        write_yaml({**record, "noise": result.noise}, tmp / "params.yaml")
    return [folder / name for name in RESULT_FILES]


def has_continuous_walks(path: str) -> tuple[bool, str]:
    """Whether the data file holds continuous walks, and if not, the result to write instead."""
    from gaitlib.data.continuous import has_walks

    if Path(path).is_dir() or not Path(path).is_file():  # a LocoHub folder, or a file that is gone
        return False, NO_WALKS.format(file=path)
    return (True, "") if has_walks(path) else (False, NO_WALKS.format(file=path))


@dataclass
class EstimationRun:
    part: str
    results: dict[tuple[str, str], str]   # (model, subject or '') -> what was done
    files: list[Path]


@writes_output_folder
def run_estimation(data_path: str = "", output_dir: Path | str = "outputs", part: str = "loso",
                   subject: str | list[str] = "", case: int | None = None, model: str | list[str] = "all",
                   profile: str = "quick") -> EstimationRun:
    """The estimation part for the LOSO folds of these subjects ('': every fold, the profile's first
    ``subjects``) or for the main runs of one case, for these models ('all': the seven learned models, basis and
    interpolation)."""
    from gaitlib.common.provenance import git_state, source_digest
    from gaitlib.common.runs import resolve_data_path
    from gaitlib.data import load_study_gait
    from gaitlib.data.continuous import load_walks

    output_dir = resolve_path(output_dir)
    study = study_for(output_dir)
    settings = scores.load_settings(study.params_dir)
    sizes = settings.sizes(profile)
    name = part_name(part, case)
    names = check_models(model, study)
    source = walks_file(output_dir)
    record: dict[str, Any] = {
        "part": name, "profile": profile, "sizes": {"subjects": sizes.subjects or "all", "walks": sizes.walks or "all",
                                                     "kidnap_trials": sizes.kidnap_trials,
                                                     "measurement_sets": list(sizes.measurement_sets)},
        "walks_file": source, "data_path": resolve_data_path(data_path), "settings": settings.record(),
        "gaitlib_source": source_digest(ESTIMATION_STAGE), "git": git_state()}
    found, why = has_continuous_walks(source)
    subjects = _subjects(output_dir, name, subject, sizes)
    results, files = {}, []
    if not found:
        print(f"{why}: nothing to estimate", flush=True)
        for model_name in names:
            for held_out in subjects:
                folder = estimation_dir(output_dir, name, model_name, held_out)
                files += write_result(folder, empty_result(settings), {**record, "model": model_name,
                                                                       "held_out": held_out or None, "result": why})
                results[model_name, held_out] = why
        return EstimationRun(name, results, files)
    gait = load_study_gait(output_dir, study)
    if part == "loso":
        train_tasks = load_case(TRAINING_CASE, study)
        for number, held_out in enumerate(subjects, 1):
            walks = select_walks(load_walks(source, side=study.side, joints=study.joints, subjects=[held_out]), sizes)
            strides = scores.training_strides(gait, [s for s in gait.subjects if s != held_out], train_tasks,
                                              study.joints)
            print(f"fold {number} of {len(subjects)}: {held_out} held out, {len(walks)} walk(s)", flush=True)
            for model_name in names:
                controllers = first_seeds(fold_controllers(output_dir, model_name, held_out), sizes.seeds)
                result = _estimate(controllers, walks, strides, settings, sizes, name, model_name)
                files += write_result(estimation_dir(output_dir, name, model_name, held_out), result, {
                    **record, "model": model_name, "held_out": held_out, "controllers": _relative(controllers,
                                                                                                  output_dir),
                    "walks": len(walks), "result": _said(walks, held_out)})
                results[model_name, held_out] = _said(walks, held_out)
        return EstimationRun(name, results, files)
    tasks = case_test_tasks(output_dir, int(case))
    walks = select_walks(load_walks(source, side=study.side, joints=study.joints), sizes, tasks)
    strides = scores.training_strides(gait, gait.subjects, load_case(int(case), study), study.joints)
    print(f"{name}: {len(walks)} constant walk(s) at its {len(tasks)} test tasks", flush=True)
    for model_name in names:
        controllers = first_seeds(main_controllers(output_dir, int(case), model_name), sizes.seeds)
        result = _estimate(controllers, walks, strides, settings, sizes, name, model_name)
        files += write_result(estimation_dir(output_dir, name, model_name), result, {
            **record, "model": model_name, "case": int(case), "test_tasks": [list(t) for t in tasks],
            "controllers": _relative(controllers, output_dir), "walks": len(walks), "result": _said(walks, "")})
        results[model_name, ""] = _said(walks, "")
    return EstimationRun(name, results, files)


def _estimate(controllers, walks, strides, settings, sizes, part: str, model: str) -> ModelResult:
    if not walks:
        return empty_result(settings)
    return estimate_model(controllers, walks, strides, settings, sizes.measurement_sets, sizes.kidnap_trials, part,
                          model)


def _said(walks: list, subject: str) -> str:
    if walks:
        return f"estimated {len(walks)} walk(s)"
    return f"no continuous walks of {subject}" if subject else "no constant walk at a test task"


def _relative(controllers: dict[int | None, Path], output_dir: Path) -> dict[str, str]:
    return {str(seed): Path(path).relative_to(output_dir).as_posix() for seed, path in controllers.items()}


def _subjects(output_dir: Path, part: str, subject: str | list[str], sizes: scores.Sizes) -> list[str]:
    """The held-out subjects of a LOSO run ('': the data's first ``sizes.subjects``); [''] for a main run."""
    if part != "loso":
        return [""]
    known = list(read_source(output_dir).get("subjects") or [])
    if subject in ("", None, []):
        return known[:sizes.subjects]
    wanted = [subject] if isinstance(subject, str) else list(subject)
    unknown = [s for s in wanted if known and s not in known]
    if unknown:
        raise ValueError(f"subject={subject!r}: {unknown} not in the data ({', '.join(known)})")
    return wanted
