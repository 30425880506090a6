"""Continuous walks: the stand-in's (gaitlib.data.synth_walks) and their reader (gaitlib.data.continuous): the
real file's layout read back, the truth from the heel strikes, the errors, and that the Gaitcycle group is the one a
stand-in without walks had."""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from gaitlib.common.validation import ParamsError
from gaitlib.data.continuous import Walk, has_walks, load_walks
from gaitlib.data.loader import DataFileError, load_incline_experiment, parse_trial_name
from gaitlib.data.synth import write_synthetic
from gaitlib.data.synth_walks import load_walk_settings, walk_tasks

# The digest of every Gaitcycle dataset (values, dtype, shape, attributes; the walks' `cycles` groups aside) of
# write_synthetic(path, <params/study.yaml with synthetic.n_subjects = 3>, seed=7), as written by gaitlib/data/synth.py
# of commit 8acb4ba, before the stand-in had walks, in a process with the study's CPU pins: computed once by
# running that commit's tree so (a git worktree of 8acb4ba) through gaitcycle_digest below. The walks draw
# from their own stream after every Gaitcycle draw, so the Gaitcycle arrays, and with them every stride
# load_incline_experiment reads, stay those. A deliberate change of the stand-in's Gaitcycle part (or of
# params/study.yaml's synthetic block or grid) changes it: recompute it then, the same way, from the new code.
GAITCYCLE_DIGEST_BEFORE_WALKS = "641026beebf3e14a4b8f57806e77ea11c32e77512968ee1f026fe97973b261b2"  # with the CPU pins
GRID = np.arange(150) / 149


def gaitcycle_digest(path) -> str:
    digest = hashlib.sha256()
    with h5py.File(path, "r") as handle:
        names: list[str] = []
        handle["Gaitcycle"].visititems(
            lambda name, item: names.append(name)
            if isinstance(item, h5py.Dataset) and "cycles" not in name.split("/") else None)
        for name in sorted(names):
            dataset = handle["Gaitcycle"][name]
            values = np.ascontiguousarray(dataset[()])
            digest.update(f"{name}|{values.dtype.str}|{values.shape}".encode())
            digest.update(values.tobytes())
            for key in sorted(dataset.attrs):
                digest.update(key.encode())
                digest.update(np.asarray(dataset.attrs[key]).tobytes())
    return digest.hexdigest()


@pytest.fixture(scope="module")
def three(tmp_path_factory, study):
    """The stand-in of three subjects on the study's grid, seed 7."""
    small = dataclasses.replace(study, synthetic={**study.synthetic, "n_subjects": 3})
    return write_synthetic(tmp_path_factory.mktemp("walks") / "three.mat", small, seed=7), small


def tiny_study(study):
    return dataclasses.replace(study.with_grid((0.8, 1.2), (-5.0, 0.0, 5.0)),
                               synthetic={**study.synthetic, "n_subjects": 2})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, study):
    """A stand-in of two subjects on a 2 x 3 grid: for the tests that write files of their own."""
    return write_synthetic(tmp_path_factory.mktemp("tiny") / "tiny.mat", tiny_study(study), seed=3)


# ------------------------------------------------------------------ the Gaitcycle part is untouched

WRITE_THREE = """
import dataclasses, sys
from gaitlib.common.config import load_study
from gaitlib.data.synth import write_synthetic
study = load_study()
write_synthetic(sys.argv[1], dataclasses.replace(study, synthetic={**study.synthetic, "n_subjects": 3}), seed=7)
"""


def test_gaitcycle_arrays_are_those_of_the_stand_in_without_walks(tmp_path, study):
    # Written as a batch job writes it, in a process with the study's CPU pins: the stand-in's float bytes depend on
    # NumPy's CPU dispatch (NPY_DISABLE_CPU_FEATURES), which a process fixes when it imports NumPy.
    import os
    import subprocess
    import sys

    from gaitlib.common.cpu_pins import with_cpu_pins

    path = tmp_path / "three.mat"
    subprocess.run([sys.executable, "-c", WRITE_THREE, str(path)], env=with_cpu_pins(dict(os.environ)), check=True,
                   cwd=Path(__file__).resolve().parents[1], timeout=300)
    assert gaitcycle_digest(path) == GAITCYCLE_DIGEST_BEFORE_WALKS
    gait = load_incline_experiment(path, joints=study.joints)  # the `cycles` groups beside its keys are harmless
    assert gait.subjects == ["AB01", "AB02", "AB03"] and gait.tasks == study.tasks


def test_same_seed_same_bytes_other_seed_other_walks(tiny, study, tmp_path):
    again = write_synthetic(tmp_path / "again.mat", tiny_study(study), seed=3)
    other = write_synthetic(tmp_path / "other.mat", tiny_study(study), seed=4)
    assert again.read_bytes() == tiny.read_bytes()
    first, second = load_walks(tiny), load_walks(other)
    assert not np.array_equal(first[0].angles_deg["hip"][:100], second[0].angles_deg["hip"][:100])


# ------------------------------------------------------------------ the layout written

def test_layout_as_the_real_file_with_the_ramp_extension(three):
    path, small = three
    settings = load_walk_settings(small)
    with h5py.File(path, "r") as handle:
        walks = handle["Continuous/AB02"]
        ramps = [name for name in walks if name.startswith("ramp")]
        constant = [name for name in walks if not name.startswith("ramp")]
        assert len(ramps) == settings.ramps and len(constant) == settings.constant
        for name in constant:
            walk = walks[name]
            n = walk["time"].shape[1]
            assert walk["time"].shape == (1, n) and np.allclose(np.diff(walk["time"][0]), 0.01)
            for side in ("left", "right"):
                for joint in ("pelvis", "hip", "knee", "ankle", "foot"):
                    angles = walk[f"kinematics/jointangles/{side}/{joint}"][()]
                    assert angles.shape == (3, n) and not angles[1:].any() and np.ptp(angles[0]) > 1
                frame = handle[f"Gaitcycle/AB02/{name}/cycles/{side}/frame"][()]  # strides x 150
                assert frame.shape[1] == 150 and frame.shape[0] >= settings.strides - (side == "left")
                assert side == "left" or frame.shape[0] == settings.strides
                assert np.array_equal(frame[1:, 0], frame[:-1, -1])  # contiguous strides
                assert frame[0, 0] >= 1 and frame[-1, -1] <= n  # 1-based frames inside the walk
                # The pelvis placeholder (10 + 2 cos(4 pi phase)) peaks at each heel strike: the frames, less 1,
                # are the samples where the strides start.
                pelvis = walk[f"kinematics/jointangles/{side}/pelvis"][0]
                assert np.allclose(pelvis[np.round(frame[:, 0]).astype(int) - 1], 12.0)
            cells = walk["description"]
            assert h5py.check_ref_dtype(cells.dtype) is not None and cells.shape == (2, 2)
            names = ["".join(map(chr, handle[ref][()].ravel())) for ref in cells[0]]
            values = [float(handle[ref][()][0, 0]) for ref in cells[1]]
            assert names == ["speed", "incline"] and tuple(values) == parse_trial_name(name)
        for name in ramps:  # their names stay out of Gaitcycle; heel strikes and tasks beside the walk
            assert name not in handle["Gaitcycle/AB02"]
            assert {"speed", "incline", "cycles"} <= set(walks[name])
            assert walks[name]["speed"].shape == walks[name]["time"].shape
        walked = {name for name in handle["Gaitcycle/AB02"] if "cycles" in handle[f"Gaitcycle/AB02/{name}"]}
        assert walked == set(constant)


def test_every_grid_task_is_walked_and_each_subject_walks_distinct_tasks(study):
    settings = load_walk_settings(study)
    plans = walk_tasks(study, settings, seed=study.seed)
    assert len(plans) == study.synthetic["n_subjects"]
    walked = set()
    for plan in plans.values():
        assert len(plan["constant"]) == len(set(plan["constant"])) == settings.constant
        assert len(plan["ramps"]) == settings.ramps and all(a != b for a, b in plan["ramps"])
        walked |= set(plan["constant"])
        assert set(plan["constant"]) | {t for ramp in plan["ramps"] for t in ramp} <= set(study.tasks)
    assert walked == set(study.tasks)


# ------------------------------------------------------------------ the walks themselves

def test_truth_from_the_heel_strikes(three):
    walk = load_walks(three[0], subjects=["AB01"])[0]
    truth = walk.truth()
    strikes = walk.heel_strikes
    assert list(truth.columns) == ["time_s", "phase", "phase_rate_hz", "speed_mps", "incline_deg"]
    assert truth["phase"].iloc[strikes].eq(0).all()
    assert truth["phase"].iloc[:strikes[0]].isna().all() and truth["phase"].iloc[strikes[-1] + 1:].isna().all()
    assert truth["phase_rate_hz"].iloc[strikes[-1] + 1:].isna().all()
    for start, stop in zip(strikes[:-1], strikes[1:]):
        stride_s = walk.time_s[stop] - walk.time_s[start]
        phase = truth["phase"].to_numpy()[start:stop]
        assert np.allclose(phase, (walk.time_s[start:stop] - walk.time_s[start]) / stride_s)
        assert np.allclose(truth["phase_rate_hz"].to_numpy()[start:stop], 1 / stride_s)
    assert np.array_equal(truth["speed_mps"], walk.speed_mps) and np.array_equal(truth["incline_deg"],
                                                                                 walk.incline_deg)


def test_truth_of_a_walk_made_by_hand():
    walk = Walk("AB01", "s1i0", "right", np.arange(10) / 100, {"hip": np.zeros(10)}, np.array([2, 6, 8]),
                np.ones(10), np.zeros(10), False)
    truth = walk.truth()
    expected = [np.nan, np.nan, 0, 0.25, 0.5, 0.75, 0, 0.5, 0, np.nan]
    assert np.allclose(truth["phase"], expected, equal_nan=True)
    assert np.allclose(truth["phase_rate_hz"], [np.nan, np.nan] + [25] * 4 + [50] * 3 + [np.nan], equal_nan=True)


def strides_of(walk: Walk, joint: str) -> np.ndarray:
    """The walk cut at its heel strikes, each stride resampled to the Gaitcycle's 150 samples."""
    angles, strikes = walk.angles_deg[joint], walk.heel_strikes
    return np.array([np.interp(GRID, np.arange(stop - start + 1) / (stop - start), angles[start:stop + 1])
                     for start, stop in zip(strikes[:-1], strikes[1:])])


def test_walks_vary_stride_to_stride_and_join_without_a_jump(three):
    path, small = three
    settings = load_walk_settings(small)
    for walk in load_walks(path) + load_walks(path, side="left"):
        seconds = np.diff(walk.time_s[walk.heel_strikes])
        assert 0.8 < seconds.mean() < 1.5 and np.std(seconds) > 0.3 * settings.stride_time_sd * seconds.mean()
        for joint in small.joints:
            assert strides_of(walk, joint).std(axis=0).mean() > 0.5  # stride-to-stride variation, in degrees
            # Without the cross-fade the stride-specific part jumps ~1 deg at each heel strike (second
            # difference ~1 deg); joined, the curve there bends as it does elsewhere (median ~0.05-0.3 deg).
            bend = np.abs(np.diff(walk.angles_deg[joint], 2))[walk.heel_strikes[1:-1] - 1]
            assert np.median(bend) < 0.5, (walk.trial, walk.side, joint, bend)


def test_stride_times_follow_speed_and_ramps_stay_between_their_tasks(three):
    path, small = three
    settings = load_walk_settings(small)
    walks = load_walks(path)
    for walk in walks:
        strikes = walk.heel_strikes
        if walk.ramped:
            first, last = (parse_trial_name(name) for name in walk.trial.split("_")[1:])
            inside = slice(strikes[0], strikes[-1] + 1)
            start, stop = walk.time_s[strikes[0]], walk.time_s[strikes[-1]]
            ramp = (walk.time_s[inside] - start) / (stop - start)
            assert np.allclose(walk.speed_mps[inside], first[0] + ramp * (last[0] - first[0]))
            assert np.allclose(walk.incline_deg[inside], first[1] + ramp * (last[1] - first[1]))
            assert walk.speed_mps[0] == first[0] and walk.incline_deg[-1] == last[1]
        else:
            assert not np.ptp(walk.speed_mps) and not np.ptp(walk.incline_deg)
    constant = [w for w in walks if not w.ramped]
    speed = np.array([w.speed_mps[0] for w in constant])
    seconds = np.array([np.diff(w.time_s[w.heel_strikes]).mean() for w in constant])
    nominal = settings.stride_time_s(speed)
    assert np.all(np.abs(seconds / nominal - 1) < 0.15)  # within the subjects' own cadence
    assert np.polyfit(speed, seconds, 1)[0] < 0  # faster walking, shorter strides


def test_a_constant_walk_carries_its_subjects_traits(three):
    """Cut at its heel strikes and resampled to 150 samples, a walk's strides are its subject's Gaitcycle strides
    at that task, within their stride-to-stride spread, and nearer them than any other subject's."""
    path, small = three
    gait = load_incline_experiment(path, joints=small.joints)
    for walk in (w for w in load_walks(path) if not w.ramped):
        task = parse_trial_name(walk.trial)
        for joint in small.joints:
            mean = strides_of(walk, joint).mean(axis=0)
            distance = {subject: float(np.sqrt(np.mean((mean - np.median(gait.strides[(subject,) + task][joint],
                                                                           axis=0)) ** 2)))
                        for subject in gait.subjects}
            own = gait.strides[(walk.subject,) + task][joint]
            spread = 1.4826 * np.median(np.abs(own - np.median(own, axis=0)), axis=0)  # robust: there are outliers
            assert distance[walk.subject] < 1.5 * np.median(spread), (walk.subject, walk.trial, joint, distance)
            assert min(distance, key=distance.get) == walk.subject, (walk.trial, joint, distance)


# ------------------------------------------------------------------ the real file's layout, by hand

def write_real_layout(path, *, names=("speed", "incline"), values=(1.0, 5.0), n=400, frames=(30, 140, 255, 370)):
    """A tiny file as the real InclineExperiment.mat lays out one continuous trial (AB01, s1i5): what
    gaitlib.data.synth_walks writes, but written here independently of it. ``frames``: the heel strikes as MATLAB
    numbers them, from 1."""
    samples = np.arange(n)
    with h5py.File(path, "w") as handle:
        walk = handle.create_group("Continuous/AB01/s1i5")
        walk.create_dataset("time", data=(samples / 100.0)[None, :])
        refs = handle.create_group("#refs#")
        cells = np.empty((2, len(names)), dtype=h5py.ref_dtype)
        for k, (name, value) in enumerate(zip(names, values)):
            cells[0, k] = refs.create_dataset(f"n{k}", data=np.array([[ord(c)] for c in name], np.uint16)).ref
            cells[1, k] = refs.create_dataset(f"v{k}", data=np.array([[value]])).ref
        walk.create_dataset("description", data=cells, dtype=h5py.ref_dtype)
        for side in ("left", "right"):
            for k, joint in enumerate(("pelvis", "hip", "knee", "ankle", "foot")):
                angles = np.zeros((3, n))
                angles[0] = 10 * k + np.sin(samples / 20.0) + (side == "left")
                angles[1] = -99.0  # frontal: not the sagittal row
                walk.create_dataset(f"kinematics/jointangles/{side}/{joint}", data=angles)
            points = np.array(frames, float)
            frame = points[:-1, None] + GRID[None, :] * np.diff(points)[:, None]  # each stride's 150 samples
            handle.create_dataset(f"Gaitcycle/AB01/s1i5/cycles/{side}/frame", data=frame)
    return path


def test_real_layout_round_trip(tmp_path):
    path = write_real_layout(tmp_path / "InclineExperiment.mat")
    assert has_walks(path)
    (walk,) = load_walks(path, joints=("hip", "ankle"))
    assert (walk.subject, walk.trial, walk.side, walk.ramped) == ("AB01", "s1i5", "right", False)
    assert walk.heel_strikes.tolist() == [29, 139, 254, 369]  # MATLAB's 1-based frames, 0-based here
    samples = np.arange(400)
    assert np.array_equal(walk.angles_deg["hip"], 10 + np.sin(samples / 20.0))
    assert np.array_equal(walk.angles_deg["ankle"], 30 + np.sin(samples / 20.0))
    assert np.all(walk.speed_mps == 1.0) and np.all(walk.incline_deg == 5.0)
    assert np.array_equal(walk.time_s, samples / 100.0)
    (left,) = load_walks(path, side="left", joints=("knee",))
    assert np.array_equal(left.angles_deg["knee"], 21 + np.sin(samples / 20.0))


def test_description_read_by_its_names_whatever_their_order(tmp_path):
    path = write_real_layout(tmp_path / "f.mat", names=("incline", "speed"), values=(-7.5, 0.8))
    (walk,) = load_walks(path)
    assert walk.speed_mps[0] == 0.8 and walk.incline_deg[0] == -7.5


# ------------------------------------------------------------------ errors name the file and the key

def test_a_file_without_continuous_walks(tmp_path):
    path = tmp_path / "f.mat"
    with h5py.File(path, "w") as handle:
        handle.create_group("Gaitcycle")
    assert not has_walks(path)
    with pytest.raises(DataFileError, match=r"f\.mat: no group 'Continuous'.*Gaitcycle.*no continuous walks"):
        load_walks(path)
    with h5py.File(path, "a") as handle:
        handle.create_group("Continuous")
    assert not has_walks(path)
    with pytest.raises(DataFileError, match=r"f\.mat: the group 'Continuous' holds no recordings"):
        load_walks(path)
    assert not has_walks(tmp_path / "cycles.parquet") and not has_walks(tmp_path)


def test_a_missing_key_is_named(tmp_path):
    path = write_real_layout(tmp_path / "f.mat")
    with h5py.File(path, "a") as handle:
        del handle["Continuous/AB01/s1i5/kinematics/jointangles/right/knee"]
    load_walks(path, joints=("hip",))
    with pytest.raises(DataFileError, match=r"f\.mat: Continuous/AB01/s1i5: missing key "
                                            r"kinematics/jointangles/right/knee"):
        load_walks(path)
    with h5py.File(path, "a") as handle:
        del handle["Gaitcycle/AB01/s1i5/cycles/right"]
    with pytest.raises(DataFileError, match=r"f\.mat: Gaitcycle/AB01/s1i5: missing key cycles/right/frame"):
        load_walks(path, joints=("hip",))


def test_a_heel_strike_outside_the_walk(tmp_path):
    path = write_real_layout(tmp_path / "f.mat", n=400, frames=(30, 140, 255, 401))  # frame 401 of 400
    with pytest.raises(DataFileError, match=r"f\.mat: Gaitcycle/AB01/s1i5/cycles/right/frame: heel strikes at "
                                            r"samples \[401\].*outside the walk's 400 samples"):
        load_walks(path)


def test_nan_is_named(tmp_path):
    path = write_real_layout(tmp_path / "f.mat")
    with h5py.File(path, "a") as handle:
        handle["Continuous/AB01/s1i5/kinematics/jointangles/right/hip"][0, 100] = np.nan
        handle["Continuous/AB01/s1i5/kinematics/jointangles/right/knee"][0, 5] = np.nan  # before the first strike
    load_walks(path, joints=("knee",))
    with pytest.raises(DataFileError, match=r"f\.mat: Continuous/AB01/s1i5/kinematics/jointangles/right/hip: 1 NaN"):
        load_walks(path)
    with h5py.File(path, "a") as handle:
        handle["Gaitcycle/AB01/s1i5/cycles/right/frame"][1, 0] = np.nan
    with pytest.raises(DataFileError, match=r"f\.mat: Gaitcycle/AB01/s1i5/cycles/right/frame: NaN heel strikes"):
        load_walks(path, joints=("knee",))


def test_an_unknown_subject_is_named(tiny):
    with pytest.raises(DataFileError, match=r"tiny\.mat: no continuous walks of subjects \['AB09'\]"):
        load_walks(tiny, subjects=["AB09"])
    assert {w.subject for w in load_walks(tiny, subjects=["AB02"])} == {"AB02"}


def test_walk_settings_errors_name_the_file_and_key(study, tmp_path):
    params = shutil.copytree(study.params_dir, tmp_path / "params")
    text = (params / "estimation.yaml").read_text()
    (params / "estimation.yaml").write_text(text.replace("  strides: 12 ", "  strides: twelve "))
    with pytest.raises(ParamsError, match=r"estimation\.yaml: walks\.strides = 'twelve': expected an integer"):
        load_walk_settings(dataclasses.replace(study, params_dir=params))
    (params / "estimation.yaml").write_text(text.replace("  margin:", "  margins:"))
    with pytest.raises(ParamsError, match=r"estimation\.yaml: missing key walks\.margin"):
        load_walk_settings(dataclasses.replace(study, params_dir=params))
