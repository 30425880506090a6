"""Tests of the baselines: basis model, FSM, linear interpolation, their run folders and notebook."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from gaitlib import baselines
from gaitlib.common.config import ParamsError, load_baseline_params, load_case
from gaitlib.common.runs import baseline_dir
from gaitlib.data.preprocess import Targets, normalise
from gaitlib.data.synth import mean_curve
from gaitlib.evaluation.metrics import g_per_task
from gaitlib.study import baseline_runs

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "notebooks" / "03_baselines.ipynb"
SMALL_BASIS = {"basis": {"fourier_order": 3, "speed_degree": 1, "incline_degree": 3}}  # fixed orders, no CV
SMALL_GRID = {"cv": {"fourier_order": [2, 3], "speed_degree": [0, 1], "incline_degree": [1, 3], "tolerance": 0.005}}


@pytest.fixture(scope="module")
def train(study):
    return load_case(1, study)


def make_targets(study, mean: np.ndarray, se: np.ndarray | float = 1.0, synthetic: bool = True) -> Targets:
    """Targets over the study's 27 tasks from a (27, 150, joints) mean."""
    se = np.broadcast_to(np.asarray(se, float), mean.shape).copy()
    n_subjects = np.full((len(study.tasks), len(study.joints)), 10)
    return Targets(study.tasks, tuple(study.joints), np.asarray(mean, float), se, n_subjects, synthetic)


def task_grids(study, n_phase: int = 150):
    """(phase, speed, incline) broadcast to (27, 150)."""
    speed, incline = np.array(study.tasks).T
    phase = np.arange(n_phase) / (n_phase - 1)
    return np.broadcast_arrays(phase[None, :], speed[:, None], incline[:, None])


def basis_span_targets(study, orders: dict, seed: int = 0) -> tuple[Targets, np.ndarray]:
    """Targets whose mean is exactly design @ coef for the given orders, with random positive SE."""
    rng = np.random.default_rng(seed)
    phase, speed, incline = task_grids(study)
    design = baselines.basis_design(phase, normalise(speed, "speed", study), normalise(incline, "incline", study),
                                    **orders)
    coef = rng.normal(0, 5, size=(design.shape[1], len(study.joints)))
    mean = (design @ coef).reshape(len(study.tasks), 150, -1)
    se = rng.uniform(0.5, 2.0, size=mean.shape)
    return make_targets(study, mean, se), coef


def smooth_targets(study) -> Targets:
    """Means varying linearly with speed and incline (and smoothly in phase), SE 1."""
    phase, speed, incline = task_grids(study)
    wave = np.sin(2 * np.pi * phase)
    mean = np.stack([10 * wave + 30 * speed + 1.5 * incline,
                     20 * np.cos(2 * np.pi * phase) - 10 * speed + 0.8 * incline,
                     5 * wave * speed + 0.5 * incline], axis=-1)
    return make_targets(study, mean)


def test_basis_design_shape_and_order():
    design = baselines.basis_design(np.array([0.25]), np.array([0.3]), np.array([0.6]), 2, 1, 2)
    assert design.shape == (1, 5 * 2 * 3)
    # column (f * 2 + s) * 3 + i: f = 2 is sin(2 pi phase) = 1 at phase 0.25; s = 1: 0.3; i = 2: 0.6^2
    assert design[0, (2 * 2 + 1) * 3 + 2] == pytest.approx(1.0 * 0.3 * 0.36)
    # Bernstein polynomials are a partition of unity, so the constant Fourier term's block sums to 1
    assert design[0, :6].sum() == pytest.approx(1.0)


def test_basis_recovers_its_own_coefficients(study):
    orders = {"fourier_order": 3, "speed_degree": 2, "incline_degree": 3}
    targets, coef = basis_span_targets(study, orders)
    model = baselines.BasisModel(**orders).fit(targets, study.tasks, study)
    assert model.coef.shape == (model.n_features, 3)
    np.testing.assert_allclose(model.coef, coef, atol=1e-8, rtol=0)


def test_basis_fits_its_span_on_held_back_tasks(study, train):
    targets, _ = basis_span_targets(study, SMALL_BASIS["basis"], seed=1)
    model = baselines.fit_baseline("basis", targets, train, study, SMALL_BASIS)
    test = [t for t in study.tasks if t not in train]
    held_back = targets.select(test)
    assert g_per_task(held_back, baselines.predict_targets(model, held_back)).max() < 1e-6


@pytest.mark.parametrize("name", ["fsm", "interp"])
def test_fsm_and_interp_reproduce_training_tasks(study, train, name):
    targets = make_targets(study, mean=np.random.default_rng(2).normal(size=(27, 150, 3)))
    model = baselines.fit_baseline(name, targets, train, study)
    rows = [targets.index(t) for t in train]
    np.testing.assert_array_equal(baselines.predict_targets(model, targets)[rows], targets.mean[rows])


@pytest.mark.parametrize("name", baselines.BASELINE_NAMES)
def test_periodic_in_phase(study, train, name):
    targets = smooth_targets(study)
    model = baselines.fit_baseline(name, targets, train, study, SMALL_BASIS)
    phase = np.array([0.0013, 0.25, 0.5071, 0.9])  # off the 150-point grid
    incline, speed = np.array([-3.0, 0.0, 2.5, 9.0]), np.array([0.9, 1.0, 1.2, 0.8])
    here = model.predict(phase, incline, speed)
    np.testing.assert_allclose(model.predict(phase + 1, incline, speed), here, atol=1e-9)
    np.testing.assert_allclose(model.predict(phase - 1, incline, speed), here, atol=1e-9)
    if name == "basis":  # a Fourier series: heel strike at phase 0 and 1 coincide
        np.testing.assert_allclose(model.predict(0.0, incline, speed), model.predict(1.0, incline, speed),
                                   atol=1e-9)


def test_off_grid_phase_interpolates_between_samples(study, train):
    targets = make_targets(study, mean=np.random.default_rng(3).normal(size=(27, 150, 3)))
    model = baselines.fit_baseline("fsm", targets, train, study)
    row = targets.index(train[0])
    midway = model.predict(np.array([0.5 / 149]), train[0][1], train[0][0])[0]
    np.testing.assert_allclose(midway, targets.mean[row, :2].mean(axis=0))


def test_fsm_is_worse_than_basis_and_interp_on_smooth_data(study, train):
    targets = smooth_targets(study)
    test = targets.select([t for t in study.tasks if t not in train])
    g = {name: g_per_task(test, baselines.predict_targets(
        baselines.fit_baseline(name, targets, train, study, SMALL_BASIS), test)).mean()
         for name in baselines.BASELINE_NAMES}
    assert g["fsm"] > 10 * max(g["basis"], g["interp"]), g


def test_fsm_tie_break_and_interp_fallback(study, train):
    targets = smooth_targets(study)
    fsm = baselines.fit_baseline("fsm", targets, train, study)
    # 1.0 m/s, 0 deg is equally far from -2.5 and +2.5 deg: the lower incline wins, in any listing order
    assert np.array_equal(fsm.task_curves(np.array([1.0]), np.array([0.0]))[0],
                          targets.mean[targets.index((1.0, -2.5))])
    reversed_fsm = baselines.fit_baseline("fsm", targets, train[::-1], study)
    assert np.array_equal(reversed_fsm.task_curves(np.array([1.0]), np.array([0.0])),
                          fsm.task_curves(np.array([1.0]), np.array([0.0])))
    interp = baselines.fit_baseline("interp", targets, train, study)
    # inside the hull: the midpoint of the two nearest trained tasks (exact for linear data)
    np.testing.assert_allclose(interp.task_curves(np.array([1.0]), np.array([0.0]))[0],
                               targets.mean[targets.index((1.0, 0.0))], atol=1e-9)
    # 1.4 m/s is outside the trained speeds: nearest trained task, no extrapolation
    np.testing.assert_array_equal(interp.task_curves(np.array([1.4]), np.array([5.0]))[0],
                                  targets.mean[targets.index((1.2, 5.0))])


def test_unknown_baseline_lists_valid_names(study, train, tmp_path):
    targets = smooth_targets(study)
    with pytest.raises(ValueError, match="valid names: basis, fsm, interp"):
        baselines.fit_baseline("spline", targets, train, study)
    with pytest.raises(ValueError, match="valid names"):
        baseline_runs.run_baselines(tmp_path, 1, study, names=["basis", "spline"], targets=targets)
    assert not (tmp_path / "baselines").exists()  # checked before anything is written


def test_run_baselines_writes_folders(study, tmp_path):
    targets = smooth_targets(study)
    errors = baseline_runs.run_baselines(tmp_path, 1, study, params=SMALL_GRID, targets=targets)
    assert set(errors) == set(baselines.BASELINE_NAMES)
    for name in baselines.BASELINE_NAMES:
        folder = baseline_dir(tmp_path, 1, name)
        surface = pd.read_csv(folder / "surface.csv")
        assert list(surface.columns) == ["phase", "incline", "joint", "pred"]
        assert len(surface) == 150 * 150 * 3
        assert surface["phase"].nunique() == 150 and surface["incline"].nunique() == 150
        assert list(pd.read_csv(folder / "predictions.csv").columns) == ["speed", "incline", "phase", "joint",
                                                                         "pred"]
    assert sorted(p.name for p in (tmp_path / "baselines" / "case1").iterdir()) == sorted(baselines.BASELINE_NAMES)
    # The basis model's CV table and chosen orders sit beside its predictions, and run_baselines returns them.
    folder = baseline_dir(tmp_path, 1, "basis")
    cv = pd.read_csv(folder / "cv.csv")
    assert list(cv.columns) == ["fourier_order", "speed_degree", "incline_degree", "n_features", "g_mean", "g_max",
                                "g_mean_hip", "g_mean_knee", "g_mean_ankle", "rank_deficient", "min_rank", "chosen"]
    assert len(cv) == 2 * 2 * 2 and cv["chosen"].sum() == 1
    orders = yaml.safe_load((folder / "orders.yaml").read_text())
    chosen = cv[cv["chosen"]].iloc[0]
    assert {k: orders[k] for k in baselines.ORDER_KEYS} == {k: int(chosen[k]) for k in baselines.ORDER_KEYS}
    assert orders["tolerance"] == 0.005 and orders["cv_tasks"] == [list(t) for t in load_case(1, study)]
    saved = yaml.safe_load((folder / "params.yaml").read_text())["params"]
    assert {k: saved[k] for k in baselines.ORDER_KEYS} == errors.selection.orders
    pd.testing.assert_frame_equal(errors.cv, cv, check_dtype=False)
    assert errors.orders == orders
    table, read_orders = baseline_runs.load_basis_selection(tmp_path, 1)
    pd.testing.assert_frame_equal(table, cv)
    assert read_orders == orders
    # The basis baseline exports a controller file that the NumPy evaluator answers like the model.
    from gaitlib.deploy import controller

    evaluator = controller.load(folder / "controller.npz")
    model = baselines.fit_baseline("basis", targets, load_case(1, study), study,
                                   {"basis": errors.selection.orders})
    np.testing.assert_allclose(evaluator(np.linspace(0, 1, 7), 2.5, 1.1), model.predict(np.linspace(0, 1, 7), 2.5, 1.1),
                               atol=1e-8)


def test_run_baselines_refuses_fixed_orders_and_bad_grids(study, tmp_path):
    targets = smooth_targets(study)
    with pytest.raises(ParamsError, match="orders are chosen by cross-validation in every run"):
        baseline_runs.run_baselines(tmp_path, 1, study, params={**SMALL_GRID, **SMALL_BASIS}, targets=targets)
    bad = {"cv": {**SMALL_GRID["cv"], "speed_degree": [0, -1]}}
    with pytest.raises(ParamsError, match=r"cv\.speed_degree': expected a non-empty list of distinct integers"):
        baseline_runs.run_baselines(tmp_path, 1, study, params=bad, targets=targets)
    no_tolerance = {"cv": {k: v for k, v in SMALL_GRID["cv"].items() if k != "tolerance"}}
    with pytest.raises(ParamsError, match="missing key 'tolerance'"):
        baseline_runs.run_baselines(tmp_path, 1, study, params=no_tolerance, targets=targets)
    assert not (tmp_path / "baselines").exists()  # checked before anything is written
    # FSM and interpolation alone need no grid
    baseline_runs.run_baselines(tmp_path, 1, study, names=["fsm"], params={}, targets=targets)


def test_failed_basis_run_keeps_the_good_outputs(study, tmp_path, monkeypatch):
    targets = smooth_targets(study)
    baseline_runs.run_baselines(tmp_path, 1, study, names=["basis"], params=SMALL_GRID, targets=targets)
    folder = baseline_dir(tmp_path, 1, "basis")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert {"cv.csv", "orders.yaml", "errors.csv", "predictions.csv", "controller.npz"} <= set(before)

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(baseline_runs, "write_yaml", broken)  # fails after cv.csv is written to the scratch folder
    wider = {"cv": {**SMALL_GRID["cv"], "fourier_order": [4]}}
    with pytest.raises(RuntimeError, match="disk full"):
        baseline_runs.run_baselines(tmp_path, 1, study, names=["basis"], params=wider, targets=targets)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert [p.name for p in folder.parent.iterdir()] == ["basis"]  # no scratch folder left behind


def test_failed_baseline_leaves_no_folder(study, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(baseline_runs, "write_controller", broken)  # inside the scratch folder
    with pytest.raises(RuntimeError, match="disk full"):
        baseline_runs.run_baselines(tmp_path, 1, study, names=["fsm"], targets=smooth_targets(study))
    assert list((tmp_path / "baselines" / "case1").iterdir()) == []


def test_cross_validation_table(study, train):
    targets, _ = basis_span_targets(study, {"fourier_order": 2, "speed_degree": 1, "incline_degree": 1}, seed=4)
    table = baselines.cross_validate_basis(targets, train, study,
                                           {"fourier_order": [1, 2], "speed_degree": [1], "incline_degree": [1]})
    assert len(table) == 2 and table["fourier_order"].tolist() == [1, 2]  # grid order
    assert table.iloc[1]["g_mean"] < 1e-6  # the true orders fit the held-out tasks exactly
    assert table.iloc[0]["g_mean"] > 1
    assert table["n_features"].tolist() == [3 * 2 * 2, 5 * 2 * 2] and not table["rank_deficient"].any()


def brute_force_cv(targets, train, study, orders):
    """Leave-one-task-out by refitting BasisModel on each fold: the reference the fast CV must match."""
    g, ranks = [], []
    for held_out in train:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            model = baselines.BasisModel(**orders).fit(targets, [t for t in train if t != held_out], study)
        one = targets.select([held_out])
        g.append(g_per_task(one, baselines.predict_targets(model, one))[0])
        ranks.append(model.rank_)
    return np.array(g), min(ranks)


def test_fast_cross_validation_matches_refitting_every_fold(study, synthetic_outputs):
    _, result = synthetic_outputs
    targets = result.targets
    train = load_case(2, study)
    # speed 2 x incline 3 lacks full rank when a middle-speed task is held out (checkerboard rows):
    # the fast CV must then give the same minimum-norm fit as the SVD least squares.
    grid = {"fourier_order": [3, 8], "speed_degree": [0, 2], "incline_degree": [2, 5]}
    table = baselines.cross_validate_basis(targets, train, study, grid)
    assert table["rank_deficient"].any() and not table["rank_deficient"].all()
    for _, row in table.iterrows():
        orders = {k: int(row[k]) for k in baselines.ORDER_KEYS}
        g, rank = brute_force_cv(targets, train, study, orders)
        assert row["g_mean"] == pytest.approx(g.mean(), rel=1e-9), orders
        assert row["g_max"] == pytest.approx(g.max(), rel=1e-9), orders
        np.testing.assert_allclose(row[["g_mean_hip", "g_mean_knee", "g_mean_ankle"]].astype(float),
                                   g.mean(axis=0), rtol=1e-9)
        assert row["min_rank"] == rank and row["rank_deficient"] == (rank < row["n_features"])


def test_cross_validation_never_reads_test_tasks(study, train):
    targets = smooth_targets(study)
    table = baselines.cross_validate_basis(targets, train, study, SMALL_GRID["cv"])
    spoiled = make_targets(study, targets.mean.copy(), targets.se.copy())
    for task in study.tasks:
        if task not in train:
            spoiled.mean[spoiled.index(task)] = 1e6
            spoiled.se[spoiled.index(task)] = 1e-6
    pd.testing.assert_frame_equal(baselines.cross_validate_basis(spoiled, train, study, SMALL_GRID["cv"]), table)


def test_selection_rule_smallest_full_rank_model_within_tolerance():
    table = pd.DataFrame({"fourier_order": [8, 10, 12, 15, 4], "speed_degree": 0, "incline_degree": 2,
                          "n_features": [51, 63, 75, 93, 27], "g_mean": [2.0, 1.504, 1.6, 1.5, 1.0],
                          "rank_deficient": [False, False, False, False, True]})
    # 27 features is best but rank deficient; best eligible 1.5; 63 features is within 0.5 % of it
    assert baselines.choose_basis_orders(table, 0.005) == 1
    assert baselines.choose_basis_orders(table, 0.0) == 3
    assert baselines.choose_basis_orders(table, 0.5) == 0
    with pytest.raises(ValueError, match="every order combination of the CV grid is rank deficient"):
        baselines.choose_basis_orders(table.assign(rank_deficient=True), 0.005)


def linear_speed_targets(study, seed: int = 0) -> Targets:
    """Smooth periodic curves with a clear linear speed term and a non-linear incline term, small noise, SE ~1."""
    rng = np.random.default_rng(seed)
    phase, speed, incline = task_grids(study)
    wave, wave2 = np.sin(2 * np.pi * phase), np.cos(4 * np.pi * phase)
    v = (speed - 1.0) / 0.2  # -1, 0, 1
    mean = np.stack([25 * np.cos(2 * np.pi * phase) + 8 * wave2 + 6 * v * (1 + 0.5 * wave) + 1.2 * incline,
                     30 * wave + 10 * v * (1 + 0.8 * np.cos(2 * np.pi * phase)) + 0.15 * incline ** 2,
                     10 * wave2 + 4 * v * wave - 0.6 * incline + 0.04 * incline ** 2], axis=-1)
    se = rng.uniform(0.8, 1.2, size=mean.shape)
    return make_targets(study, mean + rng.normal(0, 0.15, size=mean.shape), se)


@pytest.mark.parametrize("case", [1, 2])
def test_cv_finds_a_linear_speed_term(study, case):
    targets = linear_speed_targets(study)
    train = load_case(case, study)
    model = baselines.fit_baseline("basis", targets, train, study)  # the grid in params/baselines.yaml
    assert model.selection is not None and model.selection.seconds < 30
    assert model.speed_degree >= 1, model.selection.table.sort_values("g_mean").head()
    table = model.selection.table
    assert table.loc[table["chosen"], "speed_degree"].item() == model.speed_degree
    # without a speed term the held-out tasks are clearly worse
    assert table.loc[table["speed_degree"] == 0, "g_mean"].min() > 3 * table.loc[table["chosen"], "g_mean"].item()
    test = targets.select([t for t in study.tasks if t not in train])
    assert g_per_task(test, baselines.predict_targets(model, test)).mean() < 1


def test_params_file_is_valid(study):
    params = load_baseline_params(study)
    assert "basis" not in params  # the orders are chosen per run, not fixed
    grid = baselines.default_cv_grid(params)
    assert all(grid[key] for key in baselines.ORDER_KEYS)
    assert 0 <= baselines.cv_tolerance(params) < 0.05


def test_notebook_runs(study, train, tmp_path, child_processes):
    import papermill

    phase, speed, incline = task_grids(study)
    mean = np.stack([np.stack([mean_curve(joint, s, i, phase[0]) for s, i in study.tasks])
                     for joint in study.joints], axis=-1)
    targets = make_targets(study, mean, se=1.5)
    (tmp_path / "data").mkdir()
    targets.to_frame().to_csv(tmp_path / "data" / "targets.csv", index=False)
    (tmp_path / "data" / "source.json").write_text(json.dumps({"synthetic": True, "data_path": ""}))
    papermill.execute_notebook(str(NOTEBOOK), str(tmp_path / "03_baselines.ipynb"),
                               kernel_name=os.environ.get("GAITLIB_KERNEL", "gaitlib"),
                               parameters=dict(output_dir=str(tmp_path), case=1), progress_bar=False)
    truth = pd.read_csv(tmp_path / "data" / "targets.csv")  # parsed as the notebook parsed it
    for name in baselines.BASELINE_NAMES:
        folder = baseline_dir(tmp_path, 1, name)
        errors = pd.read_csv(folder / "errors.csv")
        assert len(errors) == 27 * 3
        counts = errors.groupby(["joint", "split"]).size().unstack()
        assert (counts["train"] == 14).all() and (counts["test"] == 13).all()
        merged = truth.merge(pd.read_csv(folder / "predictions.csv"), on=["speed", "incline", "phase", "joint"])
        assert len(merged) == len(truth)
        merged["ratio"] = (merged["mean"] - merged["pred"]).abs() / merged["se"]
        recomputed = merged.groupby(["speed", "incline", "joint"])["ratio"].max().rename("expected")
        check = errors.join(recomputed, on=["speed", "incline", "joint"])
        np.testing.assert_allclose(check["g"], check["expected"], rtol=1e-9, atol=1e-9)
