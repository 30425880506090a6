"""The seven models, the three losses, learning, and the Bayesian search."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from gaitlib.models import (
    MODEL_NAMES,
    SINGLE_MODELS,
    build_model,
    ensemble_model,
    load_model,
    losses,  # noqa: E402
    save_model,
)
from gaitlib.models.training import configure_threads, fit, set_seed  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def test_proposed_loss_matches_eq11_in_numpy():
    rng = np.random.default_rng(3)
    mean, pred = rng.normal(20, 10, (50, 3)), rng.normal(20, 10, (50, 3))
    se = rng.uniform(0.5, 3, (50, 3))
    expected = np.mean(((mean - pred) / se) ** 2)
    got = np.mean(np.asarray(losses.proposed(losses.pack_targets(mean, se), pred.astype("float32"))))
    assert got == pytest.approx(expected, rel=1e-5)
    assert np.mean(np.asarray(losses.mae(losses.pack_targets(mean, se), pred.astype("float32")))) == \
        pytest.approx(np.mean(np.abs(mean - pred)), rel=1e-5)
    assert np.mean(np.asarray(losses.mse(losses.pack_targets(mean, se), pred.astype("float32")))) == \
        pytest.approx(np.mean((mean - pred) ** 2), rel=1e-5)


def test_proposed_loss_weights_low_se_points_more():
    mean = np.array([[10.0, 10, 10], [10, 10, 10]])
    se = np.array([[0.5, 1, 1], [4.0, 1, 1]])  # point 0 is sure, point 1 is not
    pred = np.array([[12.0, 10, 10], [12, 10, 10]])
    packed = losses.pack_targets(mean, se)
    base = float(np.mean(np.asarray(losses.proposed(packed, pred.astype("float32")))))
    nearer_at_low_se = pred.copy()
    nearer_at_low_se[0, 0] = 11
    nearer_at_high_se = pred.copy()
    nearer_at_high_se[1, 0] = 11
    drop_low = base - float(np.mean(np.asarray(losses.proposed(packed, nearer_at_low_se.astype("float32")))))
    drop_high = base - float(np.mean(np.asarray(losses.proposed(packed, nearer_at_high_se.astype("float32")))))
    assert drop_low > 10 * drop_high > 0


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match="valid models: dnn, lstm, gru, bilstm, bigru, lstm_gru, bilstm_bigru"):
        build_model("transformer")
    with pytest.raises(ValueError, match="valid losses: proposed, mae, mse"):
        losses.get_loss("huber")


@pytest.mark.parametrize("name", SINGLE_MODELS)
def test_each_model_builds_trains_and_predicts(name, keras_training):
    set_seed(5)
    model = build_model(name, (8, 16, 4))
    x = np.random.default_rng(0).uniform(size=(64, 3)).astype("float32")
    y = losses.pack_targets(np.ones((64, 3)), np.ones((64, 3)))
    history = fit(model, x, y, loss="proposed", learning_rate=0.01, batch_size=16, epochs=2, verbose=False)
    assert len(history) == 2 and np.isfinite(history["loss"]).all()
    assert model.predict(x, verbose=0).shape == (64, 3)
    if name != "dnn":
        assert [layer.__class__.__name__ for layer in model.layers][1] == "Reshape"


def test_hidden_sizes_come_from_params(study):
    model = build_model("dnn", study.hidden)
    assert [layer.units for layer in model.layers if hasattr(layer, "units")] == [128, 512, 16, 3]


@pytest.mark.parametrize("name, members", [("lstm_gru", ("lstm", "gru")), ("bilstm_bigru", ("bilstm", "bigru"))])
def test_ensemble_is_the_mean_of_its_members_and_reloads(tmp_path, name, members, keras_training):
    set_seed(2)
    built = [build_model(m, (8, 16, 4)) for m in members]
    ensemble = ensemble_model(name, built)
    x = np.random.default_rng(1).uniform(size=(30, 3)).astype("float32")
    expected = np.mean([m.predict(x, verbose=0) for m in built], axis=0)
    np.testing.assert_allclose(ensemble.predict(x, verbose=0), expected, atol=1e-6)
    reloaded = load_model(save_model(ensemble, tmp_path / "e.keras"))
    np.testing.assert_allclose(reloaded.predict(x, verbose=0), expected, atol=1e-6)
    assert name in MODEL_NAMES


@pytest.mark.parametrize("loss", ["proposed", "mse"])
def test_training_learns_a_known_target(loss, keras_training):
    """A smooth periodic target in phase and incline: the fit beats a constant predictor by far."""
    set_seed(11)
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(600, 3)).astype("float32")
    mean = np.stack([20 * np.sin(2 * np.pi * x[:, 0]) + 10 * x[:, 1], 30 * x[:, 0] * x[:, 2],
                     5 * np.cos(2 * np.pi * x[:, 0])], axis=1)
    se = np.full_like(mean, 1.0)
    model = build_model("dnn", (32, 64, 16))
    fit(model, x, losses.pack_targets(mean, se), loss=loss, learning_rate=0.005, batch_size=32, epochs=60,
        verbose=False)
    residual = np.mean((model.predict(x, verbose=0) - mean) ** 2)
    constant = np.mean((mean - mean.mean(axis=0)) ** 2)
    assert residual < 0.1 * constant


def test_bayesian_search_runs_and_reports_best(tmp_path, keras_training):
    from gaitlib.models.tuning import bayesian_search

    rng = np.random.default_rng(0)
    x = rng.uniform(size=(120, 3)).astype("float32")
    y = losses.pack_targets(np.sin(6 * x), np.ones((120, 3)))
    search = {"max_trials": 2, "epochs": [1, 2], "learning_rate": [1e-3, 1e-2], "batch_size": [32, 64]}
    set_seed(3)
    best = bayesian_search("dnn", "proposed", (8, 8, 4), search, (x[:90], y[:90]), (x[90:], y[90:]),
                           tmp_path / "tuner" / "p", seed=3)
    assert best["trials"] == 2 and 1 <= best["epochs"] <= 2 and best["batch_size"] in (32, 64)
    assert 1e-3 <= best["learning_rate"] <= 1e-2 and np.isfinite(best["val_loss"])
    with pytest.raises(ValueError, match="seed=0"):
        bayesian_search("dnn", "proposed", (8, 8, 4), search, (x, y), (x, y), tmp_path / "t2" / "p", seed=0)


def test_validation_tasks_are_training_tasks(study):
    from gaitlib.common.config import load_case
    from gaitlib.models.tuning import validation_split

    train = load_case(1, study)
    fitted, held = validation_split(train, 2, seed=4)
    assert len(held) == 2 and set(held) <= set(train) and not set(held) & set(fitted)
    assert len(fitted) == 12


# A tiny training in a fresh process: the paper-size GRU on 40 samples, one epoch of the fast
# (XLA) path. Its weights depend on TensorFlow's intra-op thread count unless it is fixed.
THREADS_CHILD = textwrap.dedent("""
    import hashlib, sys
    from gaitlib.models import training
    threads = int(sys.argv[1])
    if threads:
        training.configure_threads(threads)
    import numpy as np
    import tensorflow as tf
    from gaitlib.models import losses
    from gaitlib import models
    training.set_seed(42)
    x = np.random.default_rng(0).uniform(size=(40, 3)).astype("float32")
    mean = np.stack([20 * np.sin(2 * np.pi * x[:, 0]), 30 * x[:, 1], 10 * x[:, 2]], axis=1)
    model = models.build_model("gru", (128, 512, 16))
    training.fit(model, x, losses.pack_targets(mean, np.ones_like(mean)), fast=True, loss="proposed",
                 learning_rate=1e-2, batch_size=10, epochs=1, verbose=False, seed=42)
    digest = hashlib.sha256(b"".join(np.ascontiguousarray(w.numpy()).tobytes() for w in model.weights))
    print("THREADS", tf.config.threading.get_intra_op_parallelism_threads(),
          tf.config.threading.get_inter_op_parallelism_threads())
    print("WEIGHTS", digest.hexdigest())
    if threads:
        training.configure_threads(threads)  # the same again, runtime running: nothing to do
        try:
            training.configure_threads(threads + 1)
        except RuntimeError as err:
            print("REFUSED", str(err).replace(chr(10), " "))
""")


def _threads_children(runs: dict[str, tuple[int, dict[str, str]]]) -> dict[str, str]:
    """Run THREADS_CHILD once per entry (side by side), {name: stdout}."""
    base = {k: v for k, v in os.environ.items() if k not in ("TF_NUM_INTRAOP_THREADS", "TF_NUM_INTEROP_THREADS",
                                                             "OMP_NUM_THREADS")}
    base.update(TF_CPP_MIN_LOG_LEVEL="2", PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    children = {name: subprocess.Popen([sys.executable, "-c", THREADS_CHILD, str(threads)], cwd=REPO, text=True,
                                       env={**base, **env}, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                for name, (threads, env) in runs.items()}
    out = {}
    for name, child in children.items():
        stdout, stderr = child.communicate(timeout=300)
        assert child.returncode == 0, f"{name}: {stderr[-3000:]}"
        out[name] = stdout
    return out


def _line(stdout: str, key: str) -> str:
    return next(line for line in stdout.splitlines() if line.startswith(key + " "))[len(key) + 1:]


def test_configured_threads_give_identical_weights_whatever_the_environment(child_processes):
    out = _threads_children({
        "configured": (1, {}),
        "configured, env asks for 2": (1, {"TF_NUM_INTRAOP_THREADS": "2", "TF_NUM_INTEROP_THREADS": "2",
                                           "OMP_NUM_THREADS": "2"}),
        "not configured, env 2": (0, {"TF_NUM_INTRAOP_THREADS": "2"}),  # what the test must be able to see
    })
    configured, overridden, loose = (_line(o, "WEIGHTS") for o in out.values())
    assert _line(out["configured"], "THREADS") == _line(out["configured, env asks for 2"], "THREADS") == "1 1"
    assert configured == overridden, "configure_threads(1) did not make the weights independent of the environment"
    # the control: with two intra-op threads XLA splits the GRU's matmuls differently, so the
    # weights differ; if this ever stops holding the test above no longer shows anything
    assert loose != configured, "two threads gave the same weights as one: this test has lost its power"
    refused = _line(out["configured"], "REFUSED")
    assert "already initialised" in refused and "intra-op 1" in refused and "configure_threads(2)" in refused
    assert "Restart the kernel" in refused


def test_configure_threads_rejects_nonsense():
    with pytest.raises(ValueError, match="at least 1 thread"):
        configure_threads(0)
