"""The fast training path: same updates as Keras, losses like plain fit, deterministic."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def data(study):
    """Case 1 inputs and packed targets from the synthetic population-mean curves (cheap)."""
    from gaitlib.common.config import load_case
    from gaitlib.data.preprocess import task_inputs
    from gaitlib.data.synth import mean_curve
    from gaitlib.models.losses import pack_targets

    tasks = load_case(1, study)
    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    mean = np.concatenate([np.stack([mean_curve(j, s, i, phase) for j in study.joints], axis=-1)
                           for s, i in tasks])
    se = 1.0 + 0.5 * np.abs(np.sin(np.pi * np.tile(phase, len(tasks))))[:, None] * np.ones((1, 3))
    x = task_inputs(tasks, study).astype("float32")
    keep = np.random.default_rng(0).permutation(len(x))
    return x[keep], pack_targets(mean, se)[keep]


@pytest.mark.parametrize("name", ["dnn", "lstm"])
def test_losses_within_5_percent_of_plain_fit(study, data, name, keras_training):
    from gaitlib import models
    from gaitlib.models import fastfit, training

    # the paper's settings; both in Keras 3's own batch order (shuffle="keras"), so the updates agree
    x, y = data[0][:300], data[1][:300]
    options = {"loss": "proposed", "learning_rate": 1e-2, "batch_size": 10, "epochs": 3, "verbose": False,
               "shuffle": "keras"}
    training.set_seed(study.seed)
    plain = training.fit_plain(models.build_model(name, study.hidden), x, y, **options)
    training.set_seed(study.seed)
    fast = fastfit.fit_fast(models.build_model(name, study.hidden), x, y, **options)
    assert list(fast.columns) == ["epoch", "loss"] and list(fast["epoch"]) == [1, 2, 3]
    assert fast.attrs["path"] == "packed plan"
    ratio = fast["loss"].to_numpy() / plain["loss"].to_numpy()
    assert np.all(np.abs(ratio - 1) < 0.05), f"{name}: fast {fast['loss'].tolist()} vs plain {plain['loss'].tolist()}"


@pytest.mark.parametrize("name", ["lstm", "gru"])
def test_same_updates_as_keras_train_on_batch(study, data, name, keras_training):
    """Same batches in the same order: fit_fast's weights equal Keras' own train step + Adam."""
    import keras

    from gaitlib import models
    from gaitlib.models import fastfit, training
    from gaitlib.models.losses import get_loss

    x, y = data[0][:60], data[1][:60]
    training.set_seed(study.seed)
    fast_model = models.build_model(name, study.hidden)
    reference = models.build_model(name, study.hidden)
    reference.set_weights(fast_model.get_weights())
    initial = {w.path: w.numpy().copy() for w in fast_model.weights}
    history = fastfit.fit_fast(fast_model, x, y, loss="proposed", learning_rate=1e-2, batch_size=10, epochs=2,
                               verbose=False, shuffle="epoch", seed=123)
    reference.compile(optimizer=keras.optimizers.Adam(learning_rate=1e-2), loss=get_loss("proposed"))
    rng = np.random.default_rng(123)
    losses = []
    for _ in range(2):
        order = rng.permutation(len(x))
        batch_losses = [float(reference.train_on_batch(x[order[k:k + 10]], y[order[k:k + 10]]))
                        for k in range(0, len(x), 10)]
        losses.append(np.mean(batch_losses))
    np.testing.assert_allclose(history["loss"], losses, rtol=2e-3)
    for ours, theirs in zip(fast_model.weights, reference.weights):
        np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=1e-3, atol=2e-5, err_msg=ours.path)
        if "recurrent_kernel" in ours.path:  # it only multiplies the zero state: never changes
            np.testing.assert_array_equal(ours.numpy(), initial[ours.path])
            np.testing.assert_array_equal(theirs.numpy(), initial[ours.path])
    assert any(not np.array_equal(w.numpy(), initial[w.path]) for w in fast_model.weights)


def _recorder(n_in: int = 3, n_out: int = 3):
    """A model whose training batches are recorded: inputs' column 0 holds each sample's index."""
    import keras

    seen = []

    class Record(keras.layers.Layer):
        def call(self, x, training=False):
            if training:
                seen.append(np.asarray(x)[:, 0].astype(int))
            return x

    inputs = keras.Input((n_in,))
    model = keras.Model(inputs, keras.layers.Dense(n_out)(Record()(inputs)))
    compile_ = model.compile
    model.compile = lambda **options: compile_(**options, run_eagerly=True)  # fit_plain compiles it
    return model, seen


def test_keras_order_is_the_one_model_fit_uses(keras_training):
    """Keras 3's fit(shuffle=True) on arrays: one stateless permutation, reused every epoch."""
    import tensorflow as tf

    model, seen = _recorder(n_in=1, n_out=1)
    model.compile(optimizer="sgd", loss="mse")
    n = 35
    model.fit(np.arange(n, dtype="float32")[:, None], np.zeros((n, 1), "float32"), batch_size=10, epochs=2,
              shuffle=True, verbose=0)
    expected = tf.random.experimental.stateless_shuffle(tf.range(n, dtype=tf.int64),
                                                         seed=tf.constant([0, 0], tf.int32)).numpy()
    np.testing.assert_array_equal(np.concatenate(seen[:4]), expected)
    np.testing.assert_array_equal(np.concatenate(seen[4:]), expected)


def test_deterministic_partial_batch_and_validation(study, data, capsys, keras_training):
    from gaitlib import models
    from gaitlib.models import fastfit, training

    x, y = data[0][:55], data[1][:55]  # 5 full batches and one of 5
    val = (data[0][100:140], data[1][100:140])
    runs = []
    for verbose in (True, False):
        training.set_seed(study.seed)
        model = models.build_model("dnn", study.hidden)
        history = fastfit.fit_fast(model, x, y, loss="mae", learning_rate=1e-2, batch_size=10, epochs=4,
                                   validation_data=val, verbose=verbose, label="dnn: ", shuffle="epoch")
        runs.append((history, [w.numpy() for w in model.weights]))
    (first, w1), (second, w2) = runs
    assert list(first.columns) == ["epoch", "loss", "val_loss"] and len(first) == 4
    np.testing.assert_array_equal(first[["loss", "val_loss"]].to_numpy(), second[["loss", "val_loss"]].to_numpy())
    for a, b in zip(w1, w2):
        np.testing.assert_array_equal(a, b)
    printed = capsys.readouterr().out
    assert "dnn: epoch 1/4" in printed and "dnn: epoch 4/4" in printed and "val_loss" in printed
    # the model is trained in place and usable as usual: its predictions give the reported val loss
    from gaitlib.models.losses import mae

    pred = model.predict(val[0], verbose=0)
    np.testing.assert_allclose(float(np.mean(mae(val[1], pred))), second["val_loss"].iloc[-1], rtol=1e-4)


def test_epoch_orders_fresh_each_epoch_and_fixed_by_the_seed():
    from gaitlib.models import training

    first, again, other = (training.epoch_orders(35, s) for s in (7, 7, 8))
    a = [next(first) for _ in range(3)]
    assert all(sorted(o) == list(range(35)) for o in a)
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[1], a[2])
    for order in a:
        np.testing.assert_array_equal(order, next(again))
    assert not np.array_equal(a[0], next(other))


@pytest.mark.parametrize("shuffle", ["epoch", "keras", "none"])
def test_plain_path_uses_the_shared_orders(shuffle, keras_training):
    from gaitlib.models import training
    from gaitlib.models.losses import pack_targets

    n, epochs = 35, 3
    x = np.zeros((n, 3), "float32")
    x[:, 0] = np.arange(n)
    y = pack_targets(np.zeros((n, 3)), np.ones((n, 3)))
    model, seen = _recorder()
    history = training.fit_plain(model, x, y, loss="mse", learning_rate=1e-3, batch_size=10, epochs=epochs,
                                 verbose=False, shuffle=shuffle, seed=7)
    assert list(history.columns) == ["epoch", "loss"] and list(history["epoch"]) == [1, 2, 3]
    per_epoch = [np.concatenate(seen[4 * e:4 * e + 4]) for e in range(epochs)]
    assert len(seen) == 4 * epochs and [len(b) for b in seen[:4]] == [10, 10, 10, 5]
    if shuffle == "epoch":
        orders = training.epoch_orders(n, 7)
        expected = [next(orders) for _ in range(epochs)]
        assert not np.array_equal(per_epoch[0], per_epoch[1])
    else:
        expected = [training.keras_order(n) if shuffle == "keras" else np.arange(n)] * epochs
    for got, want in zip(per_epoch, expected):
        np.testing.assert_array_equal(got, want)


def test_epoch_shuffle_same_orders_on_both_paths(study, data, monkeypatch, keras_training):
    """shuffle="epoch" with one seed: both paths take the same per-epoch orders, so make the same updates."""
    from gaitlib import models
    from gaitlib.models import fastfit, training

    drawn = {"fast": [], "plain": []}
    shared = training.epoch_orders

    def recording(path):
        def orders(n, seed):
            for order in shared(n, seed):
                drawn[path].append(order.copy())
                yield order
        return orders

    x, y = data[0][:60], data[1][:60]
    options = {"loss": "proposed", "learning_rate": 1e-2, "batch_size": 10, "epochs": 3, "verbose": False,
               "shuffle": "epoch"}
    trained = {}
    for path, seed in (("plain", 5), ("fast", 5), ("fast-other-seed", 6)):
        training.set_seed(study.seed)  # same initial weights every time
        model = models.build_model("gru", (16, 32, 8))
        monkeypatch.setattr(training if path == "plain" else fastfit, "epoch_orders", recording(path.split("-")[0]))
        fit = training.fit_plain if path == "plain" else fastfit.fit_fast
        trained[path] = (fit(model, x, y, seed=seed, **options), [w.numpy() for w in model.weights])
    assert len(drawn["plain"]) == 3 and len(drawn["fast"]) == 6
    for a, b in zip(drawn["plain"], drawn["fast"][:3]):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(drawn["plain"][0], drawn["plain"][1])
    np.testing.assert_allclose(trained["fast"][0]["loss"], trained["plain"][0]["loss"], rtol=2e-3)
    for ours, theirs in zip(trained["fast"][1], trained["plain"][1]):
        np.testing.assert_allclose(ours, theirs, rtol=1e-3, atol=2e-5)
    # a different seed is a different order: the weights then differ far beyond that tolerance
    moved = max(float(np.abs(a - b).max()) for a, b in zip(trained["fast-other-seed"][1], trained["plain"][1]))
    assert moved > 1e-3


def test_fit_passes_shuffle_and_seed_to_both_paths(monkeypatch):
    from gaitlib.models import fastfit, training

    calls = []
    monkeypatch.setattr(training, "fit_plain", lambda model, x, y, **kw: calls.append(("plain", kw)))
    monkeypatch.setattr(fastfit, "fit_fast", lambda model, x, y, **kw: calls.append(("fast", kw)))
    common = {"loss": "mse", "learning_rate": 0.1, "batch_size": 4, "epochs": 1, "label": "x "}
    training.fit(None, None, None, fast=False, shuffle="keras", seed=9, **common)
    training.fit(None, None, None, fast=True, **common)
    assert calls[0][0] == "plain" and calls[0][1]["shuffle"] == "keras" and calls[0][1]["seed"] == 9
    assert calls[1][0] == "fast" and calls[1][1]["shuffle"] == "epoch" and calls[1][1]["seed"] is None
    with pytest.raises(ValueError, match="shuffle='random'"):
        training.fit(None, None, None, fast=True, shuffle="random", **common)


@pytest.mark.parametrize("name", ["gru", "bilstm"])
def test_a_kept_trainer_trains_the_next_seed_bit_for_bit_as_a_new_one(study, data, name, keras_training):
    """The seeds of a run share one compiled epoch (no second trace); the second seed's losses, weights and
    stop are exactly those of a trainer made for it alone, under the study's recipe."""
    from gaitlib import models
    from gaitlib.models import fastfit, training
    from gaitlib.models.recipe import load_recipe

    x, y = data[0][:130], data[1][:130]
    options = {"loss": "proposed", "learning_rate": 1e-2, "batch_size": 32, "epochs": 6, "verbose": False,
               "recipe": load_recipe("converge", study.recipe)}

    def train(seed):
        training.set_seed(seed)
        model = models.build_model(name, study.hidden)
        history = fastfit.fit_fast(model, x, y, seed=seed, **options)
        return history, [w.numpy() for w in model.weights]

    fastfit._TRAINERS.clear()
    train(1)
    (kept,) = fastfit._TRAINERS.values()
    reused, reused_weights = train(2)
    assert list(fastfit._TRAINERS.values()) == [kept]
    assert kept.epoch_fn.experimental_get_tracing_count() == 1
    fastfit._TRAINERS.clear()
    alone, alone_weights = train(2)
    assert fastfit._TRAINERS and next(iter(fastfit._TRAINERS.values())) is not kept
    np.testing.assert_array_equal(reused["loss"].to_numpy(), alone["loss"].to_numpy())
    assert reused.attrs["convergence"]["stop_reason"] == alone.attrs["convergence"]["stop_reason"]
    for a, b in zip(reused_weights, alone_weights):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("encoding", ["linear", "periodic"])
def test_schedule_counts_the_plans_macs(study, encoding, keras_training):
    """The batch's cost model counts what the fast path computes without building a model (it never imports
    TensorFlow): its forward MACs equal the built plan's for every single model and each phase input."""
    from gaitlib.data.preprocess import n_model_inputs
    from gaitlib.models import SINGLE_MODELS, build_model
    from gaitlib.models.fast_plan import build_plan
    from gaitlib.study.schedule import forward_macs

    n_inputs = n_model_inputs(encoding)
    for name in SINGLE_MODELS:
        plan = build_plan(build_model(name, study.hidden, n_inputs=n_inputs))
        assert forward_macs(name, study.hidden, study.ensembles, n_inputs) == plan.forward_macs, name


def test_a_kept_trainer_serves_the_budget_recipe_only_for_the_same_schedule(study, data, keras_training):
    """Under the budget recipe the compiled epoch holds the schedule's numbers: a second seed of the same schedule
    reuses the kept trainer bit for bit (one trace), another budget gets a trainer of its own."""
    from dataclasses import replace

    from gaitlib import models
    from gaitlib.models import fastfit, training
    from gaitlib.models.recipe import load_recipe

    x, y = data[0][:130], data[1][:130]
    recipe = load_recipe("budget", {"budget": {"clipnorm": 1.0, "schedule": "cosine", "warmup_epochs": 1,
                                               "floor": 0.0, "epsilon": 1e-7,
                                               "epochs": {"dense": 3, "recurrent": 4, "bidirectional": 4}}})

    def train(seed, recipe=recipe):
        training.set_seed(seed)
        model = models.build_model("gru", study.hidden)
        history = fastfit.fit_fast(model, x, y, loss="proposed", learning_rate=1e-2, batch_size=32, epochs=50,
                                   verbose=False, seed=seed, recipe=recipe)
        return history, [w.numpy() for w in model.weights]

    fastfit._TRAINERS.clear()
    train(1)
    (kept,) = fastfit._TRAINERS.values()
    reused, reused_weights = train(2)
    assert list(fastfit._TRAINERS.values()) == [kept] and kept.epoch_fn.experimental_get_tracing_count() == 1
    longer, _ = train(2, replace(recipe, budgets={"dense": 3, "recurrent": 5, "bidirectional": 4}))
    assert len(fastfit._TRAINERS) == 2 and len(longer) == 5 and len(reused) == 4
    fastfit._TRAINERS.clear()
    alone, alone_weights = train(2)
    np.testing.assert_array_equal(reused["loss"].to_numpy(), alone["loss"].to_numpy())
    np.testing.assert_array_equal(reused["learning_rate"].to_numpy(), alone["learning_rate"].to_numpy())
    for a, b in zip(reused_weights, alone_weights):
        np.testing.assert_array_equal(a, b)
