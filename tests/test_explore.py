"""The explorer (notebooks/07_explore, gaitlib.explore): what it draws is the controller's own curve, the personalized
curve is ``Controller.personalized``'s, the notebook runs headless under papermill, and its redraw is benchmarked."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gaitlib.deploy import controller as controller_module
from gaitlib.evaluation.run_models import find_run_models
from gaitlib.explore import SEED_MEAN, Explorer, query_choice, read_strides_csv, write_strides_csv
from gaitlib.explore.view import PHASE

from conftest import KERNEL, REPO

JOINTS = ("hip", "knee", "ankle")


def test_strides_csv_round_trip_and_errors(tmp_path):
    strides = np.random.default_rng(3).normal(size=(2, 150, 3))
    path = write_strides_csv(strides, JOINTS, tmp_path / "strides.csv")
    np.testing.assert_allclose(read_strides_csv(path, JOINTS), strides)
    frame = pd.read_csv(path)
    frame.drop(columns="knee").to_csv(tmp_path / "no_knee.csv", index=False)
    with pytest.raises(ValueError, match=r"no_knee.csv: lacks columns \['knee'\]"):
        read_strides_csv(tmp_path / "no_knee.csv", JOINTS)
    frame.iloc[:-1].to_csv(tmp_path / "short.csv", index=False)
    with pytest.raises(ValueError, match="short.csv: stride 1 has 149 rows"):
        read_strides_csv(tmp_path / "short.csv", JOINTS)
    frame.assign(hip=frame["hip"].where(frame.index != 5)).to_csv(tmp_path / "nan.csv", index=False)
    with pytest.raises(ValueError, match="nan.csv: contains empty, NaN"):
        read_strides_csv(tmp_path / "nan.csv", JOINTS)
    with pytest.raises(FileNotFoundError, match="missing.csv"):
        read_strides_csv(tmp_path / "missing.csv", JOINTS)


def test_a_page_address_chooses_the_view():
    assert query_choice("") == {}
    assert query_choice("model=bilstm_bigru&case=2&speed_mps=1.05&incline_deg=6.5&seed=3") == {
        "model": "bilstm_bigru", "case": 2, "speed_mps": 1.05, "incline_deg": 6.5, "seed": 3}
    assert query_choice("seed=mean") == {"seed": SEED_MEAN}
    with pytest.raises(ValueError, match=r"unknown key 'speed' \(known: model, case"):
        query_choice("speed=1.0")
    with pytest.raises(ValueError, match="speed_mps='fast' is not a number"):
        query_choice("speed_mps=fast")
    with pytest.raises(ValueError, match="case given 2 times"):
        query_choice("case=1&case=2")


def test_no_study_is_a_clear_error(outputs_copy):
    assert find_run_models(outputs_copy) == []
    with pytest.raises(FileNotFoundError, match="no trained run with a controller.npz"):
        Explorer(outputs_copy)


def _legend(explorer) -> list[str]:
    return [text.get_text() for text in explorer.figure.joint_axes[0].get_legend().get_texts()]


def test_drawn_curves_are_the_controllers(smoke_batch):
    out, _ = smoke_batch
    explorer = Explorer(out, model="gru", case=1, seed=SEED_MEAN, speed_mps=1.07, incline_deg=3.3)
    files = explorer.run.controller_files
    assert len(files) == 2, "the smoke profile trains 2 seeds"
    members = [controller_module.load(f) for f in files]
    curves = explorer.curves()
    np.testing.assert_allclose(curves.model, np.mean([c(PHASE, 3.3, 1.07) for c in members], axis=0), atol=1e-6)
    assert curves.data.task == (1.0, 2.5) and curves.data.speed_offset_mps == pytest.approx(-0.07)
    assert set(curves.baselines) == {"basis", "interp"}
    explorer.choose(explorer.run, explorer.run.seeds[1])
    np.testing.assert_array_equal(explorer.curves().model, members[1](PHASE, 3.3, 1.07))
    image, title = explorer.draw()
    assert image[:8] == b"\x89PNG\r\n\x1a\n" and "1.07 m/s" in title and "seed" in title
    assert "personalized" not in _legend(explorer) and "model" in _legend(explorer)  # nothing personalized yet
    # outside the trained range: the controller's own error, and the query stays where it was
    with pytest.raises(ValueError, match="speed_mps = 1.3 is outside the trained range"):
        explorer.set_query(1.3, 0.0)
    assert explorer.speed_mps == pytest.approx(1.07)


def test_personalized_curve_is_the_controllers(smoke_batch, tmp_path):
    out, _ = smoke_batch
    explorer = Explorer(out, model="dnn-proposed", case=1, seed=1, speed_mps=0.9, incline_deg=-4.0)
    subject = explorer.data.subjects()[0]
    explorer.personalize("held-out subject", subject, n_strides=3, method="offset")
    strides = explorer.data.subject_strides(subject, 3)
    expected = controller_module.load(explorer.run.controller_files[0]).personalized(strides, 1.0, 0.0, "offset")
    drawn = explorer.curves()
    np.testing.assert_array_equal(drawn.personal, expected(PHASE, -4.0, 0.9))
    assert not np.allclose(drawn.personal, drawn.model), "personalizing changed nothing"
    assert "offset" in explorer.personal_note and subject in explorer.personal_note
    explorer.draw()
    assert "personalized" in _legend(explorer)
    # the same strides from a CSV give the same controller; the export reloads to the same curve
    csv = write_strides_csv(strides, explorer.data.joints, tmp_path / "mine.csv")
    explorer.personalize("CSV file", csv_path=str(csv), method="offset", calibration=(1.0, 0.0))
    np.testing.assert_array_equal(explorer.curves().personal, drawn.personal)
    saved = explorer.export_controller(tmp_path / "controller.npz")
    np.testing.assert_array_equal(controller_module.load(saved)(PHASE, -4.0, 0.9), drawn.personal)
    table = pd.read_csv(explorer.export_csv(tmp_path / "curve.csv"))
    np.testing.assert_allclose(table["knee_personalized"], drawn.personal[:, 1], rtol=1e-6)
    assert {"hip_model", "ankle_data_mean", "ankle_data_se", "knee_basis", "hip_interp"} <= set(table.columns)
    explorer.choose(explorer.run, SEED_MEAN)
    with pytest.raises(ValueError, match="personalize first"):
        explorer.export_controller(tmp_path / "none.npz")


def test_a_baseline_is_drawn_and_personalized_like_a_trained_run(smoke_batch, tmp_path):
    """Every run answers one interface: the FSM baseline is chosen, drawn from its controller.npz, personalized
    and exported as a learned run's seed is."""
    out, _ = smoke_batch
    explorer = Explorer(out, model="fsm", case=2, speed_mps=1.07, incline_deg=3.3, export_dir=tmp_path / "explore")
    assert explorer.run.kind == "baseline" and explorer.run.seeds == (None,) and explorer.seed_label() == "one fit"
    fsm = controller_module.load(out / "baselines" / "case2" / "fsm" / "controller.npz")
    np.testing.assert_array_equal(explorer.curves().model, fsm(PHASE, 3.3, 1.07))
    assert set(explorer.curves().baselines) == {"basis", "interp"}
    subject = explorer.data.subjects()[0]
    explorer.personalize("held-out subject", subject, n_strides=3, method="offset")
    saved = explorer.export_controller(tmp_path / "fsm.npz")
    expected = fsm.personalized(explorer.data.subject_strides(subject, 3), 1.0, 0.0, "offset")
    np.testing.assert_array_equal(controller_module.load(saved)(PHASE, 3.3, 1.07), expected(PHASE, 3.3, 1.07))
    assert explorer.export_csv().name.startswith("curve-case2-fsm-1.07mps")


def test_the_widgets_switch_between_a_baseline_and_a_trained_run(smoke_batch, tmp_path):
    """The seed list follows the run: a baseline's one fit, then a trained run's seeds and their mean; each switch
    redraws the view's title from the run chosen."""
    from gaitlib.explore import explorer_widget

    out, _ = smoke_batch
    widgets = explorer_widget(out, model="fsm", case=1, export_dir=tmp_path)
    assert [label for label, _ in widgets.seed.options] == ["one fit"] and widgets.seed.value == SEED_MEAN
    assert "FSM (baseline), case 1, one fit" in widgets.title.value
    gru = next(k for k, run in enumerate(widgets.explorer.runs) if run.model == "gru" and run.case == 1)
    widgets.model.value = gru
    assert [label for label, _ in widgets.seed.options] == ["mean of seeds", "seed 1", "seed 2"]
    assert "GRU (proposed), case 1, mean of 2 seeds" in widgets.title.value
    widgets.seed.value = 2
    widgets.model.value = next(k for k, run in enumerate(widgets.explorer.runs) if run.name == "interp"
                               and run.case == 1)
    assert widgets.explorer.seed is None and "Interpolation (baseline), case 1" in widgets.title.value


def test_opening_draws_the_first_view_only_and_writes_nothing(smoke_batch, tmp_path, monkeypatch):
    """The first view needs the live figure: the walk is drawn when its tab is shown, the subjects come from
    data/source.json (the strides are read to personalize), and nothing is written before Export."""
    import json

    from gaitlib.baselines.fsm import FSMModel
    from gaitlib.explore import explorer_widget

    out, _ = smoke_batch
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    widgets = explorer_widget(out, export_dir=tmp_path / "explore")
    assert widgets.image.value[:4] == b"\x89PNG" and widgets.walk_image.value == b""
    assert widgets.explorer.data._gait is None
    assert list(widgets.subject.options) == json.loads((out / "data" / "source.json").read_text())["subjects"]
    widgets.tabs.selected_index = 1  # the walk tab
    assert widgets.walk_image.value[:4] == b"\x89PNG"
    drawn = widgets.walk_image.value
    widgets.model.value = next(k for k, run in enumerate(widgets.explorer.runs) if run.model == "gru")
    assert widgets.walk_image.value not in (b"", drawn), "the walk on screen follows the run"
    assert not (tmp_path / "explore").exists() and {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before
    # the nearest grid task is the FSM baseline's rule, on every grid task
    data, targets = widgets.explorer.data, widgets.explorer.data.targets
    fsm = FSMModel().fit(targets, list(targets.tasks), data.study)
    speeds, inclines = np.meshgrid(np.linspace(0.75, 1.25, 11), np.linspace(-10, 10, 17))
    for speed, incline in zip(speeds.ravel(), inclines.ravel()):
        expected = fsm.train_tasks[int(fsm.nearest_index(np.array([speed]), np.array([incline]))[0])]
        assert data.nearest(speed, incline).task == expected, (speed, incline)
    # a page whose address asks for another view gets it; one that asks for the default keeps the first build
    monkeypatch.setenv("QUERY_STRING", "case=2&seed=1")
    asked = explorer_widget(out, page=True, model="gru", case=1, export_dir=tmp_path / "explore")
    assert asked.explorer.run.case == 2 and asked.explorer.seed == 1


def test_notebook_runs_headless(smoke_batch, tmp_path, child_processes):
    import papermill

    out, _ = smoke_batch
    executed = tmp_path / "07_explore.ipynb"
    papermill.execute_notebook(str(REPO / "notebooks" / "07_explore.ipynb"), str(executed), kernel_name=KERNEL,
                               parameters={"output_dir": str(out), "export_dir": str(tmp_path / "explore"),
                                           "save_view": True}, progress_bar=False)
    figures = sorted(p.name for p in (tmp_path / "explore").glob("*.png"))
    assert figures == ["explore-walk.png", "explore.png"]
    assert (tmp_path / "explore" / "explore.png").stat().st_size > 20_000
    from PIL import Image

    with Image.open(tmp_path / "explore" / "explore-walk.png") as walk:
        assert walk.size[1] > 800, "the walk's figure lacks the estimate's rows (phase, its error, speed, incline)"
    assert not (out / "explore").exists(), "the shared smoke batch was written into"


def test_bench_measures_the_redraw(smoke_batch):
    from gaitlib.experiments.bench_measures import explorer_redraw

    out, _ = smoke_batch
    rows = explorer_redraw(out, repeats=3)
    assert [row["run"].split(",")[-1].strip() for row in rows] == ["seed 1", "mean of 2 seeds"]
    for row in rows:
        assert row["run"].startswith("GRU") and row["query_ms"] > 0
        assert row["redraw_to_query"] > 1, "a redraw queries the controller and renders: it cannot cost less"
