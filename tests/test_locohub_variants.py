"""Every published variant of the LocoHub standard (docs/study.md 17) reads to the same targets as the same strides
written in today's variant; what was read and left out is recorded; errors name the file, column or cycle and the
variant. The files are written by tests/locohub_fixtures.py, not by gaitlib."""

from __future__ import annotations

import json

import locohub_fixtures as fx
import numpy as np
import pandas as pd
import pytest

from gaitlib.data import DataFileError, GaitData
from gaitlib.data.locohub import read_locohub
from gaitlib.data.preprocess import compute_targets

# Measured on these fixtures (the stand-in's mean curves with per-subject and per-stride variation): periodic linear
# resampling of the exclusive grid k/150 to i/149 moves a stride by at most 0.050 deg, the targets' mean by at most
# 0.026 deg and their SE by at most 0.016 deg (an SE here is 1-3 deg).
RESAMPLED_STRIDE_DEG, RESAMPLED_TARGET_DEG = 0.06, 0.03
EXACT = 1e-9
MISSING = (("S02", 1.2, 5.0),)


def _truth(missing=()) -> GaitData:
    return GaitData("truth", "right", False, fx.truth_strides("inclusive", missing=missing))


def _written(kind: str, path):
    """(file, the strides it holds on the study's grid, the tolerance, tasks not recorded) for each variant."""
    inclusive, exclusive = fx.truth_strides("inclusive"), fx.truth_strides("exclusive")
    if kind == "key:value (today's)":
        return fx.write_key_value(inclusive, path), EXACT, ()
    if kind == "2.0 with JSON and identity columns":
        return fx.write_2_0(inclusive, path), EXACT, ()
    if kind == "2.0 mixing cycles and ensemble curves":
        return fx.write_2_0(inclusive, path, ensemble=True), EXACT, ()
    if kind == "2.0 with a left-only subject":
        return fx.write_2_0(inclusive, path, reference_side={"S03": "left"}), EXACT, ()
    if kind == "2.0 with a subject missing one task":
        return fx.write_2_0(fx.truth_strides("inclusive", missing=MISSING), path), EXACT, MISSING
    if kind == "phase fraction, _left_/_right_, a left-only subject":
        return fx.write_left_right(exclusive, path, left_only=("S03",)), RESAMPLED_STRIDE_DEG, ()
    if kind == "phase fraction, _l/_r degrees, free text with condition columns":
        return fx.write_oldest(exclusive, path), RESAMPLED_STRIDE_DEG, ()
    if kind == "phase fraction, _right_ only":
        return fx.write_left_right(exclusive, path, sides=("right",)), RESAMPLED_STRIDE_DEG, ()
    if kind == "phase fraction, _left_ only":
        return fx.write_left_right(exclusive, path, sides=("left",)), RESAMPLED_STRIDE_DEG, ()
    if kind == "phase fraction, _l/_r degrees, no task_id":
        return fx.write_oldest(exclusive, path, task_id=False), RESAMPLED_STRIDE_DEG, ()
    if kind == "phase fraction, _l only, no task_id":
        return fx.write_oldest(exclusive, path, task_id=False, sides=("l",)), RESAMPLED_STRIDE_DEG, ()
    raise KeyError(kind)


VARIANTS = ["key:value (today's)", "2.0 with JSON and identity columns", "2.0 mixing cycles and ensemble curves",
            "2.0 with a left-only subject", "2.0 with a subject missing one task",
            "phase fraction, _left_/_right_, a left-only subject",
            "phase fraction, _l/_r degrees, free text with condition columns",
            "phase fraction, _right_ only", "phase fraction, _left_ only", "phase fraction, _l/_r degrees, no task_id",
            "phase fraction, _l only, no task_id"]


@pytest.mark.parametrize("kind", VARIANTS)
def test_each_variant_reads_to_the_targets_of_todays(kind, tmp_path, study):
    path, tolerance, missing = _written(kind, tmp_path / "data.parquet")
    truth = _truth(missing)
    today = read_locohub(fx.write_key_value(truth.strides, tmp_path / "today.parquet"), study.joints)
    gait = read_locohub(path, study.joints)
    assert gait.subjects == truth.subjects and sorted(gait.strides) == sorted(truth.strides)
    assert {type(part) for key in gait.strides for part in key} <= {str, float}  # not NumPy's: they go into YAML
    for key, angles in truth.strides.items():
        for joint in study.joints:
            np.testing.assert_allclose(gait.strides[key][joint], angles[joint], rtol=0, atol=tolerance)
    ours, theirs = compute_targets(gait, study), compute_targets(today, study)
    target_tolerance = EXACT if tolerance == EXACT else RESAMPLED_TARGET_DEG
    np.testing.assert_allclose(ours.mean, theirs.mean, rtol=0, atol=target_tolerance)
    np.testing.assert_allclose(ours.se, theirs.se, rtol=0, atol=target_tolerance)
    np.testing.assert_array_equal(ours.n_subjects, theirs.n_subjects)
    if missing:
        task = theirs.tasks.index((1.2, 5.0))
        assert set(ours.n_subjects[task]) == {3}


def test_what_was_read_and_left_out_is_recorded(tmp_path, study):
    subjects = 4
    two = read_locohub(fx.write_2_0(fx.truth_strides(), tmp_path / "two.parquet", ensemble=True,
                                    reference_side={"S03": "left"}), study.joints).reading
    assert two["release"] == ["2.0"] and two["variant"].startswith("LocoHub 2.0 (JSON task_info")
    assert two["phase"] == {"grid": {"inclusive": 108}}
    assert two["sides"]["subjects"]["S03"] == "ipsi (reference_side left)"
    assert two["sides"]["subjects"]["S01"] == "ipsi (reference_side right)"
    assert two["left_out"] == {f"task {t}": 2 * subjects * fx.N for t in fx.OTHER_TASKS} | {  # cycles and means
        "observation_type ensemble_curve": 36 * fx.N}
    old = read_locohub(fx.write_oldest(fx.truth_strides("exclusive"), tmp_path / "old.parquet"), study.joints).reading
    assert old["release"] == ["earliest release"] and "resampled" in old["phase"]
    assert old["phase"]["grid"] == {"exclusive, resampled": 108}
    assert set(old["sides"]["subjects"].values()) == {"right"}
    assert old["left_out"]["cycles of the left leg, not read"] == 108
    assert old["angles"]["knee"] == ["knee_angle_s_l (deg)", "knee_angle_s_r (deg)"]
    lr = read_locohub(fx.write_left_right(fx.truth_strides("exclusive"), tmp_path / "lr.parquet", left_only=("S03",)),
                      study.joints).reading
    assert lr["sides"]["subjects"]["S03"] == "left" and lr["sides"]["subjects"]["S01"] == "right"
    assert lr["left_out"]["cycles of the left leg, not read"] == 81


@pytest.mark.parametrize("sides, read", [(("right",), "right"), (("left",), "left")])
def test_a_file_of_one_leg_reads_that_leg_and_records_it(sides, read, tmp_path, study):
    """A _left_/_right_ file with one leg's columns only: that leg for every subject, whichever the study prefers,
    and nothing counted as the other leg left out (the file has none)."""
    path = fx.write_left_right(fx.truth_strides("exclusive"), tmp_path / "one.parquet", sides=sides)
    for preferred in ("right", "left"):
        gait = read_locohub(path, study.joints, side=preferred)
        assert gait.side == read and gait.reading["sides"]["in_file"] == [read]
        assert set(gait.reading["sides"]["subjects"].values()) == {read}
        assert gait.reading["left_out"] == {} and gait.reading["cycles_read"] == 108
        assert gait.reading["angles"]["knee"] == [f"knee_flexion_angle_{read}_rad (rad)"]


def test_a_folder_of_one_leg_files_and_two_leg_files(tmp_path, study):
    """Per-subject files, some with one leg's columns: each subject's leg by the rule, the folder read as one."""
    truth = fx.truth_strides("exclusive")
    folder = tmp_path / "folder"
    folder.mkdir()
    for subject in ("S01", "S02", "S03", "S04"):
        mine = {key: angles for key, angles in truth.items() if key[0] == subject}
        if subject == "S03":
            fx.write_left_right(mine, folder / f"{subject}.parquet", sides=("left",))
        else:
            fx.write_left_right(mine, folder / f"{subject}.parquet")
    reading = read_locohub(folder, study.joints).reading
    assert reading["sides"]["in_file"] == ["left", "right"]
    assert reading["sides"]["subjects"] == {"S01": "right", "S02": "right", "S03": "left", "S04": "right"}
    assert reading["left_out"] == {"cycles of the left leg, not read": 81} and reading["cycles_read"] == 108


def test_without_task_id_a_task_is_its_name_and_condition_columns(tmp_path, study):
    """The earliest files: two tasks of one name (level_walking at 0.8 and 1.0 m/s) are two tasks, each step one
    cycle; the cycle identity read is recorded."""
    truth = fx.truth_strides("exclusive")
    gait = read_locohub(fx.write_oldest(truth, tmp_path / "umich_like.parquet", task_id=False), study.joints)
    assert sorted(gait.strides) == sorted(truth)
    assert {len(angles["knee"]) for angles in gait.strides.values()} == {3}
    assert gait.reading["cycle_identity"] == "subject + task + walking_speed + incline + step"
    assert gait.reading["cycles_read"] == 108
    with_id = read_locohub(fx.write_oldest(truth, tmp_path / "gtech_like.parquet"), study.joints).reading
    assert with_id["cycle_identity"] == "subject + task_id + step"
    two = read_locohub(fx.write_2_0(fx.truth_strides(), tmp_path / "two.parquet"), study.joints).reading
    assert two["cycle_identity"] == "subject + observation_id"


def test_a_reference_side_with_both_legs_keeps_the_studys(tmp_path, study):
    """2.0 cycles of both legs for one subject: the right leg's are read, the left leg's counted as left out."""
    strides = fx.truth_strides()
    right = fx.write_2_0(strides, tmp_path / "r.parquet", others=False)
    left = fx.write_2_0({k: {j: v + 10 for j, v in a.items()} for k, a in strides.items()}, tmp_path / "l.parquet",
                        reference_side="left", others=False)
    both = pd.concat([pd.read_parquet(right), pd.read_parquet(left).assign(
        observation_id=lambda t: t["observation_id"] + "_left")], ignore_index=True)
    both.to_parquet(tmp_path / "both.parquet", index=False)
    gait = read_locohub(tmp_path / "both.parquet", study.joints)
    np.testing.assert_allclose(gait.strides[("S01", 1.0, 0.0)]["knee"], strides[("S01", 1.0, 0.0)]["knee"], atol=EXACT)
    assert gait.reading["left_out"]["cycles of the other reference_side"] == 108
    assert read_locohub(tmp_path / "l.parquet", study.joints, side="left").reading["left_out"] == {}


def test_cohorts_are_kept_apart(tmp_path, study):
    strides = fx.truth_strides()
    table = pd.read_parquet(fx.write_key_value(strides, tmp_path / "able.parquet"))
    stroke = table.assign(task=table["task"] + "_stroke", subject="P" + table["subject"])
    pd.concat([table, stroke]).to_parquet(tmp_path / "mixed.parquet", index=False)
    mixed = read_locohub(tmp_path / "mixed.parquet", study.joints)
    assert mixed.subjects == ["S01", "S02", "S03", "S04"] and mixed.reading["cohort"] is None
    assert mixed.reading["left_out"]["task level_walking_stroke"] == 36 * fx.N
    stroke.to_parquet(tmp_path / "stroke.parquet", index=False)
    only = read_locohub(tmp_path / "stroke.parquet", study.joints)
    assert only.reading["cohort"] == "stroke" and only.subjects == ["PS01", "PS02", "PS03", "PS04"]
    two = pd.concat([stroke, stroke.assign(task=table["task"] + "_amputee")])
    two.to_parquet(tmp_path / "two.parquet", index=False)
    with pytest.raises(DataFileError, match="several cohorts .amputee, stroke."):
        read_locohub(tmp_path / "two.parquet", study.joints)


def _variant_file(kind: str, tmp_path, change=None):
    writers = {"2.0": lambda p: fx.write_2_0(fx.truth_strides(), p),
               "key:value": lambda p: fx.write_key_value(fx.truth_strides(), p),
               "oldest": lambda p: fx.write_oldest(fx.truth_strides("exclusive"), p),
               "no task_id": lambda p: fx.write_oldest(fx.truth_strides("exclusive"), p, task_id=False),
               "left and right": lambda p: fx.write_left_right(fx.truth_strides("exclusive"), p),
               "right only": lambda p: fx.write_left_right(fx.truth_strides("exclusive"), p, sides=("right",)),
               "left only": lambda p: fx.write_left_right(fx.truth_strides("exclusive"), p, sides=("left",))}
    path = writers[kind](tmp_path / f"{kind.replace(':', '')}.parquet")
    if change is not None:
        change(pd.read_parquet(path)).to_parquet(path, index=False)
    return path


def _drop_one_sample(table: pd.DataFrame) -> pd.DataFrame:
    first = table[(table["subject"] == "S02") & (table["task_id"] == "level_walking_1_0") & (table["step"] == 1)]
    return table.drop(index=first.index[5])


def _drop_one_sample_by_conditions(table: pd.DataFrame) -> pd.DataFrame:
    """As ``_drop_one_sample``, in a file without task_id: the task by its name and condition columns."""
    first = table[(table["subject"] == "S02") & (table["task"] == "level_walking") & (table["walking_speed"] == 1.0)
                  & (table["incline"] == 0.0) & (table["step"] == 1)]
    return table.drop(index=first.index[5])


@pytest.mark.parametrize("kind, change, message", [
    ("2.0", lambda t: t.drop(columns=["phase_ipsi"]), "a table without a phase column"),
    ("key:value", lambda t: t.drop(columns=["phase_ipsi"]).assign(time_s=0.0), "time-indexed continuous recording"),
    ("key:value", lambda t: t.drop(columns=["phase_ipsi"]), "not a LocoHub phase-indexed table of any release"),
    ("key:value", lambda t: t.drop(columns=[c for c in t.columns if "_angle_" in c]),
     r"looks like LocoHub key:value release .*no joint angle column"),
    ("2.0", lambda t: t.drop(columns=["knee_flexion_angle_ipsi_rad"]),
     r"looks like LocoHub 2.0 .*missing angle column\(s\) for knee: expected e.g. knee_flexion_angle_ipsi_rad"),
    ("2.0", lambda t: t.drop(columns=["observation_type"]), r"looks like LocoHub 2.0 .*missing column\(s\) "
     "observation_type"),
    ("key:value", lambda t: t.assign(hip_flexion_angle_ipsi_rad=np.degrees(t["hip_flexion_angle_ipsi_rad"])),
     "column hip_flexion_angle_ipsi_rad is labelled radians but its values span .* they look like degrees"),
    ("oldest", lambda t: t.assign(ankle_angle_s_r=np.radians(t["ankle_angle_s_r"])),
     r"looks like LocoHub earliest release .*column ankle_angle_s_r holds degrees .* they look like radians"),
    ("oldest", _drop_one_sample, r"looks like LocoHub earliest release .*subject S02, task level_walking "
     r"\(1 m/s, \+0 deg\), task_id level_walking_1_0, step 1: 149 samples"),
    ("oldest", lambda t: t.drop(columns=["walking_speed"]), "task_info is free text .* no walking_speed and incline"),
    ("no task_id", _drop_one_sample_by_conditions, r"looks like LocoHub earliest release .*subject S02, task "
     r"level_walking \(1 m/s, \+0 deg\), step 1: 149 samples"),
    ("no task_id", lambda t: t.drop(columns=["walking_speed"]),
     r"missing column\(s\) task_id \(a file without task_id needs the condition columns walking_speed and incline\)"),
    ("right only", lambda t: t.drop(columns=[c for c in t.columns if "_angle_" in c]),
     "no joint angle column of any release: missing, for one side at least, hip_flexion_angle_right_rad, "
     "knee_flexion_angle_right_rad, ankle_dorsiflexion_angle_right_rad"),
    ("left and right", lambda t: t.drop(columns=["knee_flexion_angle_left_rad"]),
     r"the left side is half present: missing column\(s\) knee_flexion_angle_left_rad"),
    ("left and right", lambda t: t.drop(columns=["hip_flexion_angle_right_rad", "ankle_dorsiflexion_angle_left_rad"]),
     r"the left side is half present: missing column\(s\) ankle_dorsiflexion_angle_left_rad; the right side is half "
     r"present: missing column\(s\) hip_flexion_angle_right_rad"),
    ("left only", lambda t: t.drop(columns=["ankle_dorsiflexion_angle_left_rad"]),
     r"missing angle column\(s\) for ankle: expected e.g. ankle_dorsiflexion_angle_left_rad"),
    ("2.0", lambda t: t.assign(task_info="speed 1.2"), r"task_info 'speed 1.2' is not a JSON object"),
    ("2.0", lambda t: t.assign(observation_type="ensemble_curve"),
     r"no individual_cycle rows, only ensemble_curve \(\d+ rows\)"),
    ("2.0", lambda t: t.assign(observation_type="continuous_recording"), "only continuous_recording"),
    ("key:value", lambda t: t.assign(task=t["task"].str.replace("walking", "running")), "no walking task"),
    ("key:value", lambda t: t.assign(task_info=t["task_info"].str.replace("incline_deg:-5", "incline_deg:5")),
     "task decline_walking has incline_deg \\+5: downhill is a negative incline"),
    ("key:value", lambda t: t.assign(phase_ipsi=t["phase_ipsi"] * 0.5), "phase_ipsi runs 0 to 50, on neither "
     "published grid"),
    ("key:value", lambda t: t.assign(knee_flexion_angle_ipsi_rad=np.where(t.index == 7, np.nan,
                                                                           t["knee_flexion_angle_ipsi_rad"])),
     "subject S01, task decline_walking .*step 0: NaN or inf in the ipsi knee angle"),
])
def test_errors_name_the_file_the_column_or_cycle_and_the_variant(kind, change, message, tmp_path, study):
    path = _variant_file(kind, tmp_path, change)
    with pytest.raises(DataFileError, match=message) as caught:
        read_locohub(path, study.joints)
    assert str(path) in str(caught.value)


def test_an_unreadable_parquet_file(tmp_path, study):
    good = _variant_file("2.0", tmp_path)
    bad = tmp_path / "truncated.parquet"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DataFileError, match=f"{bad}: not a readable parquet file"):
        read_locohub(bad, study.joints)


def test_nothing_is_written_before_the_whole_file_is_read(tmp_path, study):
    """A fault in the last cycle of the file: preprocessing stops before its output folder holds anything."""
    from gaitlib.study.preprocessing import preprocess

    def break_last(table):
        last = table[(table["subject"] == "S04") & (table["task_id"] == "incline_walking_1.2_5")]
        return table.drop(index=last.index[-1])

    path = _variant_file("oldest", tmp_path, break_last)
    out = tmp_path / "out"
    with pytest.raises(DataFileError, match="subject S04, task incline_walking .*149 samples"):
        preprocess(str(path), out, study=study)
    assert not (out / "data").exists() and not (out / "figures").exists()


def test_preprocessing_records_the_variant_in_source_json(tmp_path, study, heavy_files):
    from gaitlib.study.preprocessing import preprocess

    path = fx.write_oldest(fx.truth_strides("exclusive"), tmp_path / "gtech_like.parquet")
    preprocess(str(path), tmp_path / "out", study=study)
    source = json.loads((tmp_path / "out" / "data" / "source.json").read_text())
    assert source["dataset"] == "gtech_like" and source["reading"]["release"] == ["earliest release"]
    assert "periodic linear interpolation" in source["reading"]["phase"]["resampled"]
    assert source["reading"]["left_out"]["task run"] == 4 * fx.N


def test_preprocessing_records_the_leg_and_cycle_identity_in_source_json(tmp_path, study, heavy_files):
    """A file of the left leg only and without task_id: the leg read and the cycle identity used, in source.json."""
    from gaitlib.study.preprocessing import preprocess

    path = fx.write_oldest(fx.truth_strides("exclusive"), tmp_path / "umich_like.parquet", task_id=False, sides=("l",))
    preprocess(str(path), tmp_path / "out", study=study)
    reading = json.loads((tmp_path / "out" / "data" / "source.json").read_text())["reading"]
    assert reading["sides"]["in_file"] == ["left"]
    assert reading["sides"]["subjects"] == {f"S0{k}": "left" for k in range(1, 5)}
    assert reading["cycle_identity"] == "subject + task + walking_speed + incline + step"
    assert reading["angles"]["hip"] == ["hip_angle_s_l (deg)"] and "cycles of the right leg, not read" not in (
        reading["left_out"])


def test_the_bench_row_reads_a_stand_in_with_unused_columns(tmp_path, child_processes):
    """One subject's 2.0 stand-in (15 walking and 9 stair and running tasks of 20 cycles each) with 5 unused columns:
    the row has the file's size and the 300 walking cycles the reader kept, and locohub.csv and .md hold that row."""
    from gaitlib.experiments.bench_locohub import measure, write

    frame = measure(rows=60_000, unused=5, log=lambda _: None)
    row = frame.iloc[0]
    assert (row["rows"], row["unused_columns"], row["walking_cycles"]) == (24 * 20 * fx.N, 5, 15 * 20)
    assert row["rows_per_s"] == pytest.approx(row["rows"] / row["read_s"])
    assert 0 < row["imports_mib"] <= row["peak_mib"] < row["peak_budget_mib"]
    folder = write(frame, tmp_path)
    assert pd.read_csv(folder / "locohub.csv").iloc[0]["walking_cycles"] == 300
    table = (folder / "locohub.md").read_text()
    assert f"| 72,000 | 5 | {row['file_mib']:.0f} | 300 | {row['read_s']:.1f} |" in table
    assert f"Peak resident memory within the budget of {int(row['peak_budget_mib'])} MiB" in table
