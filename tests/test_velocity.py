"""Joint velocities from the NumPy controller, and the periodic phase encoding through controller.npz."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlib import models
from gaitlib.common.config import load_case
from gaitlib.data.preprocess import model_inputs, n_model_inputs
from gaitlib.deploy import controller
from gaitlib.models import export, training

NAMES = ["dnn", "lstm", "gru", "bilstm", "bigru", "lstm_gru", "bilstm_bigru"]
ENCODINGS = ["linear", "periodic"]
HIDDEN = (16, 32, 8)


def _spread(model, seed: int) -> None:
    """Random weights, the linear output layer scaled so the angles reach ~70 deg (not ~0 as at init)."""
    rng = np.random.default_rng(seed)
    for weight in model.weights:
        shape = tuple(weight.shape)
        scale = 2.0 / np.sqrt(shape[0]) if len(shape) == 2 else 0.3
        weight.assign(rng.normal(0.0, scale, shape).astype(weight.dtype))
    x = rng.uniform(0, 1, (256, int(model.inputs[0].shape[-1]))).astype("float32")
    factor = 70.0 / float(np.abs(np.asarray(model(x))).max())
    for weight in model.layers[-1].weights:
        weight.assign(weight.numpy() * factor)


def _build(name: str, encoding: str, dtype: str, weights_from=None):
    """The model in ``dtype``; with ``weights_from``, the same weights (a float64 twin for exact differences)."""
    import keras

    keras.config.set_floatx(dtype)
    keras.config.set_dtype_policy(dtype)  # the layers' own dtype: the global policy, once it exists
    try:
        width = n_model_inputs(encoding)
        members = models.ENSEMBLES.get(name, (name,))
        built = [models.build_model(m, HIDDEN, n_inputs=width) for m in members]
        for k, member in enumerate(built):
            if weights_from is None:
                _spread(member, 7 * k + len(name))
            else:
                source = _members(weights_from)[k]
                member.set_weights([w.astype(dtype) for w in source.get_weights()])
        return models.ensemble_model(name, built) if name in models.ENSEMBLES else built[0]
    finally:
        keras.config.set_floatx("float32")
        keras.config.set_dtype_policy("float32")


def _members(model):
    import keras

    nested = [layer for layer in model.layers if isinstance(layer, keras.Model)]
    return nested or [model]


@pytest.fixture(scope="module")
def exported(tmp_path_factory, study, keras_training):
    """Every model in both encodings: its controller file and a float64 Keras twin with the same weights."""
    training.set_seed(3)
    folder = tmp_path_factory.mktemp("velocity")
    out = {}
    for encoding in ENCODINGS:
        for name in NAMES:
            model = _build(name, encoding, "float32")
            path = export.export_controller(model, folder / f"{name}-{encoding}.npz", study,
                                            train_tasks=load_case(1, study), phase_encoding=encoding)
            out[name, encoding] = (path, model, _build(name, encoding, "float64", weights_from=model))
    return out


def _query(study):
    rng = np.random.default_rng(11)
    phase = np.concatenate([[0.0, 1e-6, 0.5, 1.0 - 1e-6, 1.0], rng.uniform(0, 1, 60)])
    incline = rng.uniform(-10, 10, phase.size)
    speed = rng.uniform(0.8, 1.2, phase.size)
    return phase, incline, speed


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("name", NAMES)
def test_velocity_matches_finite_differences_of_the_keras_model(exported, study, name, encoding):
    path, model32, model64 = exported[name, encoding]
    gait = controller.load(path)
    assert gait.phase_encoding == encoding
    phase, incline, speed = _query(study)
    step = controller.VELOCITY_STEP

    def keras64(p):
        x = model_inputs(p, incline, speed, study, encoding)
        return np.asarray(model64(x.astype("float64"), training=False), dtype=np.float64)

    # one stride per second: d angle / d phase (deg per cycle) is deg/s
    expected = (keras64(phase + step) - keras64(phase - step)) / (2 * step)
    got = gait.velocity(phase, incline, speed, phase_rate=1.0)
    assert got.shape == (phase.size, 3)
    assert np.abs(expected).max() > 1.0  # a real slope, not zeros compared with zeros
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-3)
    # the angles themselves: the periodic file evaluates exactly as a linear one does
    angles = gait(phase, incline, speed)
    theirs = np.asarray(model32(model_inputs(phase, incline, speed, study, encoding).astype("float32")))
    np.testing.assert_allclose(angles, theirs, rtol=0, atol=1e-3)


def test_velocity_scales_with_the_stride_rate_and_keeps_the_range_checks(exported, study):
    path, _, _ = exported["gru", "periodic"]
    gait = controller.load(path)
    one = gait.velocity(0.3, 2.0, 1.0)
    assert one.shape == (3,)
    np.testing.assert_allclose(gait.velocity(0.3, 2.0, 1.0, phase_rate=1.5), 1.5 * one, rtol=1e-9)
    rates = gait.velocity(np.full(4, 0.3), 2.0, 1.0, phase_rate=np.array([0.5, 1.0, 1.5, 2.0]))
    np.testing.assert_allclose(rates, np.outer([0.5, 1.0, 1.5, 2.0], one), rtol=1e-9)
    with pytest.raises(ValueError, match="speed_mps = 1.3 is outside the trained range"):
        gait.velocity(0.3, 2.0, 1.3)
    with pytest.raises(ValueError, match="phase = 1.2 is outside"):
        gait.velocity(1.2, 2.0, 1.0)
    np.testing.assert_allclose(gait.velocity(0.3, 2.0, 1.3, clamp=True), gait.velocity(0.3, 2.0, 1.2))
    with pytest.raises(ValueError, match="NaN"):
        gait.velocity(np.nan, 2.0, 1.0)


@pytest.mark.parametrize("name", NAMES)
def test_periodic_models_meet_themselves_at_heel_strike(exported, name):
    gait = controller.load(exported[name, "periodic"][0])
    for incline, speed in ((-10.0, 0.8), (2.5, 1.0), (10.0, 1.2)):
        np.testing.assert_allclose(gait(1.0, incline, speed), gait(0.0, incline, speed), rtol=0, atol=1e-4)
        np.testing.assert_allclose(gait.velocity(1.0, incline, speed), gait.velocity(0.0, incline, speed),
                                   rtol=0, atol=1e-3)


def test_export_refuses_a_model_of_the_other_encoding(tmp_path, study):
    model = _build("dnn", "linear", "float32")
    with pytest.raises(ValueError, match="expected 4 inputs .* for phase_encoding='periodic', got 3"):
        export.export_controller(model, tmp_path / "x.npz", study, train_tasks=load_case(1, study),
                                 phase_encoding="periodic")
