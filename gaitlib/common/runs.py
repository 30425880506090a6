"""Where runs write (docs/study.md section 11), and writing so that a failed run loses nothing (the output folder's
lock, one writer at a time, is in ``locks``)."""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from .config import ParamsError, Study, case_number, load_study, splits, task_key
from .processes import alive

PROPOSED = "proposed"


def study_runs(study: Study, cases: list[int], models: list[str] | None = None) -> list[tuple[int, str, str]]:
    """(case, model, loss) of every trained run: each model with the proposed loss, and the DNN
    with every other loss (the paper's Table 8 ablation)."""
    models = list(study.model_names) if models is None else list(models)
    ablation = [("dnn", loss) for loss in study.losses if loss != PROPOSED] if "dnn" in models else []
    return [(case, model, loss) for case in cases for model, loss in [(m, PROPOSED) for m in models] + ablation]


REPO = Path(__file__).resolve().parents[2]
ERRORS_SEEDS = "errors_seeds.csv"


def resolve_path(path: Path | str) -> Path:
    """A relative path is taken from the repository root, the same for notebooks (whose kernel starts
    in notebooks/), papermill and the batch; an absolute path is used as it is."""
    path = Path(path).expanduser()
    return path if path.is_absolute() else REPO / path


def resolve_data_path(data_path: str | Path) -> str:
    """'' (the synthetic stand-in) stays ''; any other path is resolved like ``resolve_path``."""
    return str(resolve_path(data_path)) if str(data_path).strip() else ""


def data_dir(output_dir: Path | str) -> Path:
    return Path(output_dir) / "data"


PERIODIC_SUFFIX = "-periodic"


def run_folder_name(model: str, loss: str, encoding: str = "linear") -> str:
    """'dnn-proposed' for the paper's linear phase input; 'dnn-proposed-periodic' for sin/cos (docs/study.md 14)."""
    return f"{model}-{loss}" + (PERIODIC_SUFFIX if encoding == "periodic" else "")


def parse_run_folder(name: str) -> tuple[str, str, str] | None:
    """(model, loss, encoding) of a run folder name, or None if it is not one."""
    encoding = "periodic" if name.endswith(PERIODIC_SUFFIX) else "linear"
    stem = name.removesuffix(PERIODIC_SUFFIX)
    if "-" not in stem:
        return None
    model, loss = stem.rsplit("-", 1)
    return model, loss, encoding


def run_dir(output_dir: Path | str, case: int | str, model: str, loss: str, encoding: str = "linear") -> Path:
    """A model x loss x case: its seed folders, errors_seeds.csv and the job's executed notebook."""
    return Path(output_dir) / "runs" / f"case{case_number(case)}" / run_folder_name(model, loss, encoding)


def seed_dir(output_dir: Path | str, case: int | str, model: str, loss: str, seed: int,
             encoding: str = "linear") -> Path:
    """One trained seed: model, controller.npz, params.yaml, history, predictions, errors (section 11)."""
    return run_dir(output_dir, case, model, loss, encoding) / f"seed{int(seed)}"


BASELINE_NAMES = ("basis", "fsm", "interp")  # the paper's baselines (gaitlib.baselines fits them): baselines/<name>/
# What every run folder holds, a learned model's seed and a baseline alike (a seed adds its model and history)
RUN_FILES = ("controller.npz", "params.yaml", "predictions.csv", "errors.csv", "continuity.csv", "surface.csv")


def baseline_dir(output_dir: Path | str, case: int | str, name: str) -> Path:
    return Path(output_dir) / "baselines" / f"case{case_number(case)}" / name


# Leave one subject out (docs/study.md 13): loso/<setting>/<model>/ (errors.csv) and its fold folders <subject>/
LOSO_SETTINGS = {"new-person": "new person", "new-person-new-condition": "new person, new condition"}
LOSO_BASELINES = ("basis", "interp")


def check_setting(setting: str) -> str:
    """The setting's folder name: 'new person' or 'new-person' -> 'new-person'."""
    slug = str(setting).strip().lower().replace(",", "").replace(" ", "-")
    if slug not in LOSO_SETTINGS:
        raise ValueError(f"setting={setting!r}: valid settings are "
                         + ", ".join(f"{name!r} ({slug})" for slug, name in LOSO_SETTINGS.items()))
    return slug


def loso_dir(output_dir: Path | str, setting: str, model: str) -> Path:
    return Path(output_dir) / "loso" / check_setting(setting) / model


def fold_dir(output_dir: Path | str, setting: str, model: str, subject: str) -> Path:
    return loso_dir(output_dir, setting, model) / subject


# loso/<setting>/<model>/errors.csv and each fold's (docs/study.md 13)
LOSO_COLUMNS = ["subject", "speed", "incline", "joint", "seed", "rmse", "max_abs", "floor_rmse", "floor_max_abs"]


def combine_loso(output_dir: Path | str, setting: str, model: str, subjects: list[str] | None = None) -> Path | None:
    """loso/<setting>/<model>/errors.csv from its folds' errors.csv (``subjects``, default every fold folder
    present), under a lock so that parallel fold jobs each leave it complete; None, and the combined file
    removed, while no fold is done. The fold jobs write it, and the report rebuilds it from the folds, so a
    combined file edited or deleted by hand never reaches the report."""
    return combine_folds(loso_dir(output_dir, setting, model), LOSO_COLUMNS, subjects)


def combine_folds(folder: Path, columns: list[str], subjects: list[str] | None = None) -> Path | None:
    """<folder>/errors.csv from its fold folders' errors.csv (``subjects``, default every fold folder present),
    under a lock in the parent folder so that parallel fold jobs each leave it complete; None, and the combined
    file removed, while no fold is done."""
    folder.mkdir(parents=True, exist_ok=True)
    if subjects is None:
        subjects = sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    with open(folder.parent / ".combine.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            frames = [pd.read_csv(folder / s / "errors.csv") for s in subjects if (folder / s / "errors.csv").is_file()]
            if not frames:
                (folder / "errors.csv").unlink(missing_ok=True)
                return None
            return write_csv(pd.concat(frames, ignore_index=True)[columns], folder / "errors.csv")
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)



CHECKSUMS = "checksums.json"   # in a run folder: the sha256 of every file it was written with
TIMING = "timing.yaml"          # in a seed or LOSO fold folder: its wall seconds, not a result; no job or table
#                                 depends on its bytes, so a retrained seed or refit fold keeps its params.yaml
SET_ASIDE = "set-aside"         # under <output_dir>/.batch/: run folders changed since they were written, kept
SCRATCH_NAME = re.compile(r"^\..+\.(tmp|old)-[0-9a-f]{8}(\.[^/]*)?$")  # Staging's and write_atomic's scratch


def write_checksums(folder: Path | str) -> Path:
    """sha256 of every file a run folder holds, as written: a later change (by hand, a half copy) is then seen."""
    from .provenance import file_sha256

    folder = Path(folder)
    sums = {p.name: file_sha256(p) for p in sorted(folder.iterdir()) if p.is_file() and p.name != CHECKSUMS}
    (folder / CHECKSUMS).write_text(json.dumps(sums, indent=1))
    return folder / CHECKSUMS


def changed_files(folder: Path | str) -> list[str] | None:
    """The files of a run folder that differ from its ``checksums.json`` (changed, missing or added), [] when none
    does; None when it has no readable record (a folder from before the records, or none at all)."""
    from .provenance import file_sha256

    folder = Path(folder)
    try:
        sums = json.loads((folder / CHECKSUMS).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(sums, dict):
        return None
    present = {p.name for p in folder.iterdir() if p.is_file() and p.name != CHECKSUMS}
    changed = [name for name, sha in sums.items() if name not in present or file_sha256(folder / name) != sha]
    return sorted(changed + [name for name in present if name not in sums])


def set_aside(folder: Path, changed: list[str]) -> Path:
    """Move a run folder whose files changed since it was written to ``<output_dir>/.batch/set-aside/``: an edit by
    hand is kept, never silently overwritten (docs/reliability.md); the place it went."""
    root = next((p for p in folder.parents if (p / ".batch").is_dir()), folder.parent)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    target = root / ".batch" / SET_ASIDE / f"{stamp}-{uuid.uuid4().hex[:4]}" / folder.relative_to(root)
    target.parent.mkdir(parents=True, exist_ok=True)
    os.replace(folder, target)
    print(f"note: {folder} differs from the files it was written with ({', '.join(changed)}): "
          f"it is rebuilt, and the changed folder kept at {target}", flush=True)
    return target


def sweep_scratch(output_dir: Path | str) -> list[Path]:
    """Remove the scratch files and folders a killed writer left (``Staging``'s and ``write_atomic``'s, a dead
    batch's ``.batch/running-<pid>``); only the holder of the folder's lock may call it. The paths removed."""
    output_dir = Path(output_dir)
    found = [p for p in output_dir.rglob(".*") if SCRATCH_NAME.match(p.name)
             and SET_ASIDE not in p.relative_to(output_dir).parts]
    found = [p for p in found if not any(q in p.parents for q in found)]  # inside a removed folder: gone with it
    for pid_folder in (output_dir / ".batch").glob("running-*"):
        pid = pid_folder.name.removeprefix("running-")
        if pid.isdigit() and int(pid) != os.getpid() and not alive(int(pid)):
            found.append(pid_folder)
    for path in found:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    return found


class Staging:
    """A scratch folder beside ``final`` that replaces it only on ``commit()``.

    Use as ``with Staging(final) as tmp: ...`` and write into ``tmp``; an
    exception inside the block deletes the scratch folder and leaves ``final`` as it was. With
    ``checksums``, the folder records its files' digests (``checksums.json``) as it is committed. An old
    ``final`` whose files differ from its own record is set aside (``set_aside``), not deleted.
    """

    def __init__(self, final: Path | str, checksums: bool = False):
        self.final = Path(final)
        self.path = self.final.with_name(f".{self.final.name}.tmp-{uuid.uuid4().hex[:8]}")
        self.checksums = checksums

    def __enter__(self) -> Path:
        self.path.mkdir(parents=True)
        return self.path

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        try:
            self.commit()
        except BaseException:  # e.g. the disk filled while the record was written: the old folder stays
            shutil.rmtree(self.path, ignore_errors=True)
            raise

    def commit(self) -> None:
        if not self.path.exists():
            return
        if self.checksums:
            write_checksums(self.path)
        old = self.final.with_name(f".{self.final.name}.old-{uuid.uuid4().hex[:8]}")
        if self.final.exists():
            changed = changed_files(self.final)
            if changed:  # edited by hand or damaged since it was written: kept, and said so
                set_aside(self.final, changed)
            else:
                os.replace(self.final, old)
        os.replace(self.path, self.final)
        shutil.rmtree(old, ignore_errors=True)


def write_atomic(path: Path | str, write) -> Path:
    """Call ``write(tmp_path)``, then move the file into place; a failure leaves ``path`` untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_csv(frame: pd.DataFrame, path: Path | str) -> Path:
    return write_atomic(path, lambda tmp: frame.to_csv(tmp, index=False))


def write_figure(figure, path: Path | str, dpi: int = 110) -> Path:
    return write_atomic(path, lambda tmp: figure.savefig(tmp, dpi=dpi, bbox_inches="tight"))


def write_yaml(content: dict[str, Any], path: Path | str) -> Path:
    return write_atomic(path, lambda tmp: Path(tmp).write_text(yaml.safe_dump(content, sort_keys=False)))


def read_params(folder: Path | str) -> dict[str, Any] | None:
    """A run folder's params.yaml as a mapping; None when it is absent, unreadable or not a mapping."""
    path = Path(folder) / "params.yaml"
    try:
        content = yaml.safe_load(path.read_text()) if path.is_file() else None
    except (OSError, yaml.YAMLError):
        return None
    return content if isinstance(content, dict) else None


def write_json(content: dict[str, Any], path: Path | str) -> Path:
    return write_atomic(path, lambda tmp: Path(tmp).write_text(json.dumps(content, indent=2)))


def preprocessed_file(output_dir: Path | str, name: str) -> Path:
    """A file that notebooks/01_preprocess.ipynb writes; a clear error when it has not run."""
    path = data_dir(output_dir) / name
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found; run notebooks/01_preprocess.ipynb "
                                f"with output_dir={str(output_dir)!r} first")
    return path


def read_source(output_dir: Path | str) -> dict[str, Any]:
    """data/source.json: where the targets came from, and whether they are synthetic."""
    return json.loads(preprocessed_file(output_dir, "source.json").read_text())


class DataSource:
    """What results were made from, for their labels: truthy for the synthetic stand-in (every label then says
    SYNTHETIC DATA), and the data set's name, which labels of real data carry (docs/study.md 17)."""

    def __init__(self, synthetic: bool, dataset: str = ""):
        self.synthetic, self.dataset = bool(synthetic), str(dataset or "")

    def __bool__(self) -> bool:
        return self.synthetic

    def __eq__(self, other) -> bool:
        if isinstance(other, DataSource):
            return (self.synthetic, self.dataset) == (other.synthetic, other.dataset)
        return self.synthetic == other

    __hash__ = None

    def __repr__(self) -> str:
        return f"DataSource(synthetic={self.synthetic}, dataset={self.dataset!r})"


def data_source(output_dir: Path | str) -> DataSource:
    """The output folder's DataSource from data/source.json; without one, synthetic rather than pass as real."""
    try:
        source = read_source(output_dir)
    except FileNotFoundError:
        return DataSource(True, "synthetic stand-in")
    return DataSource(source.get("synthetic", True), source.get("dataset", ""))


GRID_FILE = "grid.json"  # data/grid.json: the data's task grid and every case's split (docs/study.md 17)


def study_for(output_dir: Path | str, study: Study | None = None) -> Study:
    """The study on the task grid of ``output_dir``'s data (its data/grid.json, written by preprocessing);
    the params' grid (the stand-in's, the Embry file's) when the folder has none yet."""
    study = study or load_study()
    path = data_dir(output_dir) / GRID_FILE
    if not path.is_file():
        return study
    try:
        grid = json.loads(path.read_text())
        return study.with_grid(grid["speeds_mps"], grid["inclines_deg"])
    except (ValueError, KeyError, TypeError) as err:
        raise ParamsError(f"{path}: not a task grid written by preprocessing ({err}); rerun "
                          "notebooks/01_preprocess.ipynb") from None


def grid_record(study: Study, dataset: str) -> dict[str, Any]:
    """What data/grid.json holds: the grid's axes and tasks, each case's training and test tasks, the
    calibration task of personalization (checked to lie on the grid), and the data set's name."""
    calibration = (study.personalization or {}).get("calibration_task")
    if calibration is not None and task_key(*calibration) not in set(study.tasks):
        raise ParamsError(f"{study.params_dir / 'study.yaml'}: personalization.calibration_task "
                          f"{list(calibration)} is not on the data's task grid (speeds {list(study.speeds)} m/s, "
                          f"inclines {list(study.inclines)} deg); choose one of its tasks (docs/study.md 15, 17)")
    as_lists = {case: {part: [list(t) for t in tasks] for part, tasks in split.items()}
                for case, split in splits(study).items()}
    return {"dataset": dataset, "speeds_mps": list(study.speeds), "inclines_deg": list(study.inclines),
            "n_tasks": len(study.tasks), "cases": as_lists,
            "calibration_task": None if calibration is None else list(task_key(*calibration))}
