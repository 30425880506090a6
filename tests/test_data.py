"""The real-file loader on small files with known values, and its errors."""

import h5py
import numpy as np
import pytest

from gaitlib.data import DataFileError, load_incline_experiment, parse_trial_name, trial_name

from conftest import make_small_file


def strides(values, n=150):
    """(len(values), 150) strides, each constant at its value."""
    return np.repeat(np.asarray(values, dtype=float)[:, None], n, axis=1)


def trial(values, stepsout=None):
    base = strides(values)
    return {"strides": {"hip": base, "knee": base + 10, "ankle": base - 10}, "stepsout": stepsout}


@pytest.mark.parametrize("name, task", [("s0x8d10", (0.8, -10.0)), ("s1i7x5", (1.0, 7.5)),
                                        ("s1x2i0", (1.2, 0.0)), ("s1d2x5", (1.0, -2.5))])
def test_trial_names_parse_and_round_trip(name, task):
    assert parse_trial_name(name) == task
    assert trial_name(*task) == name


def test_loader_reads_orients_and_drops_stepsout(tmp_path):
    path = make_small_file(tmp_path / "f.mat", {
        "AB01": {"s1i0": trial([1, 2, 3], stepsout=[2]),        # 1-based: drops the value 2
                 "s0x8d10": trial([5, 6], stepsout="empty")},   # MATLAB's empty array: drop nothing
        "AB02": {"s1i0": trial([7, 8, 9, 10], stepsout=None)},  # no stepsout entry, lacks s0x8d10
    })
    gait = load_incline_experiment(path)
    assert gait.subjects == ["AB01", "AB02"]
    assert sorted(gait.strides) == [("AB01", 0.8, -10.0), ("AB01", 1.0, 0.0), ("AB02", 1.0, 0.0)]
    np.testing.assert_array_equal(gait.strides[("AB01", 1.0, 0.0)]["hip"][:, 0], [1, 3])
    np.testing.assert_array_equal(gait.strides[("AB01", 0.8, -10.0)]["knee"][:, 0], [15, 16])
    assert gait.strides[("AB02", 1.0, 0.0)]["ankle"].shape == (4, 150)
    assert not gait.synthetic


def test_loader_accepts_untransposed_arrays(tmp_path):
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": trial([1, 2, 3])}}, transpose=False)
    assert load_incline_experiment(path).strides[("AB01", 1.0, 0.0)]["hip"].shape == (3, 150)


def test_missing_file_names_it(tmp_path):
    with pytest.raises(DataFileError, match=r"nothere\.mat: data file not found.*10\.21227/gk32-e868"):
        load_incline_experiment(tmp_path / "nothere.mat")


def test_not_hdf5_says_v73(tmp_path):
    path = tmp_path / "old.mat"
    path.write_bytes(b"MATLAB 5.0 MAT-file" + b"\0" * 200)
    with pytest.raises(DataFileError, match=r"old\.mat: not an HDF5 file.*v7\.3"):
        load_incline_experiment(path)


def test_no_gaitcycle_group(tmp_path):
    path = tmp_path / "f.mat"
    with h5py.File(path, "w") as handle:
        handle.create_group("Continuous")
    with pytest.raises(DataFileError, match=r"f\.mat: no group 'Gaitcycle'.*Continuous"):
        load_incline_experiment(path)


def test_bad_trial_name_names_key(tmp_path):
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"walk_fast": trial([1, 2])}})
    with pytest.raises(DataFileError, match=r"Gaitcycle/AB01/walk_fast: trial name 'walk_fast' does not parse"):
        load_incline_experiment(path)


def test_array_without_150_axis(tmp_path):
    bad = {"strides": {j: np.zeros((4, 100)) for j in ("hip", "knee", "ankle")}}
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": bad}})
    with pytest.raises(DataFileError,
                       match=r"s1i0/kinematics/jointangles/right/hip/x: expected strides x 150.*\(100, 4\)"):
        load_incline_experiment(path)


def test_nans_are_counted_and_located(tmp_path):
    content = trial([1, 2, 3])
    content["strides"]["knee"] = content["strides"]["knee"].copy()
    content["strides"]["knee"][2, 10:13] = np.nan
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": content}})
    with pytest.raises(DataFileError, match=r"f\.mat: Gaitcycle/AB01/s1i0/kinematics/jointangles/right/knee/x: "
                                            r"3 NaN values, in strides \[3\] \(subject AB01, trial s1i0, "
                                            r"side right, joint knee; strides counted 1-based"):
        load_incline_experiment(path)


def test_nans_only_in_stepsout_strides_load(tmp_path):
    # The lab rejected stride 2 (1-based), which is where the NaNs are: dropped first, so it loads.
    content = trial([1, 2, 3, 4], stepsout=[2])
    for joint in ("hip", "ankle"):
        content["strides"][joint] = content["strides"][joint].copy()
        content["strides"][joint][1, :] = np.nan
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": content}})
    gait = load_incline_experiment(path)
    hip = gait.strides[("AB01", 1.0, 0.0)]["hip"]
    np.testing.assert_array_equal(hip[:, 0], [1, 3, 4])
    assert not np.isnan(hip).any()


def test_nan_in_a_kept_stride_names_its_file_stride_number(tmp_path):
    # Stride 1 is rejected (NaN there is fine); stride 4 is kept and has a NaN: reported as stride 4
    # of the file (1-based, as MATLAB counts), not as the 3rd of the kept strides.
    content = trial([1, 2, 3, 4, 5], stepsout=[1])
    left = content["strides"]["ankle"] = content["strides"]["ankle"].copy()
    left[0, :5] = np.nan
    left[3, 7] = np.nan
    path = make_small_file(tmp_path / "f.mat", {"AB02": {"s0x8d7x5": content}})
    with pytest.raises(DataFileError, match=r"f\.mat: Gaitcycle/AB02/s0x8d7x5/kinematics/jointangles/right/ankle/x: "
                                            r"1 NaN values, in strides \[4\] \(subject AB02, trial s0x8d7x5, "
                                            r"side right, joint ankle"):
        load_incline_experiment(path)


def test_truncated_file_names_it_and_h5py_reason(tmp_path):
    rng = np.random.default_rng(0)
    content = {"strides": {j: rng.normal(size=(200, 150)) for j in ("hip", "knee", "ankle")}}
    path = make_small_file(tmp_path / "cut.mat", {"AB01": {"s1i0": content, "s1i5": content}})
    with open(path, "r+b") as handle:
        handle.truncate(path.stat().st_size // 2)
    with pytest.raises(DataFileError, match=r"cut\.mat: h5py cannot read it \(OSError: .*truncated file: eof = "
                                            r".*\); the file is truncated or corrupt") as info:
        load_incline_experiment(path)
    assert isinstance(info.value.__cause__, OSError)


def test_corrupt_object_names_file_and_entry(tmp_path):
    rng = np.random.default_rng(0)
    content = {"strides": {j: rng.normal(size=(20, 150)) for j in ("hip", "knee", "ankle")}}
    path = make_small_file(tmp_path / "bad.mat", {"AB01": {"s1i0": content}})
    with h5py.File(path, "r") as handle:  # the knee group's object header, to overwrite with garbage
        header = h5py.h5o.get_info(handle["Gaitcycle/AB01/s1i0/kinematics/jointangles/right/knee"].id).addr
    with open(path, "r+b") as raw:
        raw.seek(header)
        raw.write(b"\xff" * 64)
    with pytest.raises(DataFileError, match=r"bad\.mat: Gaitcycle/AB01/s1i0/kinematics/jointangles/right/knee.*: "
                                            r"h5py cannot read it .*truncated or corrupt"):
        load_incline_experiment(path)


def test_missing_joint_key(tmp_path):
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": trial([1, 2])}}, joints=("hip", "knee"),)
    with pytest.raises(DataFileError, match=r"missing key kinematics/jointangles/right/ankle/x"):
        load_incline_experiment(path)


def test_stepsout_out_of_range(tmp_path):
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": trial([1, 2], stepsout=[3])}})
    with pytest.raises(DataFileError, match=r"stepsout/right: stride indices \[3.0\]"):
        load_incline_experiment(path)


def test_either_side_can_be_read(tmp_path):
    from conftest import make_small_file as make

    right = make(tmp_path / "r.mat", {"AB01": {"s1i0": trial([1, 2])}}, side="right")
    left = make(tmp_path / "l.mat", {"AB01": {"s1i0": trial([4, 5, 6], stepsout=[1])}}, side="left")
    np.testing.assert_array_equal(load_incline_experiment(left, side="left").strides[("AB01", 1.0, 0.0)]["hip"][:, 0],
                                  [5, 6])
    with pytest.raises(DataFileError, match="missing key kinematics/jointangles/left/hip/x"):
        load_incline_experiment(right, side="left")


def test_non_numeric_array_is_named(tmp_path):
    path = make_small_file(tmp_path / "f.mat", {"AB01": {"s1i0": trial([1, 2])}})
    with h5py.File(path, "r+") as handle:
        del handle["Gaitcycle/AB01/s1i0/kinematics/jointangles/right/hip/x"]
        handle["Gaitcycle/AB01/s1i0/kinematics/jointangles/right/hip/x"] = np.array([b"a", b"b"])
    with pytest.raises(DataFileError, match=r"s1i0/kinematics/jointangles/right/hip/x: expected a numeric array"):
        load_incline_experiment(path)
