"""The LocoHub phase-indexed reader and writer (docs/study.md 17): a round trip, and errors that name the fault."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gaitlib.data import DataFileError, load_gait
from gaitlib.data.locohub import ANGLE_COLUMNS, read_locohub, write_locohub


@pytest.fixture(scope="module")
def stand_in(synthetic_outputs, tmp_path_factory, study):
    """The synthetic stand-in as the .mat loader reads it, and the same strides written as LocoHub parquet."""
    _, result = synthetic_outputs
    path = write_locohub(result.gait, tmp_path_factory.mktemp("locohub") / "standin.parquet", study.joints)
    return result.gait, path


def test_same_stand_in_from_mat_and_parquet_gives_identical_targets(stand_in, study):
    from gaitlib.data.preprocess import compute_targets

    gait, path = stand_in
    again = load_gait(path, joints=study.joints)  # dispatched on the suffix
    assert again.subjects == gait.subjects and again.tasks == gait.tasks
    for key, angles in gait.strides.items():
        for joint in study.joints:
            np.testing.assert_allclose(again.strides[key][joint], angles[joint], rtol=0, atol=1e-9)
    ours, theirs = compute_targets(again, study), compute_targets(gait, study)
    np.testing.assert_allclose(ours.mean, theirs.mean, atol=1e-9)
    np.testing.assert_allclose(ours.se, theirs.se, atol=1e-9)
    np.testing.assert_array_equal(ours.n_subjects, theirs.n_subjects)


def test_a_folder_of_files_and_the_format_recorded(stand_in, tmp_path, study, heavy_files):
    from gaitlib.study.preprocessing import preprocess

    gait, path = stand_in
    table = pd.read_parquet(path)
    folder = tmp_path / "reznick_like"
    folder.mkdir()
    for subject, rows in table.groupby("subject"):
        rows.to_parquet(folder / f"{subject}.parquet", index=False)
    assert read_locohub(folder).subjects == gait.subjects
    done = preprocess(str(folder), tmp_path / "out", study=study)
    import json

    source = json.loads((tmp_path / "out" / "data" / "source.json").read_text())
    assert source["format"] == "locohub-phase-indexed" and source["dataset"] == "reznick_like"
    assert not done.targets.synthetic and len(done.targets.tasks) == 27


def _broken(path, tmp_path, change):
    table = pd.read_parquet(path)
    table = change(table)
    target = tmp_path / "broken.parquet"
    table.to_parquet(target, index=False)
    return target


@pytest.mark.parametrize("change, message", [
    (lambda t: t.drop(columns=[ANGLE_COLUMNS["knee"]]), "missing angle column.*knee_flexion_angle_ipsi_rad"),
    (lambda t: t.drop(index=t.index[3]), r"subject AB01, task .*step 0: 149 samples"),
    (lambda t: t.assign(task_info="speed_m_s:1.0"), "no walking task with both speed_m_s and incline_deg"),
    (lambda t: t.assign(task_info=t["task_info"].str.replace("treadmill:true", "treadmill:false")),
     "no walking task"),
])
def test_bad_files_name_the_fault(stand_in, tmp_path, change, message):
    _, path = stand_in
    with pytest.raises(DataFileError, match=message):
        read_locohub(_broken(path, tmp_path, change))


def test_not_parquet_and_missing(tmp_path):
    bad = tmp_path / "x.parquet"
    bad.write_text("not parquet")
    with pytest.raises(DataFileError, match="not a readable parquet file"):
        read_locohub(bad)
    with pytest.raises(DataFileError, match="data file not found"):
        read_locohub(tmp_path / "none.parquet")


def test_command_line_writes_the_stand_in(tmp_path, child_processes):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "gaitlib.data.locohub", "--output", str(tmp_path / "s.parquet")],
                          capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(read_locohub(tmp_path / "s.parquet").subjects) == 10
