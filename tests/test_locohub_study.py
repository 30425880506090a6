"""The whole smoke study on a 3 x 5 grid read from a LocoHub 2.0 file (docs/study.md 17): through the batch, with
LOSO, the periodic ablation and personalization, every table and figure on the data's 15 tasks, labelled with the data
set's name. The batch is conftest's ``locohub_study``, which tests/test_generalization.py also reads."""

from __future__ import annotations

import json

import pandas as pd

from conftest import LOCOHUB_INCLINES, LOCOHUB_NAME, failed_logs


def test_smoke_study_on_a_3x5_grid_in_locohub_format(locohub_study):
    assert locohub_study.marked_synthetic  # gaitlib's own mark: the stand-in stays labelled synthetic
    done = locohub_study.first
    assert done.returncode == 0, failed_logs(locohub_study.out, done)
    check_outputs(locohub_study.out)


def check_outputs(out):

    reading = json.loads((out / "data" / "source.json").read_text())["reading"]
    assert reading["release"] == ["2.0"] and reading["left_out"] == {}  # conftest writes the file in 2.0's spelling
    record = json.loads((out / "data" / "grid.json").read_text())
    assert record["n_tasks"] == 15 and record["inclines_deg"] == LOCOHUB_INCLINES and record["dataset"] == LOCOHUB_NAME
    assert [len(record["cases"][c]["train"]) for c in ("case1", "case2")] == [8, 10]
    tasks = {tuple(t) for split in record["cases"]["case1"].values() for t in split}
    assert len(tasks) == 15

    def task_set(frame):
        return {(float(s), float(i)) for s, i in zip(frame["speed"], frame["incline"])}

    assert task_set(pd.read_csv(out / "data" / "targets.csv")) == tasks
    for case, n_test in ((1, 7), (2, 5)):
        errors = pd.read_csv(out / "runs" / f"case{case}" / "gru-proposed" / "seed1" / "errors.csv")
        assert task_set(errors) == tasks and len(errors) == 15 * 3
        assert len(task_set(errors[errors["split"] == "test"])) == n_test
        for name in ("basis", "interp", "fsm"):
            assert task_set(pd.read_csv(out / "baselines" / f"case{case}" / name / "errors.csv")) == tasks
    tables = out / "tables"
    for path in sorted(tables.glob("*.md")):
        text = path.read_text()
        assert "SYNTHETIC" not in text, path.name
    for name in ("T3_g_case1", "T4_g_case2", "loso", "T10_personalization"):
        assert (tables / f"{name}.md").read_text().startswith(f"**{LOCOHUB_NAME}: "), name
    loso = pd.read_csv(tables / "loso.csv")
    assert {"gru", "basis", "interp"} <= set(loso["model"]) and set(loso["n_subjects"]) == {1}
    personal = pd.read_csv(tables / "T10_personalization.csv")
    assert len(personal) and {"gru", "basis"} <= set(personal["model"])
    figures = {p.name for p in (out / "figures").glob("*.png")}
    assert {"tasks_overview.png", "F2_mean_se.png", "loso.png"} <= figures
    assert any(name.startswith("heatmap_test_g_case1") for name in figures)
    index = (out / "reports" / "index.html").read_text()
    assert "SYNTHETIC DATA" not in index and f"{LOCOHUB_NAME}: Gait-model study: report" in index
    assert "15 tasks: speeds [0.8, 1.0, 1.2] m/s x inclines [-10.0, -5.0, 0.0, 5.0, 10.0] deg" in index
    assert "case1: 8 train / 7 test" in index
