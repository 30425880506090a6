"""What notebooks/01_preprocess runs: a data file (or the synthetic stand-in) to data/targets.csv."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gaitlib.common.config import (
    Study,
    grid_of_tasks,
    load_study,
)
from gaitlib.common.locks import writes_output_folder
from gaitlib.common.runs import (
    GRID_FILE,
    DataSource,
    data_dir,
    grid_record,
    write_csv,
    write_figure,
    write_json,
)
from gaitlib.data import GaitData, load_gait, load_incline_experiment
from gaitlib.data.preprocess import (
    Targets,
    compute_targets,
)
from gaitlib.evaluation.metrics import continuity_frame


def _format_of(data_path: str) -> dict[str, str]:
    """source.json's record of the data's format and data set name (docs/study.md 17)."""
    from gaitlib.data.locohub import FORMAT, dataset_name, is_locohub

    if not data_path:
        return {"format": "InclineExperiment.mat (synthetic stand-in)", "dataset": "synthetic stand-in"}
    if is_locohub(data_path):
        return {"format": FORMAT, "dataset": dataset_name(data_path)}
    return {"format": "InclineExperiment.mat", "dataset": Path(data_path).stem}


def subjects_per_task(gait: GaitData) -> dict[tuple[float, float], int]:
    """How many subjects recorded each (speed, incline) task of the data."""
    subjects: dict[tuple[float, float], set[str]] = {}
    for subject, speed, incline in gait.strides:
        subjects.setdefault((speed, incline), set()).add(subject)
    return {task: len(names) for task, names in subjects.items()}


def synthetic_path(output_dir: Path | str, data_seed: int) -> Path:
    return data_dir(output_dir) / f"InclineExperiment_synthetic_seed{data_seed}.mat"


def load_gait_data(data_path: str, output_dir: Path | str, study: Study, data_seed: int) -> GaitData:
    """The real file when a path is given, else the synthetic stand-in (written, then read back)."""
    if data_path:
        return load_gait(data_path, side=study.side, joints=study.joints)
    from gaitlib.data.synth import write_synthetic

    path = write_synthetic(synthetic_path(output_dir, data_seed), study, seed=data_seed)
    return load_incline_experiment(path, side=study.side, joints=study.joints)


@dataclass
class Preprocessed:
    gait: GaitData
    targets: Targets
    files: list[Path]


@writes_output_folder
def preprocess(data_path: str = "", output_dir: Path | str = "outputs", data_seed: int | None = None,
               study: Study | None = None) -> Preprocessed:
    """Write data/targets.csv, data/continuity.csv, data/source.json and figures F2 and the task overview
    (``data_seed``: the synthetic stand-in's seed, study.yaml's by default; no training seed is read here)."""
    from gaitlib.common.provenance import data_identity, git_state
    from gaitlib.common.runs import resolve_data_path, resolve_path
    from gaitlib.report import figures

    study = study or load_study()
    data_seed = study.seed if data_seed is None else int(data_seed)
    output_dir = resolve_path(output_dir)
    data_path = resolve_data_path(data_path)
    gait = load_gait_data(data_path, output_dir, study, data_seed)
    # The task grid is the data's (docs/study.md 17): the splits follow from it by the rules in params/cases.
    study = study.with_grid(*grid_of_tasks(subjects_per_task(gait), gait.source))
    formats = _format_of(data_path)
    grid = grid_record(study, formats["dataset"])
    targets = compute_targets(gait, study)
    targets.synthetic = DataSource(gait.synthetic, formats["dataset"])  # figures name the data set
    # Everything is computed before anything is written, so a failure leaves old outputs alone.
    f2 = figures.mean_se_figure(targets, (1.0, 0.0)) if (1.0, 0.0) in targets.tasks else None
    overview = figures.task_overview_figure(targets)
    out = data_dir(output_dir)
    figures = Path(output_dir) / "figures"
    files = [write_csv(targets.to_frame(), out / "targets.csv"),
             # the data's own stride-boundary gap: what a model's jump is measured against (docs/study.md 14)
             write_csv(continuity_frame(targets, targets.mean), out / "continuity.csv"),
             write_json({"synthetic": gait.synthetic, "data_path": str(data_path), "source": gait.source,
                         **formats, "side": study.side, "subjects": gait.subjects,
                         # a LocoHub file: its variant, phase grid, legs read and what was left out (docs/study.md 17)
                         **({"reading": gait.reading} if gait.reading else {}),
                         "seed": None if data_path else data_seed,
                         "data_file": (data_identity(data_path, Path(output_dir) / ".batch" / "data_hashes.json")
                                       if data_path else None),
                         "git": git_state()},
                        out / "source.json"),
             write_json(grid, out / GRID_FILE),
             write_figure(overview, figures / "tasks_overview.png")]
    if f2 is not None:
        files.append(write_figure(f2, figures / "F2_mean_se.png"))
    else:  # a grid without 1.0 m/s, 0 deg: an F2 left by other data in this folder is not this data's
        (figures / "F2_mean_se.png").unlink(missing_ok=True)
    return Preprocessed(gait, targets, files)



