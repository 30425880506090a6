"""Issue 11.7: every training setting checked before any work (gaitlib.common.validation, config.load_profile)."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import papermill
import pytest
import yaml

from gaitlib.common import validation
from gaitlib.common.config import ParamsError, load_profile
from gaitlib.common.validation import (
    OVERRIDE_ORIGIN,
    Invalid,
    check_seeds,
    check_value,
    validate_training,
)

from conftest import KERNEL, REPO

FILE = "params/profiles/fake.yaml"


def good_settings() -> dict:
    return {"epochs": 2, "learning_rate": 0.01, "batch_size": 64, "seeds": [1, 2], "shuffle": "epoch",
            "fast": True, "tune": False, "validation_tasks": 2,
            "search": {"max_trials": 2, "epochs": [1, 2], "learning_rate": [0.001, 0.01], "batch_size": [32, 64]}}


def from_file(settings: dict) -> dict:
    return dict.fromkeys(settings, FILE)


# ---------------------------------------------------------------- one rule at a time

@pytest.mark.parametrize("value, expected", [(1, 1), (500, 500), (2.0, 2), (3.0, 3)])
def test_positive_int_accepts_integers_and_integral_floats(value, expected):
    result = validation.positive_int(value)
    assert result == expected and type(result) is int


@pytest.mark.parametrize("value", [0, -5, 2.5, 0.5, -1.0, True, False, "5", None, math.nan, math.inf, [3]])
def test_positive_int_rejects(value):
    with pytest.raises(Invalid, match=r"an integer >= 1"):
        validation.positive_int(value)


@pytest.mark.parametrize("value, expected", [(0.01, 0.01), (1, 1.0), (1e-6, 1e-6)])
def test_positive_real_accepts(value, expected):
    result = validation.positive_real(value)
    assert result == expected and type(result) is float


@pytest.mark.parametrize("value", [0, 0.0, -1, -0.01, math.nan, math.inf, -math.inf, True, None, "0.01"])
def test_positive_real_rejects(value):
    with pytest.raises(Invalid, match=r"a finite number > 0"):
        validation.positive_real(value)


def test_number_written_as_text_gets_a_hint():
    with pytest.raises(Invalid, match="YAML reads 1e-3 as text"):
        validation.positive_real(yaml.safe_load("lr: 1e-3")["lr"])


@pytest.mark.parametrize("value", [True, False])
def test_boolean_accepts_booleans(value):
    assert validation.boolean(value) is value


@pytest.mark.parametrize("value", [1, 0, "true", "False", "yes", None, 1.0])
def test_boolean_rejects_everything_else(value):
    with pytest.raises(Invalid, match="true or false"):
        validation.boolean(value)


@pytest.mark.parametrize("value", ["epoch", "keras"])
def test_shuffle_accepts(value):
    assert check_value("shuffle", value, FILE) == value


@pytest.mark.parametrize("value", ["none", "Epoch", True, None, ""])
def test_shuffle_rejects(value):
    with pytest.raises(ParamsError, match=r"shuffle=.*expected one of 'epoch', 'keras'"):
        check_value("shuffle", value, FILE)


@pytest.mark.parametrize("value, expected", [(42, [42]), ([1, 2, 3], [1, 2, 3]), ((5,), [5]), ([1.0, 2], [1, 2]),
                                             (2**32 - 1, [2**32 - 1])])
def test_check_seeds_accepts_one_seed_or_a_list(value, expected):
    assert check_seeds(value, OVERRIDE_ORIGIN) == expected


@pytest.mark.parametrize("value, why", [(0, "0 is not one"), ([1, 0], "0 is not one"), ([], ""),
                                        ([1, 2, 1], "repeated"), (-3, "-3 is not one"), ([1.5], "1.5 is not one"),
                                        (True, ""),
                                        ("1", ""), (None, ""), (2**32, "is not one"), ([[1]], "is not one")])
def test_check_seeds_rejects(value, why):
    with pytest.raises(ParamsError) as err:
        check_seeds(value, OVERRIDE_ORIGIN)
    message = str(err.value)
    assert message.startswith(f"seeds={value!r} (from {OVERRIDE_ORIGIN}): expected a non-empty list of unique integers")
    assert "KerasTuner" in message and why in message


def test_check_seeds_names_the_parameter_it_is_told():
    with pytest.raises(ParamsError, match=r"^seed=0 \(from notebook parameter\): expected a non-empty list"):
        check_seeds(0, "notebook parameter", name="seed")


@pytest.mark.parametrize("key, value", [("epochs", [1, 2]), ("epochs", [3, 3]), ("epochs", (1.0, 2.0)),
                                        ("learning_rate", [1e-4, 1e-2]), ("learning_rate", [1, 1]),
                                        ("batch_size", [10]), ("batch_size", [10, 32, 64.0]), ("max_trials", 1)])
def test_search_accepts(key, value):
    search = {**good_settings()["search"], key: value}
    result = check_value("search", search, FILE)
    assert result[key] == (list(value) if isinstance(value, (list, tuple)) else value)
    for item in result["epochs"] + result["batch_size"] + [result["max_trials"]]:
        assert type(item) is int


@pytest.mark.parametrize("key, value, expected", [
    ("epochs", [5, 1], r"\[low, high\] with low <= high.*5 > 1"),
    ("epochs", [0, 5], r"\[low, high\] with low <= high, each an integer >= 1"),
    ("epochs", [1.5, 5], r"\[low, high\]"),
    ("epochs", [5], r"\[low, high\]"),
    ("epochs", 5, r"\[low, high\]"),
    ("learning_rate", [0.01, 0.001], r"each a finite number > 0; 0.01 > 0.001"),
    ("learning_rate", [0, 0.01], r"each a finite number > 0"),
    ("learning_rate", [-1, 0.01], r"each a finite number > 0"),
    ("batch_size", [], r"a non-empty list of unique values, each an integer >= 1"),
    ("batch_size", [32, 0], r"a non-empty list"),
    ("batch_size", [32, 32], r"repeated"),
    ("batch_size", 32, r"a non-empty list"),
    ("max_trials", 0, r"an integer >= 1"),
    ("max_trials", 2.5, r"an integer >= 1"),
])
def test_search_rejects(key, value, expected):
    search = {**good_settings()["search"], key: value}
    start = re.escape(f"search.{key}={value!r} (from {FILE}): expected")
    with pytest.raises(ParamsError, match=rf"^{start}.*{expected}"):
        check_value("search", search, FILE)


def test_search_keys_exactly():
    search = good_settings()["search"]
    with pytest.raises(ParamsError, match=r"search=.*exactly the keys max_trials, epochs, learning_rate, "
                                          r"batch_size \(unknown key\(s\) 'trials'; missing key\(s\) 'max_trials'\)"):
        check_value("search", {**{k: v for k, v in search.items() if k != "max_trials"}, "trials": 3}, FILE)
    with pytest.raises(ParamsError, match=r"search=\[1, 2\] \(from .*\): expected a mapping"):
        check_value("search", [1, 2], FILE)


# ---------------------------------------------------------------- whole settings

def test_validate_training_normalises_without_touching_its_input():
    settings = {**good_settings(), "epochs": 2.0, "seeds": (3.0, 4), "learning_rate": 1}
    before = yaml.safe_dump(settings)
    result = validate_training(settings, from_file(settings))
    assert result["epochs"] == 2 and type(result["epochs"]) is int
    assert result["seeds"] == [3, 4] and result["learning_rate"] == 1.0 and type(result["learning_rate"]) is float
    assert yaml.safe_dump(settings) == before and result is not settings


@pytest.mark.parametrize("key, value", [("epochs", -5), ("epochs", 2.5), ("batch_size", 0), ("learning_rate", -1),
                                        ("validation_tasks", 0), ("fast", "yes"), ("tune", 1), ("seeds", [0]),
                                        ("shuffle", "random"), ("epochs", None)])
def test_every_setting_names_parameter_value_range_and_file(key, value):
    settings = {**good_settings(), key: value}
    with pytest.raises(ParamsError, match=rf"^{re.escape(f'{key}={value!r} (from {FILE}): expected')} \S") as err:
        validate_training(settings, from_file(settings))
    assert isinstance(err.value, ValueError)


def test_unknown_keys_in_a_file_are_named_with_the_known_ones():
    settings = {**good_settings(), "epoch": 5, "lr": 0.1}
    with pytest.raises(ParamsError, match=rf"unknown training setting\(s\) 'epoch', 'lr' \(from {FILE}\); "
                                          r"known settings: epochs, learning_rate, batch_size, seeds, shuffle, "
                                          r"fast, tune, validation_tasks, search"):
        validate_training(settings, from_file(settings))


def test_missing_keys_name_the_file():
    settings = {k: v for k, v in good_settings().items() if k not in ("seeds", "shuffle")}
    with pytest.raises(ParamsError, match=rf"missing training setting\(s\) 'seeds', 'shuffle' \(in {FILE}\)"):
        validate_training(settings, from_file(settings))


def test_no_tensorflow_import():
    code = ("import sys, gaitlib.common.validation, gaitlib.common.config; "
            "assert 'tensorflow' not in sys.modules, 'tf imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(REPO))


# ---------------------------------------------------------------- config.load_profile

@pytest.mark.parametrize("name", ["paper", "quick", "smoke"])
def test_shipped_profiles_pass(name, study):
    profile = load_profile(name, study)
    assert profile.name == name and set(profile.settings) == set(validation.RULES) | {"name"}
    # each part parsed once: its seeds apart, its training settings without seeds or part blocks
    assert profile.main.seeds == tuple(profile.settings["seeds"])
    for part in (profile.main, profile.periodic, profile.loso):
        assert set(part.training) == (set(validation.RULES) - {"seeds", "periodic", "loso"}
                                      - set(validation.BATCH_SETTINGS)) and part.seeds
    assert profile.loso.training["tune"] is False
    with pytest.raises(TypeError):
        profile.main.training["epochs"] = 1  # read-only: a consumer cannot change what another reads


@pytest.mark.parametrize("overrides, message", [
    ({"epochs": -5}, "epochs=-5"),
    ({"epochs": 2.5}, "epochs=2.5"),
    ({"batch_size": 0}, "batch_size=0"),
    ({"learning_rate": -1}, "learning_rate=-1"),
    ({"learning_rate": math.nan}, "learning_rate=nan"),
    ({"tune": "True"}, "tune='True'"),
    ({"fast": 0}, "fast=0"),
    ({"seeds": [1, 1]}, "seeds=[1, 1]"),
    ({"search": {"max_trials": 2, "epochs": [5, 1], "learning_rate": [0.001, 0.01], "batch_size": [32]}},
     "search.epochs=[5, 1]"),
])
def test_bad_override_names_parameter_value_and_origin(overrides, message, study):
    with pytest.raises(ParamsError, match=f"^{re.escape(f'{message} (from {OVERRIDE_ORIGIN}): expected')}"):
        load_profile("smoke", study, overrides)


def test_unknown_override_is_named(study):
    with pytest.raises(ParamsError, match=rf"'epoch' \(from {OVERRIDE_ORIGIN}\); known settings: epochs"):
        load_profile("smoke", study, {"epoch": 5})


def test_good_overrides_are_normalised_and_none_keeps_the_profile(study):
    overrides = {"epochs": 3.0, "learning_rate": 1, "batch_size": None, "tune": True, "fast": None}
    profile = load_profile("smoke", study, overrides).main.training
    assert profile["epochs"] == 3 and type(profile["epochs"]) is int
    assert profile["learning_rate"] == 1.0 and profile["batch_size"] == 64 and profile["tune"] is True


def bad_profile(study, tmp_path, text: str):
    """A copy of params/ with one more profile, and a study that reads it."""
    params = tmp_path / "params"
    shutil.copytree(study.params_dir, params)
    (params / "profiles" / "bad.yaml").write_text(text)
    return dataclasses.replace(study, params_dir=params), params / "profiles" / "bad.yaml"


def test_bad_profile_file_is_named(study, tmp_path):
    text = (study.params_dir / "profiles" / "smoke.yaml").read_text()
    bad_study, path = bad_profile(study, tmp_path, text.replace("epochs: 2\n", "epochs: 2.5\n", 1))
    with pytest.raises(ParamsError, match=f"^{re.escape(f'epochs=2.5 (from {path}): expected an integer >= 1')}"):
        load_profile("bad", bad_study)
    # An override replaces the bad value, and then the error names the override, not the file.
    assert load_profile("bad", bad_study, {"epochs": 4}).main.training["epochs"] == 4
    with pytest.raises(ParamsError, match=rf"^epochs=0 \(from {OVERRIDE_ORIGIN}\)"):
        load_profile("bad", bad_study, {"epochs": 0})


def test_unknown_key_in_profile_file_is_named(study, tmp_path):
    text = (study.params_dir / "profiles" / "smoke.yaml").read_text() + "learningrate: 0.1\n"
    bad_study, path = bad_profile(study, tmp_path, text)
    where = re.escape(str(path))
    with pytest.raises(ParamsError, match=rf"'learningrate' \(from {where}\); known settings: epochs, learning_rate"):
        load_profile("bad", bad_study)


def test_text_learning_rate_in_profile_file(study, tmp_path):
    text = (study.params_dir / "profiles" / "smoke.yaml").read_text()
    bad_study, path = bad_profile(study, tmp_path, text.replace("learning_rate: 0.01\n", "learning_rate: 1e-2\n", 1))
    with pytest.raises(ParamsError, match=rf"learning_rate='1e-2' \(from {re.escape(str(path))}\).*write 1\.0e-3"):
        load_profile("bad", bad_study)


# ---------------------------------------------------------------- the four user reports, through papermill

def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` but the output folder's lock (.batch/lock: the run holds it, writes nothing)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.relative_to(folder).as_posix() != ".batch/lock"}


@pytest.mark.parametrize("key, value", [("epochs", -5), ("epochs", 2.5), ("batch_size", 0), ("learning_rate", -1)])
def test_train_notebook_refuses_bad_parameter_and_keeps_good_run(key, value, outputs_copy, tmp_path, child_processes):
    # A good earlier run, written by hand so the test does not depend on the run folder layout.
    run = outputs_copy / "runs" / "case1" / "dnn-proposed"
    (run / "seed1").mkdir(parents=True)
    (run / "seed1" / "errors.csv").write_text("speed,incline,split,joint,g\n1.0,0.0,train,knee,1.5\n")
    (run / "model.keras").write_bytes(b"good model\x00\x01")
    (run / "params.yaml").write_text("training: {epochs: 2}\n")
    before = snapshot(outputs_copy)
    with pytest.raises(papermill.PapermillExecutionError) as err:
        papermill.execute_notebook(str(REPO / "notebooks" / "02_train.ipynb"), str(tmp_path / "executed.ipynb"),
                                   parameters={"output_dir": str(outputs_copy), "profile": "smoke", key: value},
                                   kernel_name=KERNEL, progress_bar=False, cwd=str(REPO))
    assert err.value.ename == "ParamsError", err.value
    assert err.value.evalue.startswith(f"{key}={value!r} (from {OVERRIDE_ORIGIN}): expected"), err.value.evalue
    assert key in str(err.value)
    assert snapshot(outputs_copy) == before  # every file byte for byte, and no new one anywhere under outputs
