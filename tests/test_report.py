"""Tables, claims, figures and reports on a fake output folder whose errors are known by construction."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest
import yaml

from gaitlib.common.config import load_case, load_study
from gaitlib.data.preprocess import Targets
from gaitlib.data.synth import mean_curve
from gaitlib.evaluation import claims, study_tables
from gaitlib.evaluation.comparisons import COMPARISON_COLUMNS, LEARNED_MEAN, compare, learned_matrix, shared_test_tasks
from gaitlib.evaluation.e_statistic import E_COLUMNS
from gaitlib.evaluation.metrics import errors_frame, predictions_frame
from gaitlib.evaluation.row_order import BASELINES
from gaitlib.evaluation.runs_found import collect_errors, missing_runs
from gaitlib.report import figure_files
from gaitlib.report import html as report_html

REPO = Path(__file__).resolve().parent.parent
SE = 1.5
# Offset (deg) of each prediction from the data mean on test tasks (half of it on train tasks), Case 1.
# Built so that claims 1, 2, 3 and 5 hold and claim 4 fails (DNN-proposed only 3 % better than MAE).
OFFSETS = {"dnn": 3.0, "lstm": 1.8, "gru": 1.9, "bilstm": 2.4, "bigru": 2.2, "lstm_gru": 1.5,
           "bilstm_bigru": 2.0, "basis": 4.0, "fsm": 5.0, "interp": 4.5}
DNN_LOSSES = {"mae": 3.1, "mse": 4.5}
CASE_SCALE = {1: 1.0, 2: 0.8}  # Case 2 errors lower
JOINT_SCALE = {"hip": 1.0, "knee": 1.2, "ankle": 0.8}


@pytest.fixture(scope="module")
def study():
    return load_study()


def fake_targets(study) -> Targets:
    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    mean = np.array([[mean_curve(j, s, i, phase) for j in study.joints] for s, i in study.tasks]).transpose(0, 2, 1)
    n = np.full((len(study.tasks), len(study.joints)), 10)
    return Targets(list(study.tasks), tuple(study.joints), mean, np.full_like(mean, SE), n, synthetic=True)


def task_factor(study, task) -> float:
    """Varies g from task to task (the same for every model, so model ratios stay exact)."""
    s, i = study.task_index(task)
    return 1 + 0.05 * s + 0.02 * i


def offsets(study, targets: Targets, train: list, base: float) -> np.ndarray:
    train = set(train)
    out = np.empty_like(targets.mean)
    for t, task in enumerate(targets.tasks):
        for j, joint in enumerate(targets.joints):
            split_scale = 0.5 if task in train else 1.0
            out[t, :, j] = base * split_scale * task_factor(study, task) * JOINT_SCALE[joint]
    # A bump in mid-stance: g is the max, so the curve need not be a constant shift.
    return out * (0.6 + 0.4 * np.sin(np.pi * targets.phase))[None, :, None]


def tiny_notebook(path: Path, text: str, executed: bool = True) -> None:
    cell = nbformat.v4.new_code_cell(f"print({text!r})")
    if executed:
        cell.execution_count = 1
        cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text=f"NOTEBOOK-OUTPUT {text}\n")]
    nb = nbformat.v4.new_notebook(cells=[cell], metadata={"kernelspec": {"name": "python3",
                                                                         "display_name": "Python 3"}})
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)


SEEDS = [1, 2, 3, 4, 5]


def seed_factor(model: str, loss: str, case: int, seed: int) -> float:
    """Each model's error moves a little from seed to seed (3 % SD), differently per model and case."""
    rng = np.random.default_rng([sum(map(ord, model + loss)), case, seed])
    return float(1 + 0.03 * rng.standard_normal())


def write_run(folder: Path, study, targets: Targets, case: int, base: float, surface_mean: pd.DataFrame | None,
              notebook: str | None, seeds: list | None = None, name: tuple[str, str] = ("", "")) -> None:
    """A run folder; with ``seeds``, one seed<s>/ folder per seed and errors_seeds.csv, as training writes."""
    train = load_case(case, study)
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for k, seed in enumerate(seeds or [None]):
        factor = seed_factor(*name, case, seed) if seed is not None else 1.0
        pred = targets.mean + factor * offsets(study, targets, train, base)
        where = folder / f"seed{seed}" if seed is not None else folder
        where.mkdir(parents=True, exist_ok=True)
        errors = errors_frame(targets, pred, train)
        errors.to_csv(where / "errors.csv", index=False)
        frames.append(errors.assign(seed=seed))
        if k == 0:  # figures draw the first seed; the other seeds need only their errors
            predictions_frame(targets, pred).to_csv(where / "predictions.csv", index=False, float_format="%.4f")
            if surface_mean is not None:
                # 150 x 150 x 3 rows: written only where a figure reads it (models, proposed loss).
                surface = surface_mean.assign(pred=surface_mean["mean"] + base).drop(columns="mean")
                surface.to_csv(where / "surface.csv", index=False, float_format="%.4f")
    if seeds:
        pd.concat(frames).to_csv(folder / "errors_seeds.csv", index=False)
    if notebook:
        pd.DataFrame({"epoch": [1, 2], "loss": [2.0, 1.0]}).to_csv(folder / "history.csv", index=False)
        (folder / "params.yaml").write_text(yaml.safe_dump({"case": case}))
        tiny_notebook(folder / notebook, folder.name)


def make_output(root: Path, study, models: dict[int, list[tuple[str, str]]], baselines: dict[int, list[str]],
                notebooks: bool = True, seeds: list[int] = SEEDS) -> Path:
    """A fake output folder: models[case] = [(model, loss)], baselines[case] = [name]."""
    targets = fake_targets(study)
    (root / "data").mkdir(parents=True)
    targets.to_frame().to_csv(root / "data" / "targets.csv", index=False)
    (root / "data" / "source.json").write_text(json.dumps({"synthetic": True, "data_path": ""}))
    phase = np.arange(150) / 149
    inclines = np.linspace(-10, 10, 150)
    surface_mean = pd.DataFrame([{"phase": p, "incline": i, "joint": j, "mean": m}
                                 for j in study.joints for i in inclines
                                 for p, m in zip(phase, mean_curve(j, 1.0, i, phase))])
    for case, runs in models.items():
        for model, loss in runs:
            base = (OFFSETS[model] if loss == "proposed" else DNN_LOSSES[loss]) * CASE_SCALE[case]
            write_run(root / "runs" / f"case{case}" / f"{model}-{loss}", study, targets, case, base,
                      surface_mean if loss == "proposed" else None, "02_train.ipynb" if notebooks else None,
                      seeds, (model, loss))
    for case, names in baselines.items():
        for name in names:
            write_run(root / "baselines" / f"case{case}" / name, study, targets, case,
                      OFFSETS[name] * CASE_SCALE[case], None, None)
        if notebooks:
            tiny_notebook(root / "baselines" / f"case{case}" / "03_baselines.ipynb", f"baselines case{case}")
    if notebooks:
        tiny_notebook(root / "data" / "01_preprocess.ipynb", "preprocess")
    return root


FULL_RUNS = [(m, "proposed") for m in OFFSETS if m not in BASELINES] + [("dnn", "mae"), ("dnn", "mse")]


@pytest.fixture(scope="module")
def full(tmp_path_factory, study, heavy_files) -> Path:
    root = make_output(tmp_path_factory.mktemp("full") / "outputs", study, {1: FULL_RUNS, 2: FULL_RUNS},
                       {1: list(BASELINES), 2: list(BASELINES)})
    # Leftovers that must be ignored: a Staging scratch folder, an unexecuted notebook, a checkpoint.
    scratch = root / "runs" / "case1" / ".dnn-proposed.tmp-1234abcd"
    shutil.copytree(root / "runs" / "case1" / "dnn-proposed", scratch)
    (scratch / "errors_seeds.csv").write_text("speed,incline,split,joint,g,seed\n1.0,0.0,test,hip,999,1\n")
    tiny_notebook(root / "tables" / "04_report.ipynb", "report", executed=False)
    tiny_notebook(root / "data" / ".ipynb_checkpoints" / "01_preprocess-checkpoint.ipynb", "checkpoint")
    return root


@pytest.fixture(scope="module")
def reduced(tmp_path_factory, study, heavy_files) -> Path:
    """Only DNN, LSTM and GRU on Case 1, no baselines, no notebooks."""
    return make_output(tmp_path_factory.mktemp("reduced") / "outputs", study,
                       {1: [("dnn", "proposed"), ("lstm", "proposed"), ("gru", "proposed")]}, {}, notebooks=False)


def raw_errors(root: Path) -> dict[tuple[int, str, str], pd.DataFrame]:
    """The per-seed errors.csv files read directly (all seeds stacked, with a seed column; baselines seed NaN),
    keyed (case, model, loss): the test's own path to the numbers."""
    out = {}
    for path in (root / "runs").glob("case*/*/seed*/errors.csv"):
        run = path.parent.parent
        if not run.name.startswith("."):
            model, loss = run.name.rsplit("-", 1)
            key = (int(run.parent.name[4:]), model, loss)
            frame = pd.read_csv(path).assign(seed=int(path.parent.name[4:]))
            out[key] = pd.concat([out.get(key), frame]) if key in out else frame
    for path in (root / "baselines").glob("case*/*/errors.csv"):
        out[(int(path.parent.parent.name[4:]), path.parent.name, "")] = pd.read_csv(path).assign(seed=np.nan)
    return out


def stat(frame: pd.DataFrame, joint: str, split: str, how) -> float:
    """``how`` of g over one split's tasks for one joint, averaged over seeds."""
    per_seed = [how([r.g for r in group.itertuples() if r.joint == joint and r.split == split])
                for _, group in frame.groupby("seed", dropna=False)]
    return float(np.mean(per_seed))


def E_of(frame: pd.DataFrame, study, tasks=None) -> np.ndarray:
    """E per seed (sorted by seed), recomputed by hand: mean over test tasks of g, averaged over joints."""
    rows = frame[frame["split"] == "test"]
    if tasks is not None:
        rows = rows[[(s, i) in tasks for s, i in zip(rows["speed"], rows["incline"])]]
    return np.array([np.mean([group[group["joint"] == j]["g"].mean() for j in study.joints])
                     for _, group in rows.groupby("seed", dropna=False)])


def test_collect_errors(full, study):
    errors = collect_errors(full, study)
    assert list(errors.columns) == ["case", "model", "loss", "kind", "seed", "speed", "incline", "split", "joint", "g"]
    runs = errors.groupby(["case", "model", "loss", "kind"]).size()
    assert len(runs) == 2 * (9 + 3)
    assert (runs[runs.index.get_level_values("kind") == "model"] == 5 * 27 * 3).all()
    assert (runs[runs.index.get_level_values("kind") == "baseline"] == 27 * 3).all()
    baselines = errors[errors["kind"] == "baseline"]
    assert set(baselines["model"]) == set(BASELINES) and (baselines["loss"] == "").all()
    assert baselines["seed"].isna().all() and set(errors.loc[errors["kind"] == "model", "seed"]) == set(SEEDS)
    assert errors["g"].max() < 999  # the scratch folder was skipped
    assert missing_runs(collect_errors(full, study), study) == []


def test_g_tables_are_seed_means_of_the_errors_files(full, study):
    raw = raw_errors(full)
    study_tables.write_tables(full, study)
    for case, name in ((1, "T3_g_case1"), (2, "T4_g_case2")):
        wide = pd.read_csv(full / "tables" / f"{name}.csv")
        tidy = pd.read_csv(full / "tables" / f"{name}_tidy.csv", keep_default_na=False, na_values=[""])
        assert len(wide) == 27 and {"g", "g_sd", "n_seeds"} <= set(tidy.columns)
        assert {f"{m}/{j}" for m in OFFSETS for j in study.joints} <= set(wide.columns)
        for (c, model, loss), frame in raw.items():
            if c != case or loss not in ("proposed", ""):
                continue
            expected = frame.groupby(["speed", "incline", "joint"])["g"].agg(["mean", "std"])
            for (speed, incline, joint), row in expected.iterrows():
                got = wide[(wide["speed"] == speed) & (wide["incline"] == incline)]
                assert got[f"{model}/{joint}"].item() == pytest.approx(row["mean"])
                mine = tidy[(tidy["model"] == model) & (tidy["speed"] == speed) & (tidy["incline"] == incline)
                            & (tidy["joint"] == joint)]
                assert mine["n_seeds"].item() == (1 if loss == "" else 5)
                if loss:
                    assert mine["g_sd"].item() == pytest.approx(row["std"])
        assert (wide["split"] == "test").sum() == {1: 13, 2: 11}[case]
        html = (full / "tables" / f"{name}.html").read_text()
        assert "font-weight: bold" in html and "SYNTHETIC DATA" in html
        assert "SYNTHETIC DATA" in (full / "tables" / f"{name}.md").read_text()


def test_summary_tables_match_errors_files(full, study):
    raw = raw_errors(full)
    study_tables.write_tables(full, study)
    for case, name in ((1, "T5_summary_case1"), (2, "T6_summary_case2")):
        summary = pd.read_csv(full / "tables" / f"{name}.csv", keep_default_na=False, na_values=[""])
        assert set(summary["model"]) == set(OFFSETS) and len(summary) == len(OFFSETS) * 3
        for r in summary.itertuples():
            frame = raw[(case, r.model, "" if r.kind == "baseline" else "proposed")]
            assert r.mean_train == pytest.approx(stat(frame, r.joint, "train", np.mean))
            assert r.max_train == pytest.approx(stat(frame, r.joint, "train", np.max))
            assert r.mean_test == pytest.approx(stat(frame, r.joint, "test", np.mean))
            assert r.max_test == pytest.approx(stat(frame, r.joint, "test", np.max))
            if r.kind == "baseline":
                assert r.n_seeds == 1 and np.isnan(r.ci_low) and np.isnan(r.ci_high)
            else:
                assert r.n_seeds == 5 and r.ci_low < r.mean_test < r.ci_high
        assert "SYNTHETIC DATA" in (full / "tables" / f"{name}.md").read_text()


def test_E_table_and_comparisons(full, study):
    raw = raw_errors(full)
    study_tables.write_tables(full, study)
    E = pd.read_csv(full / "tables" / "E_summary.csv")
    E["loss"] = E["loss"].fillna("")
    assert list(E.columns) == E_COLUMNS
    for r in E.itertuples():
        per_seed = E_of(raw[(r.case, r.model, r.loss)], study)
        assert r.E == pytest.approx(per_seed.mean()) and r.n_seeds == len(per_seed)
    comparisons = pd.read_csv(full / "tables" / "comparisons.csv")
    assert list(comparisons.columns) == COMPARISON_COLUMNS
    pairs = set(zip(comparisons["case"].astype(str), comparisons["a"], comparisons["b"]))
    for case in ("1", "2"):
        for model in ("lstm", "gru", "bilstm", "bigru", "lstm_gru", "bilstm_bigru"):
            assert (case, f"{model}-proposed", "dnn-proposed") in pairs
        for model in study.model_names:
            assert all((case, f"{model}-proposed", b) in pairs for b in BASELINES)
        assert (case, LEARNED_MEAN, "fsm") in pairs and (case, "dnn-proposed", "dnn-mae") in pairs
    assert ("2 vs 1 (shared test tasks)", "case2 lstm-proposed", "case1 lstm-proposed") in pairs
    row = comparisons[(comparisons["case"].astype(str) == "1") & (comparisons["a"] == "lstm-proposed")
                      & (comparisons["b"] == "dnn-proposed")].iloc[0]
    lstm, dnn = E_of(raw[(1, "lstm", "proposed")], study), E_of(raw[(1, "dnn", "proposed")], study)
    assert row.reduction == pytest.approx(1 - lstm.mean() / dnn.mean())
    assert row.ci_low < row.reduction < row.ci_high and row.n_seeds == 5 and row.p_improvement == 1.0


def test_level_walking_and_loss_ablation(full, study):
    raw = raw_errors(full)
    study_tables.write_tables(full, study)
    level = pd.read_csv(full / "tables" / "T7_level_walking.csv", keep_default_na=False)
    assert set(level["model"]) == set(OFFSETS) and len(level) == len(OFFSETS) * 3
    for r in level.itertuples():
        for case in (1, 2):
            frame = raw[(case, r.model, "" if r.kind == "baseline" else "proposed")]
            g = [x.g for x in frame.itertuples() if x.speed == 1.0 and x.incline == 0.0 and x.joint == r.joint]
            assert getattr(r, f"g_case{case}") == pytest.approx(np.mean(g))
            assert getattr(r, f"split_case{case}") == "test"
    ablation = pd.read_csv(full / "tables" / "T8_loss_ablation.csv")
    assert len(ablation) == 2 * 3 * 3 and set(ablation["model"]) == {"dnn"}
    assert {"ci_low", "ci_high", "n_seeds"} <= set(ablation.columns) and (ablation["n_seeds"] == 5).all()
    for r in ablation.itertuples():
        frame = raw[(r.case, "dnn", r.loss)]
        assert r.mean_test == pytest.approx(stat(frame, r.joint, "test", np.mean))
        assert r.max_train == pytest.approx(stat(frame, r.joint, "train", np.max))


def test_claims_verdicts_by_construction(full, study):
    study_tables.write_tables(full, study)
    frame = pd.read_csv(full / "tables" / "claims.csv").set_index("id")
    assert frame.loc[1, "verdict"] == "holds"          # LSTM 40 %, GRU 37 % below DNN, CIs inside 25-55 %
    assert frame.loc[2, "verdict"] == "holds"          # LSTM+GRU has the smallest offset
    # 3: the learned mean beats basis by about 41 % (inside 20-50 %) but FSM by about 58 %: size fails.
    assert (frame.loc[3, "direction"], frame.loc[3, "size"], frame.loc[3, "verdict"]) == (
        "holds", "does not hold", "does not hold")
    assert frame.loc[4, "size"] == "does not hold"    # only about 3 % better than MAE
    assert frame.loc[4, "verdict"] == "does not hold"
    assert frame.loc[5, "verdict"] == "holds"          # Case 2 offsets are 0.8 x Case 1
    assert frame.loc[2, "size"] == "-" and (frame["missing"].fillna("") == "").all()
    raw = raw_errors(full)
    lstm, dnn = E_of(raw[(1, "lstm", "proposed")], study), E_of(raw[(1, "dnn", "proposed")], study)
    assert f"r = {100 * (1 - lstm.mean() / dnn.mean()):.1f} %, 95 % CI" in frame.loc[1, "numbers"]
    details = pd.read_csv(full / "tables" / "claims_detail.csv")
    claim5 = details[details["id"] == 5]
    assert len(claim5) == len(study.model_names)
    shared = shared_test_tasks(study)
    assert len(shared) == 11
    one = E_of(raw[(1, "gru", "proposed")], study, shared)
    two = E_of(raw[(2, "gru", "proposed")], study, shared)
    assert claim5[claim5["a"] == "case2 gru-proposed"]["reduction"].item() == pytest.approx(1 - two.mean() / one.mean())
    written = pd.read_csv(full / "tables" / "claims.csv")
    assert list(written["verdict"]) == list(frame["verdict"])
    assert "SYNTHETIC DATA" in (full / "tables" / "claims.md").read_text()


def test_claims_follow_the_data(full, study):
    """LSTM+GRU made much worse: claim 2 fails. Made equal to LSTM up to seed noise: inconclusive."""
    errors = collect_errors(full, study)
    mine = errors["model"] == "lstm_gru"
    worse = errors.copy()
    worse.loc[mine, "g"] *= 2
    verdicts = claims.check_claims(worse, study).set_index("id")["verdict"]
    assert verdicts[2] == "does not hold" and verdicts[1] == "holds" and verdicts[4] == "does not hold"
    noisy = errors.copy()
    lstm = noisy[noisy["model"] == "lstm"].sort_values(["case", "seed", "speed", "incline", "joint"])
    rng = np.random.default_rng(0)
    for case in (1, 2):
        for seed in SEEDS:
            where = mine & (noisy["case"] == case) & (noisy["seed"] == seed)
            source = lstm[(lstm["case"] == case) & (lstm["seed"] == seed)]
            ordered = noisy[where].sort_values(["speed", "incline", "joint"]).index
            noisy.loc[ordered, "g"] = source["g"].to_numpy() * (1 + 0.3 * rng.standard_normal())
    assert claims.check_claims(noisy, study).set_index("id").loc[2, "verdict"] == "inconclusive"


def test_missing_runs_give_not_run(reduced, study):
    missing = missing_runs(collect_errors(reduced, study), study)
    assert "runs/case1/lstm_gru-proposed" in missing and "baselines/case2/fsm" in missing
    assert "runs/case1/dnn-proposed" not in missing
    study_tables.write_tables(reduced, study)
    frame = pd.read_csv(reduced / "tables" / "claims.csv").set_index("id")
    assert (frame.loc[[1, 2, 3, 4, 5], "verdict"] == "not run").all()  # claim 1 also needs Case 2
    assert (frame.loc[[1, 3, 4], "size"] == "not run").all()  # a sized claim with a missing run: its size too
    assert (frame.loc[[2, 5], "size"] == "-").all()           # direction-only claims have no size
    assert "runs/case2/gru-proposed" in frame.loc[1, "missing"]
    assert "case 1: lstm-proposed vs dnn-proposed" in frame.loc[1, "numbers"]  # what exists is still shown
    written = study_tables.write_tables(reduced, study)
    assert all(p.is_file() for p in written)
    assert "No runs found" in (reduced / "tables" / "T6_summary_case2.md").read_text()
    assert pd.read_csv(reduced / "tables" / "T8_loss_ablation.csv")["loss"].tolist() == ["proposed"] * 3


@pytest.fixture(scope="module")
def figures(full, study) -> list[Path]:
    # Heat maps (seaborn redraws the figure per panel: seconds each) are checked on the reduced folder instead.
    return figure_files.write_figures(full, study_tables.build_tables(full, study), study, heatmaps=False)


def test_figures_exist(full, figures):
    names = {p.name for p in figures}
    expected = {"E_per_model.png", "F2_mean_se.png", "F3_predictions_case1.png", "F4_predictions_case2.png",
                "F5_wireframes_case1.png", "F5_wireframes_case2.png", "F6_wireframes_case1.png",
                "F6_wireframes_case2.png"}
    assert expected == names
    assert all((full / "figures" / n).stat().st_size > 5000 for n in names)


def test_build_reports(full, figures):
    index = report_html.build_reports(full)
    assert index == full / "reports" / "index.html"
    page = index.read_text()
    assert "<title>SYNTHETIC DATA" in page and "class='banner'" in page
    # Summary first: settings, the headline figure and the verdicts come before the details and notebooks.
    assert page.index("class='banner'") < page.index("E per model with 95 % CIs") < page.index("Verdicts") \
        < page.index("<h2>Details</h2>") < page.index("<h3>Notebooks</h3>")
    assert page.count("data:image/png;base64,") >= 4
    assert index.stat().st_size < 3_000_000
    assert all('alt="' in tag for tag in page.split("<img")[1:])
    for name in ("F5_wireframes_case1.png", "F6_wireframes_case2.png"):
        assert f"href='figures/{name}'" in page and (full / "reports" / "figures" / name).is_file()
    expected = ({"data.html", "baselines-case1.html", "baselines-case2.html"}
                | {f"runs-case{c}-{m}-{loss}.html" for c in (1, 2) for m, loss in FULL_RUNS})
    for name in expected:
        assert f"href='{name}'" in page
        rendered = (full / "reports" / name).read_text()
        assert "NOTEBOOK-OUTPUT" in rendered and "print(" not in rendered  # outputs kept, code hidden
    assert {p.name for p in (full / "reports").glob("*.html")} == expected | {"index.html"}
    assert "tables/04_report.ipynb: not executed" in page
    assert "does not hold" in page and "T8" in page and "5: [1, 2, 3, 4, 5]" in page
    summary = (full / "tables" / "results.md").read_text()
    assert "SYNTHETIC DATA" in summary and "| LSTM+GRU |" in summary and "**holds**" in summary


def test_report_notebook_runs_with_papermill(reduced, study, child_processes):
    import papermill

    out = reduced / "tables" / "04_report.ipynb"
    out.parent.mkdir(exist_ok=True)  # as the batch does; under xdist no other test of this module may have run here
    papermill.execute_notebook(str(REPO / "notebooks" / "04_report.ipynb"), str(out),
                               parameters={"output_dir": str(reduced)}, cwd=str(REPO),
                               kernel_name=os.environ.get("GAITLIB_KERNEL", "gaitlib"), progress_bar=False)
    assert (reduced / "tables" / "claims.csv").is_file()
    assert (reduced / "figures" / "F3_predictions_case1.png").is_file()
    assert (reduced / "figures" / "F5_wireframes_case1.png").is_file()
    assert {p.name for p in (reduced / "figures").glob("heatmap_*.png")} == {
        f"heatmap_test_g_case1_{m}.png" for m in ("dnn", "lstm", "gru")}
    assert not list((reduced / "figures").glob("F6_*.png"))  # no combined model was run
    executed = nbformat.read(out, as_version=4)
    assert any(o.get("data", {}).get("image/png") for c in executed.cells for o in c.get("outputs", []))
    index = report_html.build_reports(reduced, study)
    assert "href='tables.html'" in index.read_text()


@pytest.mark.parametrize("name", sorted(p.stem for p in (REPO / "notebooks").glob("*.ipynb")))
def test_committed_notebook_is_clean(name):
    nb = nbformat.read(REPO / "notebooks" / f"{name}.ipynb", as_version=4)
    assert nb.metadata.kernelspec.name == "gaitlib"  # the kernel `make setup` registers
    assert any("parameters" in c.metadata.get("tags", []) for c in nb.cells)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")


def test_a_half_rerun_run_is_left_out_not_mixed(full, study, tmp_path):
    """A rerun that replaced seed 2 and then failed leaves errors_seeds.csv from the old run: never used."""
    root = tmp_path / "outputs"
    shutil.copytree(full, root, ignore=shutil.ignore_patterns("reports", "figures"))
    seed2 = root / "runs" / "case1" / "gru-proposed" / "seed2" / "errors.csv"
    frame = pd.read_csv(seed2)
    frame["g"] *= 1.1
    frame.to_csv(seed2, index=False)
    errors = collect_errors(root, study)
    assert not ((errors["case"] == 1) & (errors["model"] == "gru")).any()
    assert "runs/case1/gru-proposed" in missing_runs(errors, study)
    assert claims.check_claims(errors, study).set_index("id").loc[1, "verdict"] == "not run"


def test_runs_without_a_common_seed_are_not_compared(study):
    E = {(1, "lstm", "proposed"): pd.Series([1.0, 1.1], index=[1.0, 2.0]),
         (1, "dnn", "proposed"): pd.Series([2.0, 2.1], index=[3.0, 4.0])}
    interval, _ = compare(E[(1, "lstm", "proposed")], E[(1, "dnn", "proposed")])
    assert interval.n_seeds == 0 and np.isnan(interval.value)
    assert learned_matrix(E, 1, ["lstm", "dnn"]) is None


def test_rendered_pages_leave_out_tensorflow_chatter_only(tmp_path):
    cell = nbformat.v4.new_code_cell("train()")
    cell.execution_count = 1
    cell.outputs = [nbformat.v4.new_output("stream", name="stderr", text=(
        "I0000 00:00:1797309841.791819 27410 port.cc:153] oneDNN custom operations are on.\n"
        "E0000 00:00:1797309868.680485 27410 node_def_util.cc:682] NodeDef mentions attribute\n"
        "member lstm seed 2 differs: retraining it\n")),
        nbformat.v4.new_output("stream", name="stderr", text="WARNING:tensorflow:5 out of the last 9 calls\n"),
        nbformat.v4.new_output("stream", name="stdout", text="E0000 stays on stdout\n")]
    path = tmp_path / "run.ipynb"
    nbformat.write(nbformat.v4.new_notebook(cells=[cell]), path)
    page = report_html.render_notebook_html(path, tmp_path / "run.html").read_text()
    assert "oneDNN" not in page and "NodeDef" not in page and "WARNING:tensorflow" not in page
    assert "member lstm seed 2 differs: retraining it" in page and "E0000 stays on stdout" in page
    assert nbformat.read(path, as_version=4).cells[0].outputs[0]["text"].startswith("I0000")  # file untouched


def test_the_timing_section_is_refreshed_from_the_batch_record(tmp_path):
    """The report runs inside its batch, before that batch's batch.json exists: `make study` refreshes the summary's
    timing section from it afterwards, so the README's timing line is the batch's own."""
    import json

    from gaitlib.report.results import (
        SUMMARY_END,
        TIMING_BEGIN,
        TIMING_END,
        include_results,
        refresh_timing,
        timing_section,
    )

    summary = tmp_path / "results.md"
    summary.write_text("# Results\n\nE table\n\n" + "\n".join(timing_section({})) + "\nClaims\n")
    record = {"seconds": 1860.0, "jobs": 2, "finished": "now",
              "job_seconds": {"train case1 dnn-proposed": 300.0, "loso AB01": 600.0, "report": 60.0},
              "job_cpu_seconds": {"train case1 dnn-proposed": 290.0, "loso AB01": 590.0, "report": 66.0}}
    (tmp_path / "batch.json").write_text(json.dumps(record))
    refresh_timing(summary, tmp_path / "batch.json")
    text = summary.read_text()
    assert text.count(TIMING_BEGIN) == text.count(TIMING_END) == 1 and text.endswith("Claims\n")
    assert "3 job(s) in 31.0 min of wall time, 2 at a time" in text
    assert "| loso | 1 | 10.0 | 9.8 |" in text and "| all | 3 | 16.0 | 15.8 |" in text
    summary.write_text(summary.read_text() + f"{SUMMARY_END}\n\nLOSO table\n")
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:begin -->\nold\n<!-- results:end -->\nrest\n")
    include_results(readme, summary)
    shown = readme.read_text()
    assert "31.0 min of wall time" in shown and "old" not in shown and shown.endswith("rest\n")
    assert "LOSO table" not in shown and "[results.md](results.md)" in shown  # the rest: on the full page
    with pytest.raises(ValueError, match="batch.json"):
        refresh_timing(summary, tmp_path / "missing" / "batch.json")


def test_the_readme_says_how_long_a_whole_study_took(tmp_path):
    """The two-command section's time is a whole study's batch.json: a batch that skipped jobs leaves it as it was."""
    import json

    from gaitlib.report.results import STUDY_TIME_BEGIN, STUDY_TIME_END, include_results

    summary = tmp_path / "results.md"
    summary.write_text("# Results\n\nE table\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"It takes {STUDY_TIME_BEGIN}a while{STUDY_TIME_END} here.\n<!-- results:begin -->\n"
                      "<!-- results:end -->\n")
    partial = {"profile": "quick", "seconds": 120.0, "jobs": 2, "cpus": 2, "finished": "then",
               "status": {"preprocess": "skipped", "report": "ok"}}
    (tmp_path / "batch.json").write_text(json.dumps(partial))
    include_results(readme, summary, tmp_path / "batch.json")
    assert f"{STUDY_TIME_BEGIN}a while{STUDY_TIME_END}" in readme.read_text()  # a partial rerun: not a study's time
    whole = {**partial, "seconds": 3720.0, "expected_seconds": 3600.0, "finished": "now",
             "status": {"preprocess": "ok", "report": "ok"}}
    (tmp_path / "batch.json").write_text(json.dumps(whole))
    include_results(readme, summary, tmp_path / "batch.json")
    shown = readme.read_text()
    assert (f"It takes {STUDY_TIME_BEGIN}On 2 cores the last whole quick study took 62.0 min in the batch (2 jobs, 2 "
            "at a time, finished now; `seconds` in `outputs/batch.json`), against the 60.0 min it printed when it "
            f"started (-3%).{STUDY_TIME_END} here.") in shown and "E table" in shown
    from gaitlib.report.results import study_time_text

    assert study_time_text({k: v for k, v in whole.items() if k != "cpus"}).startswith("The last whole quick study")
