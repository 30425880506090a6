"""A synthetic stand-in for ``InclineExperiment.mat``, written in the real file's layout.

It is *not* the real data. Its curves, subjects and strides are ``synth_curves``' (docs/study.md section 1); this
writes them as the Gaitcycle group's strides per subject, trial and leg, a few gross outliers among them and a few
more marked bad in ``stepsout``, and the same subjects' continuous walks, at constant tasks and on ramps between
them, as its ``Continuous`` group (``synth_walks``).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from gaitlib.common.config import Study

from .loader import N_PHASE, SYNTHETIC_ATTR, trial_name
from .synth_curves import (
    FINE_PHASE,
    draw_subject_strides,
    draw_subject_traits,
    mean_curve,
    subject_name,
    with_outlier,
)
from .synth_walks import load_walk_settings, write_walks


def _write_matlab(group: h5py.Group, name: str, values: np.ndarray) -> None:
    """Write an array as MATLAB v7.3 does: transposed (column-major), class attribute set."""
    dataset = group.create_dataset(name, data=np.asarray(values, dtype=float).T)
    dataset.attrs["MATLAB_class"] = np.bytes_("double")


def _write_matlab_empty(group: h5py.Group, name: str) -> None:
    """An empty MATLAB array: a uint64 array of its dimensions, flagged MATLAB_empty."""
    dataset = group.create_dataset(name, data=np.array([0, 0], dtype=np.uint64))
    dataset.attrs["MATLAB_class"] = np.bytes_("double")
    dataset.attrs["MATLAB_empty"] = np.uint8(1)


MAT_HEADER = (b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: gaitlib.data.synth (SYNTHETIC stand-in). "
              b"HDF5 schema 1.00 .")


def subject_names(study: Study) -> list[str]:
    return [subject_name(k) for k in range(1, int(study.synthetic["n_subjects"]) + 1)]


def write_synthetic(path: Path | str, study: Study, seed: int | None = None) -> Path:
    """Write the synthetic file (all subjects, 27 trials, both legs, and their continuous walks); same seed, same
    bytes."""

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(study.seed if seed is None else seed)
    cfg = study.synthetic
    # As in the real file (docs/study.md section 1): heel strike to the next heel strike inclusive,
    # phi_i = i / 149, so samples 0 and 149 are the same instant of the (periodic) cycle.
    phase = np.arange(N_PHASE) / (N_PHASE - 1)
    joints = tuple(study.joints)
    walk_settings = load_walk_settings(study)  # before writing anything: a bad params file leaves no file
    tmp = path.with_name(path.name + ".tmp")
    # What each subject is (its traits, per side and joint, and its offset at each task): the walks reuse it.
    subject_traits: dict[str, dict] = {}
    task_offsets: dict[tuple[str, float, float, str, str], float] = {}
    with h5py.File(tmp, "w", userblock_size=512) as handle:
        handle.attrs[SYNTHETIC_ATTR] = np.uint8(1)
        handle.create_group("Continuous")
        root = handle.create_group("Gaitcycle")
        for number in range(1, int(cfg["n_subjects"]) + 1):
            name = subject_name(number)
            subject = root.create_group(name)
            _write_matlab(subject, "subjectdetails", rng.normal([1.75, 70, 25], [0.08, 10, 4])[None, :])
            traits = subject_traits[name] = {side: draw_subject_traits(rng, joints, phase)
                                             for side in ("left", "right")}
            for speed in study.speeds:
                for incline in study.inclines:
                    trial = subject.create_group(trial_name(speed, incline))
                    population = {j: mean_curve(j, speed, incline, FINE_PHASE) for j in joints}
                    n_strides = int(rng.integers(cfg["strides"][0], cfg["strides"][1] + 1))
                    for side in ("left", "right"):
                        offsets: list[float] = []
                        strides = {j: draw_subject_strides(rng, population[j], traits[side][j], n_strides, phase,
                                                       offsets) for j in joints}
                        for j, offset in zip(joints, offsets):
                            task_offsets[(name, float(speed), float(incline), side, j)] = offset
                        bad = np.flatnonzero(rng.random(n_strides) < cfg["stepsout_fraction"])
                        outliers = np.flatnonzero(rng.random(n_strides) < cfg["outlier_fraction"])
                        for j in joints:
                            for k in outliers:
                                if rng.random() < 0.5:
                                    strides[j][k] = with_outlier(rng, strides[j][k], phase)
                            for k in bad:  # what the lab flagged: a lost foot contact
                                strides[j][k] = np.roll(strides[j][k], N_PHASE // 3) + 20
                            _write_matlab(trial, f"kinematics/jointangles/{side}/{j}/x", strides[j])
                        if bad.size:
                            _write_matlab(trial, f"stepsout/{side}", (bad + 1)[None, :])
                        else:
                            _write_matlab_empty(trial, f"stepsout/{side}")
        # After every Gaitcycle draw, from the walks' own stream: the Gaitcycle arrays are those of a file
        # written before the walks existed (tests/test_continuous.py holds them to that file's digest).
        write_walks(handle, study, walk_settings, subject_traits, task_offsets,
                    seed=study.seed if seed is None else seed)
    with open(tmp, "r+b") as raw:
        raw.write(MAT_HEADER.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM")
    tmp.replace(path)
    return path
