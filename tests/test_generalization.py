"""New people and continuous walking (docs/study.md 13-14): leave-one-subject-out folds, the stride
boundary, the periodic phase encoding, and both parts run by the batch (notebook 05 included)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from gaitlib.common.runs import TIMING
from gaitlib.data import load_incline_experiment
from gaitlib.evaluation import continuity_tables
from gaitlib.evaluation.metrics import boundary_jumps
from gaitlib.study import generalization

from conftest import LOCOHUB_SUBJECT, copy_outputs

HELD_OUT = "AB03"  # the unit tests' fold on the Embry grid
LOSO_MODELS = ("gru", "basis", "interp")


@pytest.fixture(scope="module")
def gait(synthetic_outputs, study):
    output_dir, _ = synthetic_outputs
    return load_incline_experiment(generalization.read_source(output_dir)["source"], side=study.side,
                                   joints=study.joints)


def _kept_mean(strides_by_subject: dict[str, np.ndarray], n_sd: float) -> dict[str, np.ndarray]:
    """By hand: pool the strides, drop any stride beyond n_sd pooled SDs at some instant, average per subject."""
    pooled = np.concatenate(list(strides_by_subject.values()))
    centre, spread = pooled.mean(axis=0), pooled.std(axis=0, ddof=1)
    means, start = {}, 0
    for subject, strides in strides_by_subject.items():
        rows = pooled[start:start + len(strides)]
        start += len(strides)
        keep = ~(np.abs(rows - centre) > n_sd * spread).any(axis=1)
        if keep.any():
            means[subject] = rows[keep].mean(axis=0)
    return means


def test_fold_targets_are_the_other_subjects_mean_and_se(gait, study):
    fold = generalization.make_fold(gait, HELD_OUT, study)
    others = [s for s in gait.subjects if s != HELD_OUT]
    assert fold.targets.n_subjects.max() <= len(others)
    for task in [(0.8, -10.0), (1.0, 2.5), (1.2, 10.0)]:
        t = fold.targets.index(task)
        for j, joint in enumerate(study.joints):
            means = np.array(list(_kept_mean({s: gait.strides[(s, *task)][joint] for s in others},
                                             study.outlier_sd).values()))
            np.testing.assert_allclose(fold.targets.mean[t, :, j], means.mean(axis=0), rtol=0, atol=1e-12)
            np.testing.assert_allclose(fold.targets.se[t, :, j], means.std(axis=0, ddof=1) / np.sqrt(len(means)),
                                       rtol=0, atol=1e-12)


def test_both_settings_train_on_case_1_and_differ_by_the_condition_alone(study):
    """docs/study.md 13: one training per fold, on Case 1's training tasks; `new person` is tested on those tasks,
    `new person, new condition` on Case 1's test tasks."""
    from gaitlib.common.config import load_case

    seen, seen_tests = generalization.setting_tasks("new person", study)
    new, new_tests = generalization.setting_tasks("new person, new condition", study)
    assert seen == new == load_case(1, study)
    assert seen_tests == seen and len(new_tests) == 13 and set(new_tests) | set(seen) == set(study.tasks)


def test_floor_rows_score_the_other_subjects_mean_against_the_held_out_subject(gait, study):
    fold = generalization.make_fold(gait, HELD_OUT, study)
    train, test = generalization.setting_tasks("new person, new condition", study)
    assert len(train) == 14 and len(test) == 13 and not set(train) & set(test)
    prediction = np.zeros((len(test), study.n_phase, len(study.joints)))
    rows = generalization.score_fold(fold, prediction, test, seed=1)
    assert list(rows.columns) == generalization.LOSO_COLUMNS
    task = test[4]
    for j, joint in enumerate(study.joints):
        # the held-out subject's own curve: outliers judged on all N subjects' strides, as for the targets
        own = _kept_mean({s: gait.strides[(s, *task)][joint] for s in gait.subjects}, study.outlier_sd)[HELD_OUT]
        floor = fold.targets.mean[fold.targets.index(task), :, j]
        row = rows[(rows["speed"] == task[0]) & (rows["incline"] == task[1]) & (rows["joint"] == joint)].iloc[0]
        assert row["subject"] == HELD_OUT and row["seed"] == 1
        assert row["floor_rmse"] == pytest.approx(np.sqrt(np.mean((floor - own) ** 2)), abs=1e-10)
        assert row["floor_max_abs"] == pytest.approx(np.max(np.abs(floor - own)), abs=1e-10)
        assert row["rmse"] == pytest.approx(np.sqrt(np.mean(own ** 2)), abs=1e-10)  # the prediction was 0


def test_settings_and_models_are_checked(study):
    assert generalization.check_setting("new person") == "new-person"
    assert generalization.check_setting("new person, new condition") == "new-person-new-condition"
    with pytest.raises(ValueError, match="valid settings"):
        generalization.check_setting("new planet")
    with pytest.raises(ValueError, match="unknown \\['fsm'\\]"):
        generalization.check_models(["dnn", "fsm"], study)
    assert generalization.check_models("all", study)[-2:] == ["basis", "interp"]


def test_boundary_jumps_by_hand():
    phase = np.arange(150) / 149
    curves = np.stack([np.sin(2 * np.pi * phase), phase], axis=-1)[None]  # periodic; a ramp
    wrap, slope = boundary_jumps(curves)
    assert wrap[0, 0] == pytest.approx(0, abs=1e-12) and wrap[0, 1] == pytest.approx(1.0)
    # one-sided differences over one sample: the ramp's slope is 1 per cycle at both ends
    assert slope[0, 1] == pytest.approx(0, abs=1e-9)
    expected = abs((np.sin(2 * np.pi) - np.sin(2 * np.pi * 148 / 149)) * 149 - np.sin(2 * np.pi / 149) * 149)
    assert slope[0, 0] == pytest.approx(expected)


def test_linear_dnn_wrap_jump_is_read_from_its_predictions(smoke_batch):
    out, _ = smoke_batch
    folder = out / "runs" / "case1" / "dnn-proposed" / "seed1"
    predictions = pd.read_csv(folder / "predictions.csv")
    continuity = pd.read_csv(folder / "continuity.csv")
    assert len(continuity) == 27 * 3
    ends = predictions[predictions["phase"].isin([0.0, 1.0])].pivot_table(
        index=["speed", "incline", "joint"], columns="phase", values="pred")
    by_hand = (ends[1.0] - ends[0.0]).abs()
    got = continuity.set_index(["speed", "incline", "joint"])["wrap_jump_deg"]
    np.testing.assert_allclose(got.loc[by_hand.index], by_hand, rtol=1e-9, atol=1e-9)
    assert got.max() > 1e-3  # a linear phase input does not meet itself at heel strike


# The parts beyond the paper through the batch are read from conftest's `locohub_study`: the GRU's periodic runs
# (both cases), one LOSO fold (both settings) and its personalization, on a 3 x 5 grid from the LocoHub format.
N_TASKS, N_CASE1_TRAIN, N_CASE1_TEST = 15, 8, 7


def test_batch_runs_the_periodic_ablation_and_loso_folds(locohub_study, study):
    out, first = locohub_study.out, locohub_study.first
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    for name in ("train case1 gru-proposed-periodic", "train case2 gru-proposed-periodic", f"loso {LOCOHUB_SUBJECT}",
                 f"personal {LOCOHUB_SUBJECT}"):
        assert f"ok  {name}" in first.stdout
    for seed in (1, 2):
        folder = out / "runs" / "case1" / "gru-proposed-periodic" / f"seed{seed}"
        params = yaml.safe_load((folder / "params.yaml").read_text())
        assert params["phase_encoding"] == "periodic"
        assert pd.read_csv(folder / "continuity.csv")["wrap_jump_deg"].max() < 1e-4  # rounding only
    for setting, n_tasks in (("new-person", N_CASE1_TRAIN), ("new-person-new-condition", N_CASE1_TEST)):
        for model in LOSO_MODELS:
            combined = pd.read_csv(out / "loso" / setting / model / "errors.csv")
            assert list(combined.columns) == generalization.LOSO_COLUMNS
            assert len(combined) == n_tasks * 3 and set(combined["subject"]) == {LOCOHUB_SUBJECT}
            assert (combined["rmse"] >= 0).all() and (combined["max_abs"] >= combined["rmse"]).all()
            assert (out / "loso" / setting / model / LOCOHUB_SUBJECT / "params.yaml").is_file()
            assert combined["seed"].isna().all() == (model in ("basis", "interp"))
            fold = yaml.safe_load((out / "loso" / setting / model / LOCOHUB_SUBJECT / "params.yaml").read_text())
            if model == "gru":  # each fold's training on the main recipe, its ending recorded; its wall time apart
                ending = fold["convergence"][1]
                assert ending["recipe"] == "converge" and ending["epochs_run"] >= 1 and "wall_s" not in ending
                timing = yaml.safe_load((out / "loso" / setting / model / LOCOHUB_SUBJECT / TIMING).read_text())
                assert timing["wall_s"][1] > 0 and timing["seconds"] >= timing["wall_s"][1]
                assert "seconds" not in fold
    assert (out / "loso" / "folds" / f"{LOCOHUB_SUBJECT}.ipynb").is_file()  # notebook 05: one job, both settings
    # one training serves both settings: the very same record in both folds' params, the same wall time apart
    records = [yaml.safe_load((out / "loso" / setting / "gru" / LOCOHUB_SUBJECT / "params.yaml").read_text())
               for setting in ("new-person", "new-person-new-condition")]
    assert records[0]["convergence"] == records[1]["convergence"]
    assert len({(out / "loso" / setting / "gru" / LOCOHUB_SUBJECT / TIMING).read_text()
                for setting in ("new-person", "new-person-new-condition")}) == 1
    assert records[0]["trained_for"] == records[1]["trained_for"] == ["new person", "new person, new condition"]
    assert records[0]["train_tasks"] == records[1]["train_tasks"] == records[0]["test_tasks"]
    executed = (out / "loso" / "folds" / f"{LOCOHUB_SUBJECT}.ipynb").read_text()
    assert executed.count("one training per model and seed") == 1
    # interpolation on the tasks it was fitted on reproduces the N-1 mean: exactly the floor
    interp = pd.read_csv(out / "loso" / "new-person" / "interp" / "errors.csv")
    np.testing.assert_allclose(interp["rmse"], interp["floor_rmse"], atol=1e-9)


def test_personalization_runs_inside_the_fold_and_reaches_the_report(locohub_study, study):
    """docs/study.md 15 through the batch: notebook 06 after the LOSO fold, from its curves (no retraining)."""
    from gaitlib.study.personalization import PERSONAL_COLUMNS

    out = locohub_study.out
    assert (out / "personal" / "folds" / f"{LOCOHUB_SUBJECT}.ipynb").is_file()
    for model in LOSO_MODELS:
        errors = pd.read_csv(out / "personal" / model / "errors.csv")
        assert list(errors.columns) == PERSONAL_COLUMNS and set(errors["subject"]) == {LOCOHUB_SUBJECT}
        assert set(errors["method"]) == {"population", "offset", "deviation", "map", "recommended"}
        assert set(errors["k"].astype(str)) == {"1", "2", "5", "all"}
        maps = errors[(errors["method"] == "map") & (errors["k"].astype(str) == "5")]
        assert len(maps) == 5 * (N_TASKS - 1) * 3  # R draws x the tasks but the calibration task x joints
        population = errors[errors["method"] == "population"]
        np.testing.assert_allclose(population["rmse"], population["population_rmse"])
        params = yaml.safe_load((out / "personal" / model / LOCOHUB_SUBJECT / "params.yaml").read_text())
        assert params["calibration_task"] == [1.0, 0.0] and set(params["recommended"]) == {"1", "2", "5", "all"}
    # the population model's RMSE is the LOSO fold's own at the same tasks (both settings: every grid task)
    loso = pd.concat([pd.read_csv(out / "loso" / setting / "basis" / "errors.csv")
                      for setting in ("new-person", "new-person-new-condition")], ignore_index=True)
    loso = loso[~((loso["speed"] == 1.0) & (loso["incline"] == 0.0))]
    personal = pd.read_csv(out / "personal" / "basis" / "errors.csv")
    assert np.isclose(personal[personal["method"] == "population"]["rmse"].mean(), loso["rmse"].mean())
    # its tables keep the tasks the population model trained on (Case 1's training tasks) apart
    trained = {tuple(t) for t in yaml.safe_load((out / "loso" / "new-person" / "basis" / LOCOHUB_SUBJECT
                                                 / "params.yaml").read_text())["train_tasks"]}
    marked = personal.drop_duplicates(["speed", "incline"])
    assert {(s, i) for s, i, t in zip(marked["speed"], marked["incline"], marked["trained"]) if t} == \
        trained - {(1.0, 0.0)}
    t10 = pd.read_csv(out / "tables" / "T10_personalization.csv")
    assert set(t10["model"]) == set(LOSO_MODELS) and (t10["n_subjects"] == 1).all()
    assert set(t10["tasks"]) == {"all", "trained", "not trained"}
    assert (out / "figures" / "F8_personalization.png").stat().st_size > 10_000
    assert "Personalization" in (out / "reports" / "index.html").read_text()
    assert "Personalization (docs/study.md 15" in (out / "tables" / "results.md").read_text()


def test_report_gets_t9_f7_and_the_loso_table(locohub_study, study):
    out = locohub_study.out
    t9 = pd.read_csv(out / "tables" / "T9_continuity.csv")
    assert list(t9.columns) == continuity_tables.T9_COLUMNS
    periodic = t9[(t9["encoding"] == "periodic") & (t9["model"] == "gru")]
    assert sorted(periodic["case"]) == [1, 1, 1, 2, 2, 2]  # a row per case and joint
    assert (periodic["wrap_max_deg"] < 1e-4).all() and (periodic["n_seeds"] == 2).all()
    assert (t9["model"] == continuity_tables.DATA_MEAN).sum() == 3
    loso = pd.read_csv(out / "tables" / "loso.csv")
    assert set(loso["setting"]) == {"new person", "new person, new condition"}
    assert set(loso["joint"]) == {*study.joints, "all"} and (loso["n_subjects"] == 1).all()
    # One fold: no sibling for rule (c); a 2-epoch smoke fold may be no better than the no-skill fit (rule b).
    assert not loso["failed_folds"].fillna("").str.contains("c)", regex=False).any()
    for name in ("F7_continuous_walk.png", "loso.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
    index = (out / "reports" / "index.html").read_text()
    assert "leave one subject out" in index and "stride boundary" in index


def test_rerun_of_every_part_skips_everything(locohub_study, tmp_path):
    again = locohub_study.batch(out=copy_outputs(locohub_study.out, tmp_path / "out"))
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "ok  " not in again.stdout.replace("skipped", "")


def test_every_file_the_report_reads_is_watched(locohub_study, tmp_path):
    """A combined LOSO file edited and another deleted, a table deleted and a seed's history.csv deleted: the next
    batch rebuilds each from what made it (the report from the folds; the seed by its training job), and the
    report matches the clean one. On a copy: the shared study stays as it was."""
    out = copy_outputs(locohub_study.out, tmp_path / "out")
    clean = {name: (out / "tables" / name).read_bytes() for name in ("loso.csv", "T9_continuity.csv")}
    edited = out / "loso" / "new-person" / "gru" / "errors.csv"
    deleted = out / "loso" / "new-person" / "basis" / "errors.csv"
    combined = {path: path.read_bytes() for path in (edited, deleted)}
    frame = pd.read_csv(edited)
    frame.assign(rmse=frame["rmse"] * 10).to_csv(edited, index=False)
    deleted.unlink()
    (out / "tables" / "T7_level_walking.md").unlink()
    history = out / "runs" / "case1" / "gru-proposed-periodic" / "seed1" / "history.csv"
    history.unlink()
    again = locohub_study.batch(out=out)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "ok  report" in again.stdout and "ok  train case1 gru-proposed-periodic" in again.stdout
    assert "ok  loso" not in again.stdout  # the folds were untouched: no fold reruns
    assert "ok  personal" not in again.stdout  # nor the personalization that reads them
    assert {path: path.read_bytes() for path in combined} == combined
    assert history.is_file() and (out / "tables" / "T7_level_walking.md").is_file()
    assert {name: (out / "tables" / name).read_bytes() for name in clean} == clean


def test_only_plans_the_parts_asked_for(tmp_path, study):
    from gaitlib.common.config import load_profile
    from gaitlib.study.job_plan import plan

    quick = load_profile("quick", study)

    def names(parts, subjects=None):
        return [job.name for job in plan(tmp_path, quick, "", [1, 2], list(study.model_names), parts=parts,
                                         subjects=subjects)]

    loso = names(("loso",))
    assert loso[0] == "preprocess" and loso[-1] == "report"
    # one job per held-out subject, both settings in it
    assert len(loso) == 2 + study.synthetic["n_subjects"] and all(n.startswith("loso ") for n in loso[1:-1])
    continuity = names(("continuity",))[1:-1]
    assert continuity == [f"train case{c} {m}-proposed-periodic" for c in (1, 2) for m in study.model_names]
    assert names(("loso",), ["AB02"])[1:-1] == ["loso AB02"]
    main = names(("main",))
    assert not any("periodic" in n or n.startswith("loso") for n in main) and "baselines case2" in main
    jobs = plan(tmp_path, quick.with_seeds(main=[1]), "", [1], ["dnn"], parts=("continuity",))
    periodic = [j for j in jobs if "periodic" in j.name]
    # the periodic ablation on its own part's seeds, the linear runs' in quick (docs/study.md 14: a paired
    # comparison): --seeds changes the main runs alone, --periodic-seeds this part
    assert periodic[0].parameters["seeds"] == [1, 2, 3, 4, 5] and periodic[0].parameters["phase_encoding"] == "periodic"
    jobs = plan(tmp_path, quick.with_seeds(periodic="2,3", loso=[4]), "", [1], ["dnn"], parts=("continuity", "loso"))
    assert [j.parameters["seeds"] for j in jobs if "periodic" in j.name] == [[2, 3]]
    assert {tuple(j.parameters["seeds"]) for j in jobs if j.name.startswith("loso ")} == {(4,)}


def test_part_blocks_are_checked(study):
    from gaitlib.common.config import ParamsError, load_profile

    with pytest.raises(ParamsError, match=r"loso.epochs=0 \(from notebook/batch parameter\): expected an integer"):
        load_profile("quick", study, {"loso": {"seeds": [1], "epochs": 0}})
    with pytest.raises(ParamsError, match="unknown: 'shuffle'"):
        load_profile("quick", study, {"periodic": {"seeds": [1], "shuffle": "none"}})
    loso = load_profile("quick", study).loso
    main = load_profile("quick", study).main.training
    # quick: LOSO on the main runs' recipe and budget (docs/study.md 13, 16); a profile may still give it its own
    assert loso.seeds == (1,) and loso.training["tune"] is False
    assert all(loso.training[k] == main[k] for k in ("epochs", "learning_rate", "batch_size", "recipe"))
    smaller = load_profile("quick", study, {"loso": {"seeds": [1], "epochs": 30}}).loso
    assert smaller.training["epochs"] == 30 and smaller.training["batch_size"] == main["batch_size"]
