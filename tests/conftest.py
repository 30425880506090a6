"""Shared fixtures: a small HDF5 file in the real layout with known values, and a study-wide synthetic run."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

os.environ.setdefault("GAITLIB_KERNEL", "gaitlib")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
# No batch of the suites probes the machine for its first ETA (gaitlib.study.eta.machine_pace): nothing reads it
# there, and the probes cost a fresh folder's batch about 13 s; tests/test_progress.py tests the probes themselves.
os.environ.setdefault("GAITLIB_ETA_PROBES", "off")

REPO = Path(__file__).resolve().parent.parent
KERNEL = os.environ["GAITLIB_KERNEL"]


def _share_compiled_epochs() -> None:
    """The tests' own trainings reuse compiled epochs as the batch's jobs do (before TensorFlow starts)."""
    from gaitlib.common.cpu_pins import with_cpu_pins
    from gaitlib.common.xla_cache import with_xla_cache

    os.environ.update(with_xla_cache(with_cpu_pins(dict(os.environ))))  # and the batch's CPU pins, for child processes


_share_compiled_epochs()


def _fix_threads() -> None:
    """Training in this process (tests call train_run directly) uses the study's fixed thread count, as every
    notebook does; it must be set before TensorFlow's runtime starts, so here, at collection."""
    from gaitlib.common.config import load_study
    from gaitlib.models.training import configure_threads

    configure_threads(load_study().training_threads)


_fix_threads()


def write_notebook(path: Path, *sources: str) -> Path:
    """A notebook of code cells (the first tagged ``parameters``) on the plain python3 kernel: a made-up job."""
    import nbformat

    cells = [nbformat.v4.new_code_cell(source) for source in sources]
    cells[0].metadata["tags"] = ["parameters"]
    metadata = {"kernelspec": {"name": "python3", "language": "python", "display_name": "Python 3"},
                "language_info": {"name": "python"}}
    nbformat.write(nbformat.v4.new_notebook(cells=cells, metadata=metadata), path)
    return path


def write_matlab(group: h5py.Group, name: str, strides_by_samples: np.ndarray, transpose: bool = True):
    """Write strides x 150 as MATLAB v7.3 would: transposed on disk unless told otherwise."""
    data = np.asarray(strides_by_samples, dtype=float)
    group.create_dataset(name, data=data.T if transpose else data)


def write_empty(group: h5py.Group, name: str):
    dataset = group.create_dataset(name, data=np.array([1, 0], dtype=np.uint64))
    dataset.attrs["MATLAB_empty"] = np.uint8(1)


def make_small_file(path: Path, subjects: dict[str, dict[str, dict]], joints=("hip", "knee", "ankle"),
                    side="right", transpose=True) -> Path:
    """subjects[subject][trial] = {'strides': {joint: (n, 150) array}, 'stepsout': list | None | 'empty'}."""
    with h5py.File(path, "w") as handle:
        handle.create_group("Continuous")
        root = handle.create_group("Gaitcycle")
        for subject, trials in subjects.items():
            group = root.create_group(subject)
            group.create_dataset("subjectdetails", data=np.zeros((3, 1)))
            for trial, content in trials.items():
                tg = group.create_group(trial)
                for joint in joints:
                    write_matlab(tg, f"kinematics/jointangles/{side}/{joint}/x", content["strides"][joint], transpose)
                stepsout = content.get("stepsout")
                if stepsout == "empty":
                    write_empty(tg, f"stepsout/{side}")
                elif stepsout is not None:
                    tg.create_dataset(f"stepsout/{side}", data=np.array(stepsout, dtype=float)[:, None])
    return path


@pytest.fixture(scope="session")
def study():
    from gaitlib.common.config import load_study

    return load_study()


@pytest.fixture(scope="session")
def synthetic_outputs(tmp_path_factory, study):
    """One preprocessing run on the synthetic stand-in, shared by tests that only read it."""
    from gaitlib.study.preprocessing import preprocess

    output_dir = tmp_path_factory.mktemp("synthetic")
    result = preprocess("", output_dir, study.seed, study)
    return output_dir, result


@pytest.fixture
def outputs_copy(synthetic_outputs, tmp_path):
    """A private copy of the preprocessed output folder, for tests that write runs into it."""
    source, _ = synthetic_outputs
    target = tmp_path / "outputs"
    shutil.copytree(source / "data", target / "data", ignore=shutil.ignore_patterns("*.mat"))
    return target


# Tiers (`make test-fast` is pytest -m "not slow"): a test is slow when it uses a fixture of SLOW_FIXTURES, directly
# or through another fixture: one that runs a batch (``smoke_batch``, ``locohub_study``), trains Keras models in this
# process (``keras_training``), or starts the study's programs as child processes (``child_processes``: papermill
# kernels, batches, Dask workers, command lines).
# ``heavy_files``: it writes whole data sets or a whole study's run folders and figures (tens of seconds).
# Every other test is in the fast tier, whatever its module.
SLOW_FIXTURES = {"smoke_batch", "locohub_study", "keras_training", "child_processes", "heavy_files"}


@pytest.fixture(scope="session")
def keras_training():
    """Declares that the test trains (or runs Keras' own fit or predict on) models in this process: the slow tier.
    The thread count every training uses is fixed at collection (``_fix_threads``)."""
    return load_study_training_threads()


@pytest.fixture(scope="session")
def child_processes():
    """Declares that the test starts the study's programs as child processes (papermill kernels, batches, Dask
    workers, command lines), each of which imports its own libraries: the slow tier."""
    return KERNEL


@pytest.fixture(scope="session")
def heavy_files():
    """Declares that the test writes whole data sets, or a whole study's run folders and figures: the slow tier."""
    return True


def load_study_training_threads() -> int:
    from gaitlib.common.config import load_study

    return load_study().training_threads


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: runs papermill, a batch, a server or trains models (not in test-fast)")


# `make test` runs the suite on every core (pytest-xdist, --dist loadgroup): the tests that share a batch run in one
# worker, so that each batch is made once, not once per worker.
SHARED_BATCHES = ("smoke_batch", "locohub_study")


def pytest_collection_modifyitems(config, items):
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if SLOW_FIXTURES & fixtures:
            item.add_marker(pytest.mark.slow)
        shared = [name for name in SHARED_BATCHES if name in fixtures]
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared[0]))


def pytest_addoption(parser):
    """``--update-snapshots``: tests/test_snapshots.py rewrites tests/snapshots/ instead of comparing."""
    parser.addoption("--update-snapshots", action="store_true", default=False,
                     help="rewrite the regression snapshots under tests/snapshots/ instead of comparing with them")


def run_batch(output_dir, *args, timeout=900):
    """``python -m gaitlib.batch`` with the smoke profile on Case 1, as a user would run it; only the
    paper's part (``--only main``) unless ``args`` name the parts."""
    import subprocess
    import sys

    parts = [] if "--only" in args else ["--only", "main"]
    command = [sys.executable, "-m", "gaitlib.batch", "--profile", "smoke", "--cases", "1",
               "--output-dir", str(output_dir), "--kernel", KERNEL, *parts, *args]
    return subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def failed_logs(output_dir, result, lines: int = 40) -> str:
    """A batch's summary and the last lines of each failed job's log: what a CI failure needs to be read."""
    from pathlib import Path

    text = [result.stdout[-3000:], result.stderr[-2000:]]
    for line in result.stdout.splitlines():
        if line.startswith("FAILED ") and ", log " in line:
            log = Path(line.rsplit(", log ", 1)[1])
            tail = log.read_text().splitlines()[-lines:] if log.is_file() else ["(no log)"]
            text.append(f"--- {log.name}\n" + "\n".join(tail))
    return "\n".join(text)


def copy_outputs(source: Path, target: Path) -> Path:
    """A private copy of a shared batch's output folder, for a test that reruns or extends it: the copy's stamps
    are relative to it, so a batch on the copy skips what is done there, and the shared folder stays untouched."""
    shutil.copytree(source, target, symlinks=True, ignore=shutil.ignore_patterns("lock"))
    return target


@pytest.fixture(scope="session")
def smoke_batch(tmp_path_factory, child_processes):
    """One smoke batch shared by the batch, browser and cluster tests: dnn (all three losses) and gru on both
    cases with the smoke profile's 2 seeds, 2 jobs at a time, and a model that does not exist."""
    out = tmp_path_factory.mktemp("batch") / "outputs"
    first = run_batch(out, "--models", "dnn", "gru", "nosuchmodel", "--cases", "1", "2", "--jobs", "2")
    return out, first


LOCOHUB_NAME = "reznick_like_3x5"
LOCOHUB_INCLINES = [-10, -5, 0, 5, 10]
LOCOHUB_SUBJECT = "AB01"


class LocoHubStudy:
    """The smoke study's every part through the batch on a 3 x 5 grid read from the LocoHub format (docs/study.md 17):
    the GRU's main runs on both cases, its periodic ablation (docs/study.md 14), one LOSO fold with both settings
    (docs/study.md 13) and the personalization inside it (docs/study.md 15), the estimation part on the fold and on
    both cases (docs/estimation.md: a file without continuous walks, so an explicit empty result), then the report.
    One learned model (the DNN would add its loss ablation) and one fold keep it a smoke test."""

    ARGS = ("--models", "gru", "--cases", "1", "2", "--only", "main", "continuity", "loso", "personal", "estimation",
            "--loso-subjects", LOCOHUB_SUBJECT)

    def __init__(self, folder: Path, study):
        import pandas as pd

        from gaitlib.data import load_incline_experiment
        from gaitlib.data.locohub import read_locohub, write_locohub
        from gaitlib.data.synth import write_synthetic

        grid = study.with_grid(study.speeds, LOCOHUB_INCLINES)
        gait = load_incline_experiment(write_synthetic(folder / "standin.mat", grid), joints=study.joints)
        marked = write_locohub(gait, folder / "standin.parquet", study.joints)
        self.marked_synthetic = read_locohub(marked).synthetic
        self.data = folder / f"{LOCOHUB_NAME}.parquet"
        # without gaitlib's mark, as downloaded, and in the standard's current release, 2.0 (docs/study.md 17)
        from locohub_fixtures import release_2

        release_2(pd.read_parquet(marked)).to_parquet(self.data, index=False)
        self.out = folder / "out"
        self.first = self.batch(timeout=1800)

    def batch(self, timeout: int = 900, out: Path | None = None):
        """The study's batch again, on its own folder or on ``out`` (a copy of it, ``copy_outputs``)."""
        return run_batch(out or self.out, "--data-path", str(self.data), *self.ARGS, "--jobs", "2", timeout=timeout)


@pytest.fixture(scope="session")
def locohub_study(tmp_path_factory, study, child_processes):
    return LocoHubStudy(tmp_path_factory.mktemp("locohub_study"), study)


@pytest.fixture
def package_copy(tmp_path):
    """A copy of gaitlib to edit, and a function that appends a comment line to one of its modules."""
    from gaitlib.common.provenance import PACKAGE

    copy = tmp_path / "gaitlib"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))

    def touch(relative: str) -> None:
        path = copy / relative
        path.write_text(path.read_text() + "\n# a one-line change\n")

    return copy, touch
