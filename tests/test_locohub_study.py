"""The whole smoke study on a 3 x 5 grid read from the LocoHub format (STUDY.md 17): through the batch, with
LOSO and personalisation, every table and figure on the data's 15 tasks, labelled with the data set's name."""

from __future__ import annotations

import json

import pandas as pd

from conftest import failed_logs, run_batch

REZNICK_INCLINES = [-10, -5, 0, 5, 10]
NAME = "reznick_like_3x5"


def test_smoke_study_on_a_3x5_grid_in_locohub_format(tmp_path, study):
    from gaitlib.data import load_incline_experiment
    from gaitlib.data.locohub import read_locohub, write_locohub
    from gaitlib.data.synth import write_synthetic

    grid = study.with_grid(study.speeds, REZNICK_INCLINES)
    gait = load_incline_experiment(write_synthetic(tmp_path / "standin.mat", grid), joints=study.joints)
    marked = write_locohub(gait, tmp_path / "standin.parquet", study.joints)
    assert read_locohub(marked).synthetic  # gaitlib's own mark: the stand-in stays labelled synthetic
    data = tmp_path / f"{NAME}.parquet"
    pd.read_parquet(marked).to_parquet(data, index=False)  # without the mark: as a downloaded data set
    out = tmp_path / "out"
    # One learned model (the DNN would add its loss ablation) and one LOSO fold keep it a smoke test; the periodic
    # ablation is tests/test_generalization.py's, on the Embry grid.
    done = run_batch(out, "--data-path", str(data), "--models", "gru", "--cases", "1", "2", "--only", "main",
                     "loso", "personal", "--loso-subjects", "AB01", "--jobs", "2", timeout=1800)
    assert done.returncode == 0, failed_logs(out, done)
    check_outputs(out)


def check_outputs(out):

    record = json.loads((out / "data" / "grid.json").read_text())
    assert record["n_tasks"] == 15 and record["inclines_deg"] == REZNICK_INCLINES and record["dataset"] == NAME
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
        assert (tables / f"{name}.md").read_text().startswith(f"**{NAME}: "), name
    loso = pd.read_csv(tables / "loso.csv")
    assert {"gru", "basis", "interp"} <= set(loso["model"]) and set(loso["n_subjects"]) == {1}
    personal = pd.read_csv(tables / "T10_personalization.csv")
    assert len(personal) and {"gru", "basis"} <= set(personal["model"])
    figures = {p.name for p in (out / "figures").glob("*.png")}
    assert {"tasks_overview.png", "F2_mean_se.png", "loso.png"} <= figures
    assert any(name.startswith("heatmap_test_g_case1") for name in figures)
    index = (out / "reports" / "index.html").read_text()
    assert "SYNTHETIC DATA" not in index and f"{NAME}: Gait-model study: report" in index
    assert "15 tasks: speeds [0.8, 1.0, 1.2] m/s x inclines [-10.0, -5.0, 0.0, 5.0, 10.0] deg" in index
    assert "case1: 8 train / 7 test" in index
