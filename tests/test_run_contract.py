"""The run-folder contract, one test over every model and baseline: each run folder (a learned model's seed, a
baseline's folder) holds the same files with the same columns, and its ``controller.npz``, read through
``evaluation.run_models`` as every consumer reads it, gives that folder's predictions, errors, stride-boundary
jumps and surface again."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
import yaml

from gaitlib.common.runs import BASELINE_NAMES, RUN_FILES
from gaitlib.data.preprocess import SURFACE_SPEED
from gaitlib.evaluation.metrics import CONTINUITY_COLUMNS, ERROR_COLUMNS, continuity_frame, errors_frame
from gaitlib.models.architectures import ENSEMBLES, MODEL_NAMES, SINGLE_MODELS

pytestmark = pytest.mark.xdist_group("run_contract")  # one worker trains the runs once for every case below

RUNS = ([(model, "proposed") for model in MODEL_NAMES] + [("dnn", "mae"), ("dnn", "mse")]
        + [(name, "") for name in BASELINE_NAMES])
TINY = {"epochs": 1}  # the contract is about the files, not the fit
CV_GRID = {"cv": {"fourier_order": [2, 3], "speed_degree": [0, 1], "incline_degree": [1, 3], "tolerance": 0.005}}


@pytest.fixture(scope="module")
def every_run(synthetic_outputs, tmp_path_factory, study, keras_training):
    """Case 1 of a study with every model (one seed, one epoch; the DNN with every loss) and every baseline."""
    from gaitlib.evaluation.run_models import find_run_models
    from gaitlib.study.baseline_runs import run_baselines
    from gaitlib.study.training import train_run

    source, _ = synthetic_outputs
    out = tmp_path_factory.mktemp("contract") / "outputs"
    shutil.copytree(source / "data", out / "data", ignore=shutil.ignore_patterns("*.mat"))
    for model, loss in RUNS:
        if loss and model in SINGLE_MODELS:
            train_run(output_dir=out, model=model, loss=loss, profile="smoke", seeds=[1], overrides=TINY)
    for model in ENSEMBLES:
        train_run(output_dir=out, model=model, profile="smoke", seeds=[1], overrides=TINY)
    run_baselines(out, 1, study, params=CV_GRID)
    return out, {(run.model, run.loss): run for run in find_run_models(out)}


@pytest.mark.parametrize("model, loss", RUNS, ids=[f"{m}-{loss}" if loss else m for m, loss in RUNS])
def test_every_run_folder_keeps_the_contract(every_run, study, model, loss):
    from gaitlib.data.preprocess import load_targets

    out, runs = every_run
    run = runs[(model, loss)]
    assert run.kind == ("model" if loss else "baseline") and run.case == 1
    folder = run.controller_files[0].parent
    assert all((folder / name).is_file() for name in RUN_FILES), sorted(p.name for p in folder.iterdir())
    params = yaml.safe_load((folder / "params.yaml").read_text())
    assert params["train_tasks"] == [list(t) for t in run.controller().train_tasks]

    targets = load_targets(out, study)
    predictions = pd.read_csv(folder / "predictions.csv")
    assert list(predictions.columns) == ["speed", "incline", "phase", "joint", "pred"]
    assert len(predictions) == len(targets.tasks) * study.n_phase * len(study.joints)
    errors, continuity = pd.read_csv(folder / "errors.csv"), pd.read_csv(folder / "continuity.csv")
    assert list(errors.columns) == list(ERROR_COLUMNS) and list(continuity.columns) == list(CONTINUITY_COLUMNS)
    assert list(pd.read_csv(folder / "surface.csv").columns) == ["phase", "incline", "joint", "pred"]

    # The controller gives the folder's numbers again: bit for bit for a single model and a baseline (their
    # predictions were computed by this very controller); an ensemble's saved predictions are its members'
    # mean, which its own controller (one float32 forward pass per member) repeats to float32 rounding.
    curves = run.curves(targets.tasks, study)[0]
    tolerance = 1e-4 if model in ENSEMBLES else 0.0
    saved = predictions["pred"].to_numpy().reshape(curves.shape)
    np.testing.assert_allclose(curves, saved, rtol=0, atol=tolerance)
    train_tasks = [tuple(t) for t in params["train_tasks"]]
    pd.testing.assert_frame_equal(errors_frame(targets, saved, train_tasks), errors, check_exact=False, rtol=1e-12)
    pd.testing.assert_frame_equal(continuity_frame(targets, saved, train_tasks), continuity, check_exact=False,
                                  rtol=1e-9, atol=1e-9)
    surface = pd.read_csv(folder / "surface.csv")
    joints = list(study.joints)
    points = surface[surface["joint"] == joints[0]]
    at = run.controller()(points["phase"].to_numpy(), points["incline"].to_numpy(), SURFACE_SPEED, extrapolate=True)
    # A learned surface is saved in float32, as evaluated. A baseline's is float64, from inputs normalised by
    # data.preprocess rather than by the controller's call: their last bit may differ.
    precision, atol = (np.float32, tolerance) if run.kind == "model" else (np.float64, 1e-9)
    np.testing.assert_allclose(at.astype(precision), surface["pred"].to_numpy(precision).reshape(at.shape), rtol=0,
                               atol=atol)
