"""The task grid and the splits from the data (docs/study.md 17)."""

from __future__ import annotations

import json

import pytest

from gaitlib.common.config import ParamsError, grid_of_tasks, load_case, splits

# The paper's split lists as params/cases listed them before the rule (docs/study.md 3): the rule must give them.
EMBRY_CASE1 = [(0.8, -10.0), (0.8, -5.0), (0.8, 0.0), (0.8, 5.0), (0.8, 10.0), (1.0, -7.5), (1.0, -2.5), (1.0, 2.5),
               (1.0, 7.5), (1.2, -10.0), (1.2, -5.0), (1.2, 0.0), (1.2, 5.0), (1.2, 10.0)]
EMBRY_CASE2 = sorted(EMBRY_CASE1 + [(0.8, 7.5), (1.0, 10.0)])


def test_the_rule_gives_the_papers_lists_on_the_embry_grid(study):
    assert len(study.tasks) == 27
    assert load_case(1, study) == EMBRY_CASE1  # the same tasks in the same order
    assert load_case(2, study) == EMBRY_CASE2
    split = splits(study)
    assert len(split["case1"]["test"]) == 13 and len(split["case2"]["test"]) == 11


def test_the_rule_on_the_reznick_grid(study):
    grid = study.with_grid([1.2, 0.8, 1.0], [10, -10, 0, 5, -5])  # any order: sorted
    assert grid.tasks[:2] == [(0.8, -10.0), (0.8, -5.0)] and len(grid.tasks) == 15
    case1, case2 = load_case(1, grid), load_case(2, grid)
    assert case1 == [(0.8, -10.0), (0.8, 0.0), (0.8, 10.0), (1.0, -5.0), (1.0, 5.0), (1.2, -10.0), (1.2, 0.0),
                     (1.2, 10.0)]
    assert set(case2) - set(case1) == {(0.8, 5.0), (1.0, 10.0)}  # (lowest speed, 2nd-highest), (2nd speed, highest)


def test_grids_that_cannot_hold_a_split_are_refused(study, tmp_path):
    with pytest.raises(ParamsError, match=r"2 speed\(s\) \[0\.8, 1\.0\] x 2 incline\(s\).*at least 2 speeds x 3"):
        study.with_grid([0.8, 1.0], [0, 5])
    counts = {(s, i): 5 for s in (0.8, 1.0) for i in (-5, 0, 5)}
    counts[(1.0, 5)] = 1
    del counts[(0.8, 0)]
    with pytest.raises(ParamsError, match=r"data\.parquet: .*fewer than 2 subjects: 0\.8 m/s, \+0 deg: 0 subject"
                                          r"\(s\); 1\.0 m/s, \+5 deg: 1 subject"):
        grid_of_tasks(counts, "data.parquet")
    assert grid_of_tasks({(s, i): 2 for s in (0.8, 1.0) for i in (-5, 0, 5)}, "x") == ((0.8, 1.0), (-5.0, 0.0, 5.0))


def test_a_case_that_adds_nothing_and_an_off_grid_calibration_are_refused(study, tmp_path):
    import dataclasses
    import shutil

    from gaitlib.common.runs import grid_record

    # 3 x 4: Case 2's added tasks, (0.8, 2nd-highest) and (1.0, highest), fall on the checkerboard's own
    four = study.with_grid([0.8, 1.0, 1.2], [-5, 0, 5, 10])
    with pytest.raises(ParamsError, match=r"case2\.yaml: .*every added task .* already trains"):
        load_case(2, four)
    params = tmp_path / "params"
    shutil.copytree(study.params_dir, params)
    (params / "cases" / "case2.yaml").write_text("rule: checkerboard\nadd:\n  - [0, 9]\n")
    with pytest.raises(ParamsError, match=r"case2\.yaml: add entry \[0, 9\] is outside the 3 x 9 task grid"):
        load_case(2, dataclasses.replace(study, params_dir=params))
    off = study.with_grid([0.8, 1.2, 1.4], [-10, 0, 10])
    with pytest.raises(ParamsError, match=r"calibration_task \[1\.0, 0\.0\] is not on the data's task grid"):
        grid_record(off, "x")


def test_the_output_folders_grid_is_the_one_every_stage_reads(study, tmp_path):
    from gaitlib.common.runs import grid_record, study_for

    assert study_for(tmp_path) == study  # no grid.json yet: the params' grid
    reznick = study.with_grid([0.8, 1.0, 1.2], [-10, -5, 0, 5, 10])
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "grid.json").write_text(json.dumps(grid_record(reznick, "Reznick 2021")))
    here = study_for(tmp_path)
    assert here.tasks == reznick.tasks and load_case(2, here) == load_case(2, reznick)
    record = json.loads((tmp_path / "data" / "grid.json").read_text())
    assert record["n_tasks"] == 15 and record["calibration_task"] == [1.0, 0.0]
    assert len(record["cases"]["case1"]["train"]) + len(record["cases"]["case1"]["test"]) == 15
    (tmp_path / "data" / "grid.json").write_text("{}")
    with pytest.raises(ParamsError, match=r"grid\.json: not a task grid written by preprocessing"):
        study_for(tmp_path)
