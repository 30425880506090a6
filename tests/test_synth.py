"""The synthetic stand-in: its layout, reproducibility, and realism checked on the preprocessed targets."""

import hashlib

import h5py
import numpy as np
import pytest

from gaitlib.data.synth import write_synthetic


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path, study, heavy_files):
    a = write_synthetic(tmp_path / "a.mat", study, seed=7)
    b = write_synthetic(tmp_path / "b.mat", study, seed=7)
    c = write_synthetic(tmp_path / "c.mat", study, seed=8)
    assert digest(a) == digest(b) != digest(c)


def test_real_layout(synthetic_outputs):
    output_dir, result = synthetic_outputs
    path = result.gait.source
    with h5py.File(path, "r") as handle:
        assert {"Continuous", "Gaitcycle"} <= set(handle)
        subjects = sorted(handle["Gaitcycle"])
        assert subjects == [f"AB{k:02d}" for k in range(1, 11)]
        trials = [k for k in handle["Gaitcycle/AB01"] if k != "subjectdetails"]
        assert len(trials) == 27 and "s0x8d7x5" in trials and "s1x2i10" in trials
        knee = handle["Gaitcycle/AB03/s1i0/kinematics/jointangles/right/knee/x"]
        assert knee.shape[0] == 150 and 15 <= knee.shape[1] <= 30  # MATLAB's transposed layout
        assert "left" in handle["Gaitcycle/AB03/s1i0/kinematics/jointangles"]
        stepsout = [handle[f"Gaitcycle/{s}/{t}/stepsout/right"] for s in subjects for t in trials]
        empty = [d for d in stepsout if d.attrs.get("MATLAB_empty", 0)]
        assert 0 < len(empty) < len(stepsout)  # both forms occur
    assert open(path, "rb").read(10) == b"MATLAB 7.3"
    assert result.gait.synthetic


def curve(result, task, joint):
    targets = result.targets
    return targets.mean[targets.index(task), :, list(targets.joints).index(joint)]


def at(values, percent):
    return values[int(round(percent / 100 * 149))]


def test_level_walking_looks_human(synthetic_outputs):
    _, result = synthetic_outputs
    hip, knee, ankle = (curve(result, (1.0, 0.0), j) for j in ("hip", "knee", "ankle"))
    assert hip[0] == pytest.approx(27, abs=3)
    assert hip.min() == pytest.approx(-9, abs=3) and 45 <= 100 * hip.argmin() / 149 <= 62
    assert hip.max() == pytest.approx(29, abs=3) and 80 <= 100 * hip.argmax() / 149 <= 95
    assert np.ptp(hip) == pytest.approx(38, abs=4)
    assert knee[0] == pytest.approx(7, abs=3)
    assert knee[:40].max() == pytest.approx(17, abs=3) and 8 <= 100 * knee[:40].argmax() / 149 <= 22
    assert knee.max() == pytest.approx(60, abs=4) and 68 <= 100 * knee.argmax() / 149 <= 80
    assert ankle[0] == pytest.approx(2, abs=3)
    assert ankle[:20].min() < ankle[0] - 2  # the early dip after heel strike
    assert ankle.max() == pytest.approx(15, abs=3) and 45 <= 100 * ankle.argmax() / 149 <= 58
    assert ankle.min() == pytest.approx(-7.5, abs=3) and 62 <= 100 * ankle.argmin() / 149 <= 74


def test_incline_effects_are_strong_and_non_linear(synthetic_outputs):
    _, result = synthetic_outputs
    knee_heel_strike = {i: curve(result, (1.0, i), "knee")[0] for i in (-5.0, 0.0, 5.0, 10.0)}
    for incline, expected in {-5.0: 3, 0.0: 7, 5.0: 18, 10.0: 36}.items():
        assert knee_heel_strike[incline] == pytest.approx(expected, abs=3)
    # Non-linear: the step from +5 to +10 is far larger than from -5 to 0.
    assert knee_heel_strike[10.0] - knee_heel_strike[5.0] > 2 * (knee_heel_strike[0.0] - knee_heel_strike[-5.0])
    hip_range = {i: np.ptp(curve(result, (1.0, i), "hip")) for i in (-10.0, 0.0, 10.0)}
    assert hip_range[-10.0] == pytest.approx(26, abs=4) and hip_range[10.0] == pytest.approx(54, abs=4)
    assert curve(result, (1.0, 10.0), "hip")[0] == pytest.approx(47, abs=3)
    assert curve(result, (1.0, -10.0), "knee").max() == pytest.approx(71, abs=4)
    assert curve(result, (1.0, 10.0), "ankle").max() == pytest.approx(22, abs=3)


def test_speed_effects_are_milder_and_monotone(synthetic_outputs):
    _, result = synthetic_outputs
    hip_range = [np.ptp(curve(result, (s, 0.0), "hip")) for s in (0.8, 1.0, 1.2)]
    knee_peak = [curve(result, (s, 0.0), "knee").max() for s in (0.8, 1.0, 1.2)]
    ankle_min = [curve(result, (s, 0.0), "ankle").min() for s in (0.8, 1.0, 1.2)]
    assert hip_range == sorted(hip_range) and hip_range[0] == pytest.approx(35, abs=3)
    assert hip_range[2] == pytest.approx(41, abs=3)
    assert knee_peak == sorted(knee_peak) and knee_peak[0] == pytest.approx(56.5, abs=3)
    assert knee_peak[2] == pytest.approx(63, abs=3)
    assert ankle_min == sorted(ankle_min, reverse=True) and ankle_min[2] == pytest.approx(-9, abs=2)
    # Milder than incline: the speed range changes hip range far less than the incline range does.
    assert hip_range[2] - hip_range[0] < 0.5 * (np.ptp(curve(result, (1.0, 10.0), "hip"))
                                                - np.ptp(curve(result, (1.0, -10.0), "hip")))


def test_inter_subject_spread(synthetic_outputs):
    _, result = synthetic_outputs
    targets = result.targets
    sd = targets.se * np.sqrt(targets.n_subjects[:, None, :])
    mean_sd = dict(zip(targets.joints, sd.mean(axis=(0, 1))))
    assert 3.5 <= mean_sd["hip"] <= 6.5
    assert 3 <= mean_sd["knee"] <= 6
    assert 2.5 <= mean_sd["ankle"] <= 5
    assert 0.8 <= targets.se.mean() <= 2.2
    # The SD varies along the cycle, largest around toe-off and swing for the knee.
    knee_sd = sd[:, :, 1].mean(axis=0)
    assert knee_sd[85:120].mean() > 1.3 * knee_sd[:60].mean()


def test_outlier_removal_has_work_to_do(synthetic_outputs, study):
    from gaitlib.data.preprocess import outlier_mask

    _, result = synthetic_outputs
    gait = result.gait
    removed = sum(int((~outlier_mask(np.concatenate([gait.strides[(s,) + t]["knee"] for s in gait.subjects]),
                                     study.outlier_sd)).sum()) for t in gait.tasks)
    assert removed >= 20


def test_sampled_heel_strike_to_heel_strike_inclusive(synthetic_outputs):
    # phi_i = i / 149 as in the real file: samples 0 and 149 are both heel strike, and the
    # periodic curves make them coincide in every stride and in the targets.
    _, result = synthetic_outputs
    np.testing.assert_allclose(result.targets.phase, np.arange(150) / 149)
    worst = max(float(np.abs(s[:, -1] - s[:, 0]).max()) for angles in result.gait.strides.values()
                for s in angles.values())
    assert worst < 1e-9
    assert np.abs(result.targets.mean[:, -1] - result.targets.mean[:, 0]).max() < 1e-9
    # and the sample after heel strike differs from it (not a duplicated sample on a coarser grid)
    assert np.abs(result.targets.mean[:, 1] - result.targets.mean[:, 0]).max() > 0.1
