"""A change reruns exactly what it affects: code digests per stage from the import graph, params digests of what a
job reads, paths relative to the repository or the output folder, and no parallelism setting in a fingerprint."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from gaitlib.common.provenance import PACKAGE, files_digest, module_closure, notebook_modules, source_digest

from conftest import KERNEL, REPO, copy_outputs

TRAINING = ("gaitlib.study.training",)
LOSO = ("gaitlib.study.generalization",)
REPORT = ("gaitlib.report.html",)


def digests(package: Path) -> dict[str, str]:
    return {name: source_digest.__wrapped__(roots, package) for name, roots in
            (("training", TRAINING), ("loso", LOSO), ("report", REPORT))}


def test_a_copy_has_the_same_digests(package_copy):
    copy, _ = package_copy
    assert digests(copy) == digests(PACKAGE)  # relative paths: moving the checkout changes nothing


@pytest.mark.parametrize("module, changed", [
    ("report/html.py", {"report"}),                        # the report's code: only the report
    ("report/results.py", {"report"}),
    ("models/training.py", {"training", "loso"}),          # training code: training and what trains (LOSO)
    ("models/architectures.py", {"training", "loso"}),
    ("study/generalization.py", {"loso"}),                 # a LOSO-only module: only LOSO
    ("evaluation/claims.py", {"report"}),
    ("deploy/controller.py", {"training", "loso", "report"}),
])
def test_a_change_reaches_exactly_the_stages_that_import_it(package_copy, module, changed):
    copy, touch = package_copy
    before = digests(copy)
    touch(module)
    after = digests(copy)
    assert {name for name in before if before[name] != after[name]} == changed


def test_training_stage_leaves_report_code_out():
    names = {path.relative_to(PACKAGE).as_posix() for path in module_closure(TRAINING)}
    assert "study/training.py" in names and "models/fastfit.py" in names and "models/tuning.py" in names
    assert not {"report/html.py", "report/results.py", "report/figures.py", "report/report_figures.py",
                "report/figure_files.py", "evaluation/claims.py"} & names


def test_notebooks_name_their_stage():
    assert "gaitlib.study.training" in notebook_modules(REPO / "notebooks" / "02_train.ipynb")
    assert "gaitlib.report.html" in notebook_modules(REPO / "notebooks" / "04_report.ipynb")
    assert "gaitlib.study.generalization" in notebook_modules(REPO / "notebooks" / "05_generalization.ipynb")


STAGE_NOTEBOOKS = ("01_preprocess", "02_train", "03_baselines", "05_generalization", "06_personalization")
NOTEBOOKS = (*STAGE_NOTEBOOKS, "04_report")
CAPTIONS = "report/figure_files.py"  # the report's figures as files: which runs, their captions, the PNGs
REPORT_ONLY = {CAPTIONS, "report/report_figures.py", "report/html.py", "report/results.py", "evaluation/claims.py",
               "evaluation/study_tables.py", "evaluation/paper_tables.py", "evaluation/comparisons.py"}


def notebook_closure(notebook: str, package: Path = PACKAGE) -> set[str]:
    """The files of a notebook's code digest (what its jobs' stamps hash), relative to the package."""
    roots = notebook_modules(REPO / "notebooks" / f"{notebook}.ipynb", package)
    return {path.relative_to(package).as_posix() for path in module_closure(roots, package)}


@pytest.mark.parametrize("notebook", STAGE_NOTEBOOKS)
def test_stage_notebooks_leave_the_reports_figures_captions_tables_and_claims_out(notebook):
    assert "F7: a continuous walk" in (PACKAGE / CAPTIONS).read_text()  # the captions are where this test looks
    assert not REPORT_ONLY & notebook_closure(notebook)


def test_training_notebook_has_its_own_figures_E_and_the_controller_it_exports():
    names = notebook_closure("02_train")
    assert {"study/training.py", "evaluation/e_statistic.py", "report/figures.py", "deploy/controller.py"} <= names
    assert "report/figure_files.py" not in names and "report/report_figures.py" not in names


@pytest.mark.parametrize("module, changed", [
    (CAPTIONS, {"04_report"}),                                       # a caption of the report's figures
    ("report/report_figures.py", {"04_report"}),                     # a figure only the report draws
    ("evaluation/claims.py", {"04_report"}),
    ("report/figures.py", {"01_preprocess", "02_train", "03_baselines", "05_generalization", "04_report"}),
    ("deploy/controller.py", set(NOTEBOOKS)),                        # every stage exports or reads controllers
])
def test_a_change_reruns_exactly_the_notebooks_that_import_it(package_copy, module, changed):
    copy, touch = package_copy

    def notebook_digests() -> dict[str, str]:
        return {name: source_digest.__wrapped__(notebook_modules(REPO / "notebooks" / f"{name}.ipynb", copy), copy)
                for name in NOTEBOOKS}

    before = notebook_digests()
    touch(module)
    after = notebook_digests()
    assert {name for name in NOTEBOOKS if before[name] != after[name]} == changed


def test_files_digest_is_relative_to_its_root(tmp_path):
    for folder in ("a", "b"):
        (tmp_path / folder / "data").mkdir(parents=True)
        (tmp_path / folder / "data" / "targets.csv").write_text("x\n1\n")
    one = files_digest([tmp_path / "a" / "data" / "targets.csv"], root=tmp_path / "a")
    assert one == files_digest([tmp_path / "b" / "data" / "targets.csv"], root=tmp_path / "b")
    (tmp_path / "b" / "data" / "targets.csv").write_text("x\n2\n")
    assert one != files_digest([tmp_path / "b" / "data" / "targets.csv"], root=tmp_path / "b")


def test_fingerprint_leaves_out_parallelism_and_has_keras_tuner():
    from gaitlib.study.seed_reuse import fingerprint

    base = {"case": 1, "model": "dnn", "training": {"epochs": 2, "search_workers": 0}}
    assert fingerprint(base) == fingerprint({**base, "training": {"epochs": 2, "search_workers": 4}})
    assert fingerprint(base) != fingerprint({**base, "training": {"epochs": 3, "search_workers": 0}})


def test_versions_include_keras_tuner():
    from gaitlib.study.seed_reuse import _versions

    assert _versions()["keras_tuner"]


def test_batch_params_digest_reads_only_the_jobs_profile(tmp_path):
    from gaitlib.common.config import load_study
    from gaitlib.study.stamps import Stamps

    stamps = Stamps(tmp_path / "out", load_study())
    smoke = stamps.params_digest("smoke")
    assert smoke != stamps.params_digest("quick") and smoke != stamps.params_digest(None)
    assert "search_workers" not in json.loads(smoke)["profile"]


def _repository_copy(target: Path) -> Path:
    for name in ("gaitlib", "notebooks", "params"):
        shutil.copytree(REPO / name, target / name, ignore=shutil.ignore_patterns("__pycache__", ".ipynb_checkpoints"))
    return target


SMOKE_ARGS = ("--models", "dnn", "gru", "nosuchmodel", "--cases", "1", "2", "--jobs", "2")  # conftest's smoke_batch


def _batch(repo: Path, output_dir: Path) -> tuple[subprocess.CompletedProcess, list[str]]:
    """The shared smoke batch's command (conftest ``smoke_batch``: its one failing job, an unknown model, fails
    again), run from ``repo``; with the names of the jobs that ran and succeeded."""
    command = [sys.executable, "-m", "gaitlib.batch", "--profile", "smoke", "--only", "main", "--output-dir",
               str(output_dir), "--kernel", KERNEL, *SMOKE_ARGS]
    env = {**os.environ, "PYTHONPATH": f"{repo}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    done = subprocess.run(command, cwd=repo, capture_output=True, text=True, timeout=1800, env=env)
    failed = [line for line in done.stdout.splitlines() if line.startswith("FAILED ")]
    assert all("nosuchmodel" in line for line in failed), done.stdout + done.stderr
    ran = [line.split(" in ")[0].split("ok", 1)[1].strip() for line in done.stdout.splitlines()
           if line.strip().startswith("ok ")]
    return done, ran


def test_moving_the_checkout_and_the_outputs_reruns_nothing_and_a_report_fix_reruns_only_the_report(
        smoke_batch, tmp_path):
    """The shared smoke batch, its output folder copied elsewhere and run from a copy of the repository: nothing
    reruns. Then a one-line change to the report code: the report alone reruns, no errors.csv is rewritten,
    index.html is."""
    first_out = smoke_batch[0]
    out = copy_outputs(first_out, tmp_path / "moved" / "outputs")
    repo = _repository_copy(tmp_path / "moved" / "repo")
    moved, ran = _batch(repo, out)
    assert ran == [], moved.stdout + moved.stderr
    errors = sorted(out.glob("runs/case*/*/seed*/errors.csv")) + sorted(out.glob("baselines/case*/*/errors.csv"))
    assert len(errors) == 2 * (4 * 2 + 3)  # per case: the DNN's 3 losses and the GRU, 2 seeds each; 3 baselines
    before = {path: path.stat().st_mtime_ns for path in errors}
    index = out / "reports" / "index.html"
    index_before = index.stat().st_mtime_ns
    html = repo / "gaitlib" / "report" / "html.py"
    html.write_text(html.read_text() + "\n# a one-line change to the report code\n")
    fixed, ran = _batch(repo, out)
    assert ran == ["report"], fixed.stdout + fixed.stderr
    assert "gaitlib source changed" in fixed.stdout
    assert {path: path.stat().st_mtime_ns for path in errors} == before  # no errors.csv rewritten
    assert index.stat().st_mtime_ns > index_before                     # index.html is
    pd.testing.assert_frame_equal(pd.read_csv(out / "tables" / "E_summary.csv"),
                                  pd.read_csv(first_out / "tables" / "E_summary.csv"))
    # What none of these jobs reads: another profile's file, the parallelism setting of their own, a LOSO-only
    # module (this batch has no LOSO job). Nothing reruns.
    smoke = repo / "params" / "profiles" / "smoke.yaml"
    (smoke.parent / "another.yaml").write_text(smoke.read_text())
    smoke.write_text(smoke.read_text().replace("search_workers: 0", "search_workers: 3"))
    loso = repo / "gaitlib" / "study" / "generalization.py"
    loso.write_text(loso.read_text() + "\n# a one-line change to a LOSO-only module\n")
    untouched, ran = _batch(repo, out)
    assert ran == [], untouched.stdout + untouched.stderr
