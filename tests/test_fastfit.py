"""The fast training path: same updates as Keras, losses like plain fit, deterministic."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def data(study):
    """Case 1 inputs and packed targets from the synthetic population-mean curves (cheap)."""
    from gaitlib.config import load_case
    from gaitlib.losses import pack_targets
    from gaitlib.preprocess import task_inputs
    from gaitlib.synth import mean_curve

    tasks = load_case(1, study)
    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    mean = np.concatenate([np.stack([mean_curve(j, s, i, phase) for j in study.joints], axis=-1)
                           for s, i in tasks])
    se = 1.0 + 0.5 * np.abs(np.sin(np.pi * np.tile(phase, len(tasks))))[:, None] * np.ones((1, 3))
    x = task_inputs(tasks, study).astype("float32")
    keep = np.random.default_rng(0).permutation(len(x))
    return x[keep], pack_targets(mean, se)[keep]


@pytest.mark.parametrize("name", ["dnn", "lstm"])
def test_losses_within_5_percent_of_plain_fit(study, data, name):
    from gaitlib import fastfit, models, training

    # the paper's settings; fit_fast uses Keras' own batch order by default, so the updates agree
    x, y = data[0][:300], data[1][:300]
    options = dict(loss="proposed", learning_rate=1e-2, batch_size=10, epochs=3, verbose=False)
    training.set_seed(study.seed)
    plain = training.fit_plain(models.build_model(name, study.hidden), x, y, **options)
    training.set_seed(study.seed)
    fast = fastfit.fit_fast(models.build_model(name, study.hidden), x, y, **options)
    assert list(fast.columns) == ["epoch", "loss"] and list(fast["epoch"]) == [1, 2, 3]
    assert fast.attrs["path"] == "packed plan"
    ratio = fast["loss"].to_numpy() / plain["loss"].to_numpy()
    assert np.all(np.abs(ratio - 1) < 0.05), f"{name}: fast {fast['loss'].tolist()} vs plain {plain['loss'].tolist()}"


@pytest.mark.parametrize("name", ["lstm", "gru"])
def test_same_updates_as_keras_train_on_batch(study, data, name):
    """Same batches in the same order: fit_fast's weights equal Keras' own train step + Adam."""
    import keras

    from gaitlib import fastfit, models, training
    from gaitlib.losses import get_loss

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


def test_keras_order_is_the_one_model_fit_uses():
    """Keras 3's fit(shuffle=True) on arrays: one stateless permutation, reused every epoch."""
    import keras
    import tensorflow as tf

    seen = []

    class Record(keras.layers.Layer):
        def call(self, x, training=False):
            if training:
                seen.append(np.asarray(x)[:, 0].astype(int))
            return x

    inputs = keras.Input((1,))
    model = keras.Model(inputs, keras.layers.Dense(1)(Record()(inputs)))
    model.compile(optimizer="sgd", loss="mse", run_eagerly=True)
    n = 35
    model.fit(np.arange(n, dtype="float32")[:, None], np.zeros((n, 1), "float32"), batch_size=10, epochs=2,
              shuffle=True, verbose=0)
    expected = tf.random.experimental.stateless_shuffle(tf.range(n, dtype=tf.int64),
                                                         seed=tf.constant([0, 0], tf.int32)).numpy()
    np.testing.assert_array_equal(np.concatenate(seen[:4]), expected)
    np.testing.assert_array_equal(np.concatenate(seen[4:]), expected)


def test_deterministic_partial_batch_and_validation(study, data, capsys):
    from gaitlib import fastfit, models, training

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
    from gaitlib.losses import mae

    pred = model.predict(val[0], verbose=0)
    np.testing.assert_allclose(float(np.mean(mae(val[1], pred))), second["val_loss"].iloc[-1], rtol=1e-4)
