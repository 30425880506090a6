"""The seven models, the three losses, learning, and the Bayesian search."""

import numpy as np
import pytest

keras = pytest.importorskip("keras")

from gaitlib import losses  # noqa: E402
from gaitlib.models import MODEL_NAMES, SINGLE_MODELS, build_model, ensemble_model, load_model, save_model  # noqa: E402
from gaitlib.training import fit, set_seed  # noqa: E402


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
    nearer_at_low_se = pred.copy(); nearer_at_low_se[0, 0] = 11
    nearer_at_high_se = pred.copy(); nearer_at_high_se[1, 0] = 11
    drop_low = base - float(np.mean(np.asarray(losses.proposed(packed, nearer_at_low_se.astype("float32")))))
    drop_high = base - float(np.mean(np.asarray(losses.proposed(packed, nearer_at_high_se.astype("float32")))))
    assert drop_low > 10 * drop_high > 0


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match="valid models: dnn, lstm, gru, bilstm, bigru, lstm_gru, bilstm_bigru"):
        build_model("transformer")
    with pytest.raises(ValueError, match="valid losses: proposed, mae, mse"):
        losses.get_loss("huber")


@pytest.mark.parametrize("name", SINGLE_MODELS)
def test_each_model_builds_trains_and_predicts(name):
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
def test_ensemble_is_the_mean_of_its_members_and_reloads(tmp_path, name, members):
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
def test_training_learns_a_known_target(loss):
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


def test_bayesian_search_runs_and_reports_best(tmp_path):
    from gaitlib.tuning import bayesian_search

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
    from gaitlib.config import load_case
    from gaitlib.tuning import validation_split

    train = load_case(1, study)
    fitted, held = validation_split(train, 2, seed=4)
    assert len(held) == 2 and set(held) <= set(train) and not set(held) & set(fitted)
    assert len(fitted) == 12
