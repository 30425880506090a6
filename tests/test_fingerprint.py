"""A seed's fingerprint holds only what decides its numbers (issue 42): the code that only reports (a job's progress
file, the batch's progress line: ``provenance.REPORTING_ONLY``) is in no stage's code digest, so an edit to it retrains
no seed, refits no fold and reruns no job, while an edit to the training code still does."""

from __future__ import annotations

import pytest

from gaitlib.common.provenance import PACKAGE, files_digest, module_closure, notebook_modules, source_digest
from gaitlib.study.generalization import LOSO_STAGE
from gaitlib.study.personalization import PERSONAL_STAGE
from gaitlib.study.seed_reuse import fingerprint
from gaitlib.study.training import TRAINING_STAGE

from conftest import REPO

REPORTERS = ("study/progress.py", "study/progress_line.py")  # report a job's progress; decide no number
STAGES = {"training": TRAINING_STAGE, "loso": LOSO_STAGE, "personal": PERSONAL_STAGE}  # each one's gaitlib_source
TRAINING_NOTEBOOKS = ("02_train", "05_generalization", "06_personalization")  # the jobs that train


def _closure(roots: tuple[str, ...], package=PACKAGE) -> set[str]:
    return {path.relative_to(package).as_posix() for path in module_closure(roots, package)}


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_no_stage_digest_holds_the_progress_reporter(stage):
    names = _closure(STAGES[stage])
    assert "study/training.py" in names and "models/fastfit.py" in names  # every stage trains
    assert not set(REPORTERS) & names, sorted(set(REPORTERS) & names)


@pytest.mark.parametrize("notebook", TRAINING_NOTEBOOKS)
def test_no_training_jobs_stamp_holds_the_progress_reporter(notebook):
    names = _closure(notebook_modules(REPO / "notebooks" / f"{notebook}.ipynb"))
    assert "study/training.py" in names
    assert not set(REPORTERS) & names, sorted(set(REPORTERS) & names)


def _seed_fingerprint(package) -> dict:
    """A seed's fingerprint as ``train_run`` makes it, its ``gaitlib_source`` that of the training stage in
    ``package``; the other entries fixed."""
    params = {"case": 1, "model": "gru", "loss": "proposed", "phase_encoding": "linear", "profile": "smoke",
              "seed": 1, "training": {"epochs": 2}, "train_tasks": [[0.8, 0]], "study_params": "p",
              "targets_sha256": "t", "versions": {"python": "3"},
              "gaitlib_source": source_digest.__wrapped__(TRAINING_STAGE, package)}
    return fingerprint(params)


def _digests(package) -> dict[str, str]:
    """Every training stage's code digest (a seed's, a LOSO fold's, a personalization's) and the code part of the
    stamp of every job that trains, for the package at ``package``."""
    found = {stage: source_digest.__wrapped__(roots, package) for stage, roots in STAGES.items()}
    for notebook in TRAINING_NOTEBOOKS:
        roots = notebook_modules(REPO / "notebooks" / f"{notebook}.ipynb", package)
        found[notebook] = source_digest.__wrapped__(roots, package)
    return found


def test_an_edit_to_the_reporter_retrains_no_seed_and_an_edit_to_training_code_does(package_copy):
    copy, touch = package_copy
    seed, digests = _seed_fingerprint(copy), _digests(copy)
    reporters = files_digest([copy / name for name in REPORTERS], root=copy)
    for name in REPORTERS:
        touch(name)
    assert files_digest([copy / name for name in REPORTERS], root=copy) != reporters  # the reporter did change
    assert _seed_fingerprint(copy) == seed
    assert _digests(copy) == digests
    touch("models/fastfit.py")  # what decides a seed's numbers: every fingerprint and stamp changes
    assert _seed_fingerprint(copy)["gaitlib_source"] != seed["gaitlib_source"]
    changed = _digests(copy)
    assert {name for name in digests if digests[name] == changed[name]} == set()
