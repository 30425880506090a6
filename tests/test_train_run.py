"""gaitlib.study.training.train_run, what notebook 02 runs, called in-process: seeds resumed one at a time,
ensembles that refuse mismatched members, bad names that fail clearly and keep outputs, the search's best values."""

import pandas as pd
import pytest
import yaml


def test_seeds_resume_one_seed_at_a_time(outputs_copy, keras_training):
    from gaitlib.study.training import train_run

    first = train_run(output_dir=outputs_copy, model="dnn", profile="smoke", seeds=[3, 4])
    assert [s.seed for s in first.seeds] == [3, 4] and not any(s.reused for s in first.seeds)
    folder = outputs_copy / "runs" / "case1" / "dnn-proposed"
    stamp = (folder / "seed3" / "model.keras").stat().st_mtime_ns
    more = train_run(output_dir=outputs_copy, model="dnn", profile="smoke", seeds=[3, 4, 5])
    assert [s.reused for s in more.seeds] == [True, True, False]  # only the new seed trains
    assert (folder / "seed3" / "model.keras").stat().st_mtime_ns == stamp
    gathered = pd.read_csv(folder / "errors_seeds.csv")
    assert list(gathered.columns) == ["speed", "incline", "split", "joint", "g", "seed"]
    for seed in (3, 4, 5):
        mine = gathered[gathered["seed"] == seed].drop(columns="seed").reset_index(drop=True)
        pd.testing.assert_frame_equal(mine, pd.read_csv(folder / f"seed{seed}" / "errors.csv"))
    # Other settings are never reused: a different epoch count retrains every seed.
    changed = train_run(output_dir=outputs_copy, model="dnn", profile="smoke", seeds=[3], overrides={"epochs": 1})
    assert not changed.seeds[0].reused and len(changed.seeds[0].history) == 1


def _tree_bytes(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_ensemble_never_averages_or_rewrites_mismatched_members(outputs_copy, capfd, keras_training):
    """An ensemble run by hand with other settings than a member's refuses, naming the member and the field,
    and leaves every member folder byte for byte as it was; with matching settings it uses them as they are."""
    from gaitlib.common.config import ParamsError
    from gaitlib.study.training import train_run

    train_run(output_dir=outputs_copy, model="lstm", profile="smoke", seeds=[2], overrides={"epochs": 1})
    train_run(output_dir=outputs_copy, model="gru", profile="smoke", seeds=[2], overrides={"epochs": 1})
    runs = outputs_copy / "runs" / "case1"
    before = {m: _tree_bytes(runs / f"{m}-proposed") for m in ("lstm", "gru")}
    with pytest.raises(ParamsError, match="member lstm seed 2 .* made with other training"):
        train_run(output_dir=outputs_copy, model="lstm_gru", profile="smoke", seeds=[2])
    assert {m: _tree_bytes(runs / f"{m}-proposed") for m in ("lstm", "gru")} == before
    assert not (runs / "lstm_gru-proposed" / "seed2" / "params.yaml").exists()
    capfd.readouterr()
    run = train_run(output_dir=outputs_copy, model="lstm_gru", profile="smoke", seeds=[2], overrides={"epochs": 1})
    assert "member lstm" not in capfd.readouterr().out  # a matching member is used as it is
    assert yaml.safe_load((run.seeds[0].folder / "params.yaml").read_text())["members"]["lstm"]["training"][
        "epochs"] == 1


@pytest.mark.parametrize("parameters, message", [
    (dict(model="cnn"), "valid models: dnn, lstm"),
    (dict(loss="huber"), "valid losses: proposed, mae, mse"),
    (dict(case=7), "known cases: case1, case2"),
    (dict(profile="fastest"), "known profiles: paper, quick, smoke"),
    (dict(seed=0), "seed=0"),
])
def test_bad_names_fail_clearly_and_keep_outputs(outputs_copy, parameters, message):
    from gaitlib.study.training import train_run

    folder = outputs_copy / "runs" / "case1" / "dnn-proposed" / "seed1"
    folder.mkdir(parents=True)
    (folder / "errors.csv").write_text("good")
    settings = {"model": "dnn", "profile": "smoke", "output_dir": outputs_copy, **parameters}
    with pytest.raises(ValueError, match=message):
        train_run(**settings)
    assert (folder / "errors.csv").read_text() == "good"
    assert [p.name for p in folder.parent.parent.iterdir()] == ["dnn-proposed"]  # no scratch folder left
    assert [p.name for p in folder.parent.iterdir()] == ["seed1"]


def test_case_naming_a_task_the_data_lack(outputs_copy, study):
    from gaitlib.study.training import train_run

    targets = pd.read_csv(outputs_copy / "data" / "targets.csv")
    targets[~((targets["speed"] == 0.8) & (targets["incline"] == -10))].to_csv(
        outputs_copy / "data" / "targets.csv", index=False)
    with pytest.raises(ValueError, match=r"case1\.yaml: names tasks \[\[0\.8, -10\.0\]\] that the data lack"):
        train_run(output_dir=outputs_copy, model="dnn", profile="smoke")
    assert not (outputs_copy / "runs").exists()


def test_tuned_run_writes_its_best_values(outputs_copy, keras_training):
    from gaitlib.study.training import train_run

    run = train_run(output_dir=outputs_copy, model="dnn", profile="smoke", seed=3, overrides={"tune": True})
    best = yaml.safe_load((run.seeds[0].folder / "best_hyperparameters.yaml").read_text())
    assert best["trials"] == 2 and 1 <= best["epochs"] <= 2 and best["batch_size"] in (32, 64)
    assert len(best["validation_tasks"]) == 2
    assert yaml.safe_load((run.seeds[0].folder / "params.yaml").read_text())["tuned"] == best
    assert len(run.history) == best["epochs"]  # the final fit used the search's epochs
    assert list((outputs_copy / "tuning" / "case1").iterdir())[0].name.startswith("dnn-proposed-")
