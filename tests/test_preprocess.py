"""Outlier removal, subject means, inter-subject mean and SE on data with known answers; splits and inputs."""

import numpy as np
import pandas as pd
import pytest

from gaitlib.common.config import ParamsError, load_case
from gaitlib.data import load_incline_experiment
from gaitlib.data.preprocess import Targets, compute_targets, outlier_mask, task_inputs

from conftest import make_small_file


def flat(values):
    return np.repeat(np.asarray(values, dtype=float)[:, None], 150, axis=1)


def test_outlier_mask_drops_only_the_far_stride():
    strides = np.repeat(np.linspace(-1, 1, 60)[:, None], 150, axis=1)
    strides[7, 40] = 50.0
    keep = outlier_mask(strides, 3.0)
    assert np.flatnonzero(~keep).tolist() == [7]


def test_targets_mean_se_and_n_subjects(tmp_path, study):
    # Subject means 10, 20 and 60 (after dropping stepsout), so the mean is 30 and the
    # SE is std([10, 20, 60], ddof=1) / sqrt(3).
    def joints(values):
        return {"hip": flat(values), "knee": flat(values) * 2, "ankle": flat(values) - 5}
    subjects = {
        "AB01": {"s1i0": {"strides": joints([9, 11, 500]), "stepsout": [3]}},
        "AB02": {"s1i0": {"strides": joints([20, 20]), "stepsout": "empty"}},
        "AB03": {"s1i0": {"strides": joints([59, 61, 60, 60])},
                 "s0x8d10": {"strides": joints([1, 2])}},
        "AB04": {"s0x8d10": {"strides": joints([3, 4])}},
    }
    gait = load_incline_experiment(make_small_file(tmp_path / "f.mat", subjects))
    targets = compute_targets(gait, study)
    level = targets.index((1.0, 0.0))
    expected_se = np.std([10, 20, 60], ddof=1) / np.sqrt(3)
    np.testing.assert_allclose(targets.mean[level, :, 0], 30.0)
    np.testing.assert_allclose(targets.se[level, :, 0], expected_se)
    np.testing.assert_allclose(targets.mean[level, :, 1], 60.0)
    np.testing.assert_allclose(targets.se[level, :, 1], 2 * expected_se)
    assert targets.n_subjects[level].tolist() == [3, 3, 3]
    down = targets.index((0.8, -10.0))  # only two subjects did this trial
    np.testing.assert_allclose(targets.mean[down, :, 0], 2.5)
    assert targets.n_subjects[down].tolist() == [2, 2, 2]


def test_outliers_are_removed_before_subject_means(tmp_path, study):
    rng = np.random.default_rng(1)
    subjects = {}
    for s in range(5):
        base = 10 * s + rng.normal(0, 0.5, size=(20, 150))
        if s == 0:
            base[3, 70:80] += 400  # a tracking glitch far beyond 3 SD
        subjects[f"AB0{s + 1}"] = {"s1i0": {"strides": {"hip": base, "knee": base, "ankle": base}}}
    gait = load_incline_experiment(make_small_file(tmp_path / "f.mat", subjects))
    targets = compute_targets(gait, study)
    clean_first_subject = np.delete(gait.strides[("AB01", 1.0, 0.0)]["hip"], 3, axis=0).mean(0)
    means = [clean_first_subject] + [gait.strides[(f"AB0{s + 1}", 1.0, 0.0)]["hip"].mean(0) for s in range(1, 5)]
    np.testing.assert_allclose(targets.mean[0, :, 0], np.mean(means, axis=0))


def test_targets_frame_round_trip(synthetic_outputs, study):
    output_dir, result = synthetic_outputs
    frame = pd.read_csv(output_dir / "data" / "targets.csv")
    back = Targets.from_frame(frame, study.joints)
    np.testing.assert_allclose(back.mean, result.targets.mean)
    np.testing.assert_allclose(back.se, result.targets.se)
    assert list(frame.columns) == ["speed", "incline", "phase", "joint", "mean", "se", "n_subjects"]
    assert len(frame) == 27 * 150 * 3


def test_cases_from_params(study):
    case1, case2 = load_case(1, study), load_case("case2", study)
    assert len(case1) == 14 and len(case2) == 16
    for task in case1:
        speed_index, incline_index = study.task_index(task)
        assert (speed_index + incline_index) % 2 == 0
    assert set(case2) - set(case1) == {(0.8, 7.5), (1.0, 10.0)}
    with pytest.raises(ParamsError, match="known cases: case1, case2"):
        load_case(3, study)


def test_case_file_with_task_off_the_grid(tmp_path, study):
    import dataclasses
    import shutil

    params = tmp_path / "params"
    shutil.copytree(study.params_dir, params)
    (params / "cases" / "case1.yaml").write_text("train:\n  - [0.9, 0]\n")
    other = dataclasses.replace(study, params_dir=params)
    with pytest.raises(ParamsError, match=r"case1\.yaml: train task \[0\.9, 0\.0\] is not on the task grid"):
        load_case(1, other)


def test_inputs_normalised_with_params_ranges(study):
    x = task_inputs([(1.4, 10.0), (0.6, -10.0)], study)
    assert x.shape == (300, 3)
    np.testing.assert_allclose(x[0], [0, 1, 1])
    np.testing.assert_allclose(x[149], [1, 1, 1])
    np.testing.assert_allclose(x[150], [0, 0, 0])
