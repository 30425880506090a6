"""Notebooks 01, 02 and 03 executed end to end by papermill, as the batch and a user run them, and their
outputs checked (what gaitlib.study.training.train_run does in-process: tests/test_train_run.py)."""

import numpy as np
import pandas as pd
import papermill
import pytest
import yaml

from conftest import KERNEL, REPO


def execute(name, output, **parameters):
    output.parent.mkdir(parents=True, exist_ok=True)
    return papermill.execute_notebook(str(REPO / "notebooks" / name), str(output), parameters=parameters,
                                      kernel_name=KERNEL, progress_bar=False, cwd=str(REPO))


def test_preprocess_notebook_writes_targets_and_figures(tmp_path, child_processes):
    execute("01_preprocess.ipynb", tmp_path / "logs" / "01.ipynb", output_dir=str(tmp_path))
    targets = pd.read_csv(tmp_path / "data" / "targets.csv")
    assert list(targets.columns) == ["speed", "incline", "phase", "joint", "mean", "se", "n_subjects"]
    assert len(targets) == 27 * 150 * 3
    assert targets["se"].gt(0).all() and targets["n_subjects"].between(2, 10).all()
    assert targets.groupby(["speed", "incline"]).ngroups == 27
    for figure in ("F2_mean_se.png", "tasks_overview.png"):
        assert (tmp_path / "figures" / figure).stat().st_size > 10_000


def test_failed_preprocessing_keeps_good_outputs(tmp_path, synthetic_outputs, child_processes):
    import shutil

    source, _ = synthetic_outputs
    shutil.copytree(source / "data", tmp_path / "data", ignore=shutil.ignore_patterns("*.mat"))
    before = (tmp_path / "data" / "targets.csv").read_bytes()
    with pytest.raises(papermill.PapermillExecutionError, match="data file not found"):
        execute("01_preprocess.ipynb", tmp_path / "logs" / "01.ipynb", output_dir=str(tmp_path),
                data_path=str(tmp_path / "missing.mat"))
    assert (tmp_path / "data" / "targets.csv").read_bytes() == before


def check_run(folder, targets, case_tasks):
    predictions = pd.read_csv(folder / "predictions.csv")
    errors = pd.read_csv(folder / "errors.csv")
    assert list(predictions.columns) == ["speed", "incline", "phase", "joint", "pred"]
    assert list(errors.columns) == ["speed", "incline", "split", "joint", "g"]
    assert len(predictions) == 27 * 150 * 3 and len(errors) == 27 * 3
    train = errors[errors["split"] == "train"]
    assert set(zip(train["speed"], train["incline"])) == set(case_tasks)
    assert errors["split"].value_counts().to_dict() == {"test": 13 * 3, "train": 14 * 3}
    merged = targets.merge(predictions, on=["speed", "incline", "phase", "joint"])
    assert len(merged) == len(targets)
    merged["ratio"] = (merged["mean"] - merged["pred"]).abs() / merged["se"]
    recomputed = merged.groupby(["speed", "incline", "joint"])["ratio"].max()
    got = errors.set_index(["speed", "incline", "joint"])["g"]
    np.testing.assert_allclose(got.sort_index(), recomputed.sort_index(), rtol=1e-9)
    assert (folder / "model.keras").is_file() and (folder / "params.yaml").is_file()
    assert len(pd.read_csv(folder / "surface.csv")) == 150 * 150 * 3


def test_train_notebook_dnn_and_lstm_gru(outputs_copy, study, child_processes):
    """One seed given as ``seed``; the ensemble trains its missing members. (The DNN's other losses run through
    the same notebook in the smoke batch, tests/test_batch.py.)"""
    from gaitlib.common.config import load_case

    targets = pd.read_csv(outputs_copy / "data" / "targets.csv")
    case_tasks = load_case(1, study)
    for model, loss in [("dnn", "proposed"), ("lstm_gru", "proposed")]:
        execute("02_train.ipynb", outputs_copy / "logs" / f"{model}-{loss}.ipynb", output_dir=str(outputs_copy),
                case=1, model=model, loss=loss, profile="smoke", seed=7)
        folder = outputs_copy / "runs" / "case1" / f"{model}-{loss}"
        check_run(folder / "seed7", targets, case_tasks)
        seeds = pd.read_csv(folder / "errors_seeds.csv")
        assert set(seeds["seed"]) == {7} and len(seeds) == 81
    history = pd.read_csv(outputs_copy / "runs" / "case1" / "dnn-proposed" / "seed7" / "history.csv")
    assert list(history["epoch"]) == [1, 2] and "learning_rate" in history
    # docs/study.md 16: how the seed's training ended, in its params.yaml (smoke: 2 epochs, inside the hold)
    ending = yaml.safe_load((outputs_copy / "runs" / "case1" / "dnn-proposed" / "seed7" / "params.yaml").read_text())
    assert ending["convergence"]["stop_reason"] == "epoch cap" and ending["convergence"]["epochs_run"] == 2
    assert ending["convergence"]["best_loss"] <= history["loss"].max() and "wall_s" not in ending["convergence"]
    timing = yaml.safe_load((outputs_copy / "runs" / "case1" / "dnn-proposed" / "seed7" / "timing.yaml").read_text())
    assert timing["wall_s"] > 0  # kept apart: a retrained seed's params.yaml stays byte-identical
    assert ending["recipe"]["name"] == "converge" and ending["training"]["recipe"] == "converge"
    # The ensemble trained its missing members at the same seed, and predicts their mean.
    member = {m: pd.read_csv(outputs_copy / "runs" / "case1" / f"{m}-proposed" / "seed7" / "predictions.csv")["pred"]
              for m in ("lstm", "gru", "lstm_gru")}
    np.testing.assert_allclose(member["lstm_gru"], (member["lstm"] + member["gru"]) / 2, atol=1e-4)
    ensemble = outputs_copy / "runs" / "case1" / "lstm_gru-proposed" / "seed7"
    params = yaml.safe_load((ensemble / "params.yaml").read_text())
    assert set(params["members"]) == {"lstm", "gru"} and params["members"]["gru"]["seed"] == 7
    assert params["git"]["commit"] and "dirty" in params["git"] and params["gaitlib_source"]


def test_relative_output_dir_starts_at_the_repository_root(synthetic_outputs, child_processes):
    """Jupyter starts a notebook's kernel in notebooks/: a relative output_dir must still mean <repo>/..."""
    import shutil
    import uuid

    from gaitlib.common.runs import resolve_path

    assert resolve_path("outputs") == REPO / "outputs"  # the notebooks' default
    source, _ = synthetic_outputs
    relative = f"outputs/.pytest-{uuid.uuid4().hex[:8]}"
    try:
        shutil.copytree(source / "data", REPO / relative / "data", ignore=shutil.ignore_patterns("*.mat"))
        papermill.execute_notebook(str(REPO / "notebooks" / "03_baselines.ipynb"),
                                   str(REPO / relative / "03.ipynb"), parameters={"output_dir": relative, "case": 2},
                                   kernel_name=KERNEL, progress_bar=False, cwd=str(REPO / "notebooks"))
        assert (REPO / relative / "baselines" / "case2" / "basis" / "errors.csv").is_file()
        assert not (REPO / "notebooks" / "outputs").exists()
    finally:
        shutil.rmtree(REPO / relative, ignore_errors=True)


def test_bad_name_through_papermill(outputs_copy, child_processes):
    with pytest.raises(papermill.PapermillExecutionError, match="valid models: dnn, lstm"):
        execute("02_train.ipynb", outputs_copy / "logs" / "bad.ipynb", output_dir=str(outputs_copy),
                model="cnn", profile="smoke")
