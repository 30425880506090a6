"""The NumPy controller: exported models match Keras, import without TensorFlow, check inputs."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
TOLERANCE_DEG = 1e-4


def _spread_weights(model, seed: int, x) -> None:
    """Random weights, output layer scaled so the angles reach ~70 deg (not ~0 as at init)."""
    rng = np.random.default_rng(seed)
    for weight in model.weights:
        shape = tuple(weight.shape)
        value = rng.normal(0.0, 1.5 / np.sqrt(shape[0]), shape) if len(shape) == 2 else rng.normal(0.0, 0.3, shape)
        weight.assign(value.astype("float32"))
    scale = 70.0 / float(np.abs(model.predict(x, batch_size=len(x), verbose=0)).max())
    for weight in model.layers[-1].weights:  # linear output layer: predictions scale with it
        weight.assign(weight.numpy() * scale)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, study, keras_training):
    """All seven models (random weights, set_seed first), exported; with their Keras predictions."""
    from gaitlib import models
    from gaitlib.common.config import load_case
    from gaitlib.data.preprocess import task_inputs
    from gaitlib.models import export, training

    folder = tmp_path_factory.mktemp("controllers")
    train_tasks = load_case(1, study)
    training.set_seed(study.seed)
    x = task_inputs(study.tasks, study).astype("float32")
    built = {}
    for k, name in enumerate(models.SINGLE_MODELS):
        built[name] = models.build_model(name, study.hidden)
        _spread_weights(built[name], k, x)
    for name, members in models.ENSEMBLES.items():
        built[name] = models.ensemble_model(name, [built[m] for m in members])
    out = {}
    for name, model in built.items():
        path = export.export_controller(model, folder / f"{name}.npz", study, train_tasks=train_tasks)
        out[name] = (path, np.asarray(model.predict(x, batch_size=len(x), verbose=0), dtype=np.float64))
    return out


def _grid(study):
    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    speed, incline = np.array(study.tasks, dtype=float).T
    return phase[None, :], incline[:, None], speed[:, None]


@pytest.mark.parametrize("name", ["dnn", "lstm", "gru", "bilstm", "bigru", "lstm_gru", "bilstm_bigru"])
def test_matches_keras_on_all_tasks(exported, study, name):
    from gaitlib.deploy import controller

    path, keras_pred = exported[name]
    assert np.abs(keras_pred).max() > 20, "outputs too small for a meaningful comparison"
    for dtype in (np.float32, np.float64):
        for fast in (True, False):
            evaluator = controller.load(path, dtype=dtype, fast=fast)
            ours = evaluator(*_grid(study))
            assert ours.shape == (len(study.tasks), study.n_phase, 3)
            worst = np.abs(ours.reshape(-1, 3) - keras_pred).max()
            assert worst < TOLERANCE_DEG, f"{name} {np.dtype(dtype).name} fast={fast}: {worst:.2e} deg"


def test_file_holds_architecture_ranges_and_joints(exported, study):
    from gaitlib.deploy import controller

    spec, arrays = controller.read(exported["bilstm_bigru"][0])
    assert spec["kind"] == "keras" and spec["architecture"] == "ensemble"
    assert [m["kind"] for m in spec["members"]] == ["bilstm", "bigru"]
    layer = spec["members"][0]["layers"][0]
    assert layer["type"] == "lstm" and layer["bidirectional"] and layer["units"] == study.hidden[0]
    assert layer["activation"] == "relu" and layer["recurrent_activation"] == "sigmoid"
    assert spec["members"][1]["layers"][0]["reset_after"] is True
    assert spec["joints"] == list(study.joints) and list(arrays["joints"]) == list(study.joints)
    assert spec["normalisation_ranges"]["incline"] == [study.normalisation["incline"]["low"],
                                                       study.normalisation["incline"]["high"]]
    assert spec["normalisation_ranges"]["speed"] == [study.normalisation["speed"]["low"],
                                                     study.normalisation["speed"]["high"]]
    assert spec["trained_ranges"] == {"phase": [0.0, 1.0], "incline": [-10.0, 10.0], "speed": [0.8, 1.2]}
    assert spec["version"] == controller.VERSION == 2 and len(spec["train_tasks"]) == 14
    np.testing.assert_array_equal(arrays["trained_ranges"], [[0, 1], [-10, 10], [0.8, 1.2]])
    np.testing.assert_array_equal(arrays["normalisation_ranges"], [[0, 1], [-10, 10], [0.6, 1.4]])
    assert not list(Path(exported["dnn"][0]).parent.glob(".*tmp*")), "temporary files left behind"


def test_imports_and_runs_without_tensorflow(exported):
    blocker = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("tensorflow", "keras", "tf_keras"):
                    raise ImportError(f"{name} is blocked in this test")
                return None
        sys.meta_path.insert(0, Block())
        from gaitlib.deploy import controller
        for path in sys.argv[1:]:
            angles = controller.load(path)(0.5, 0.0, 1.0)
            assert angles.shape == (3,), angles.shape
        assert not any(m.split(".")[0] in ("tensorflow", "keras") for m in sys.modules)
        print("OK")
    """)
    paths = [str(exported[name][0]) for name in ("dnn", "bilstm", "lstm_gru")]
    done = subprocess.run([sys.executable, "-c", blocker, *paths], capture_output=True, text=True, cwd=REPO,
                          timeout=120, check=False)
    assert done.returncode == 0 and "OK" in done.stdout, done.stderr[-3000:]


def test_shapes_and_broadcasting(exported):
    from gaitlib.deploy import controller

    evaluator = controller.load(exported["lstm_gru"][0])
    assert evaluator(0.5, 0.0, 1.0).shape == (3,)
    assert evaluator(np.float64(0.5), 0.0, 1.0).shape == (3,)
    phase = np.linspace(0, 1, 7)
    assert evaluator(phase, 0.0, 1.0).shape == (7, 3)
    assert evaluator(phase[:, None], np.array([-5.0, 5.0]), 1.0).shape == (7, 2, 3)
    one = evaluator(0.25, 2.5, 1.1)
    np.testing.assert_allclose(evaluator(np.array([0.25, 0.25]), 2.5, 1.1), np.stack([one, one]), atol=1e-5)
    first = evaluator(0.1, 0.0, 1.0)
    evaluator(0.9, 5.0, 1.2)
    np.testing.assert_array_equal(first, evaluator(0.1, 0.0, 1.0))  # results are not buffers reused later


def test_rejects_out_of_range_and_nan(exported):
    from gaitlib.deploy import controller

    evaluator = controller.load(exported["gru"][0])
    for args, name in [((1.2, 0.0, 1.0), "phase"), ((-0.1, 0.0, 1.0), "phase"), ((0.5, 12.0, 1.0), "incline_deg"),
                       ((0.5, 0.0, 1.5), "speed_mps"), ((0.5, 0.0, 0.5), "speed_mps"),
                       ((np.array([0.2, 0.4]), np.array([0.0, -11.0]), 1.0), "incline_deg")]:
        with pytest.raises(ValueError, match=name):
            evaluator(*args)
    for args, name in [((float("nan"), 0.0, 1.0), "phase"), ((0.5, np.nan, 1.0), "incline_deg"),
                       ((np.array([0.5, np.nan]), 0.0, 1.0), "phase")]:
        with pytest.raises(ValueError, match=f"{name}.*NaN"):
            evaluator(*args)
        with pytest.raises(ValueError, match="NaN"):
            evaluator(*args, clamp=True)  # NaN has no value to clamp to


def test_clamp(exported):
    from gaitlib.deploy import controller

    path = exported["dnn"][0]
    strict, clamping = controller.load(path), controller.load(path, clamp=True)
    # clamped to the trained range (Case 1: 0.8-1.2 m/s, -10 to +10 deg), not the normalisation range
    np.testing.assert_array_equal(clamping(1.3, 15.0, 2.0), strict(1.0, 10.0, 1.2))
    np.testing.assert_array_equal(strict(-0.5, -20.0, 0.1, clamp=True), strict(0.0, -10.0, 0.8))
    np.testing.assert_array_equal(strict(0.5, 0.0, 1.3, clamp=True), strict(0.5, 0.0, 1.2))
    np.testing.assert_allclose(clamping(np.array([0.5, 0.5]), np.array([0.0, 30.0]), 1.0),
                               strict(np.array([0.5, 0.5]), np.array([0.0, 10.0]), 1.0))
    with pytest.raises(ValueError):
        clamping(0.5, 30.0, 1.0, clamp=False)


def _structured_targets(study):
    """Targets with structure in every direction, so that no fit is trivial."""
    from gaitlib.data.preprocess import Targets

    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    speed, incline = np.array(study.tasks, dtype=float).T
    mean = np.stack([30 * np.sin(2 * np.pi * (phase[None, :] + j / 5)) * (1 + 0.3 * speed[:, None])
                     + (j + 1) * incline[:, None] + 0.05 * incline[:, None] ** 2 for j in range(3)], axis=-1)
    return Targets(list(study.tasks), tuple(study.joints), mean, np.full_like(mean, 1.5),
                   np.full((len(study.tasks), 3), 10), synthetic=True)


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("name", ["basis", "fsm", "interp"])
def test_baseline_export_matches_the_baseline(tmp_path, study, name, case):
    """Every baseline's controller.npz answers as the fitted baseline does: on the grid, at random points, at the
    FSM's ties (midway between grid tasks), on the edges of the trained range, and off the phase samples."""
    from gaitlib import baselines
    from gaitlib.baselines.export import export_baseline
    from gaitlib.common.config import load_case
    from gaitlib.deploy import controller

    train_tasks = load_case(case, study)
    if name == "basis":
        model = baselines.BasisModel(fourier_order=6, speed_degree=1, incline_degree=3)
    else:
        model = {"fsm": baselines.FSMModel, "interp": baselines.InterpModel}[name]()
    model.fit(_structured_targets(study), train_tasks, study)
    path = export_baseline(model, tmp_path / f"{name}.npz", study, train_tasks=train_tasks)
    evaluator = controller.load(path)
    assert evaluator.kind == ("basis" if name == "basis" else "task_curves")
    assert evaluator.trained_ranges["speed_mps"] == (0.8, 1.2)
    assert evaluator.normalisation_ranges["speed_mps"] == (0.6, 1.4)
    grid = _grid(study)
    np.testing.assert_allclose(evaluator(*grid), model.predict(*grid), rtol=0, atol=1e-8)
    rng = np.random.default_rng(1)
    p, i, s = rng.uniform(0, 1, 400), rng.uniform(-10, 10, 400), rng.uniform(0.6, 1.4, 400)
    np.testing.assert_allclose(evaluator(p, i, s, extrapolate=True), model.predict(p, i, s), rtol=0, atol=1e-8)
    speeds, inclines = np.meshgrid(np.linspace(0.8, 1.2, 9), np.linspace(-10, 10, 17))  # midpoints and edges
    phases = rng.uniform(0, 1, speeds.shape)
    np.testing.assert_allclose(evaluator(phases, inclines, speeds), model.predict(phases, inclines, speeds),
                               rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="speed_mps.*trained range"):
        evaluator(p, i, s)
    np.testing.assert_allclose(evaluator(0.3, 4.0, 0.9), model.predict(0.3, 4.0, 0.9), rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="speed_mps"):
        evaluator(0.3, 4.0, 2.0)
    velocity = evaluator.velocity(np.array([0.0, 0.37, 1.0]), 2.0, 1.0)  # a finite difference across phase 0
    assert velocity.shape == (3, 3) and np.isfinite(velocity).all()


# ---------------------------------------------------------------- trained range vs normalisation range


def test_trained_range_is_checked_not_the_normalisation_range(exported):
    from gaitlib.deploy import controller

    path = exported["gru"][0]
    evaluator = controller.load(path)
    assert evaluator.trained_range_known
    assert evaluator.trained_ranges == {"phase": (0.0, 1.0), "incline_deg": (-10.0, 10.0), "speed_mps": (0.8, 1.2)}
    assert evaluator.normalisation_ranges["speed_mps"] == (0.6, 1.4)
    assert "trained range" in repr(evaluator) and "normalisation range" in repr(evaluator)
    for args in [(0.5, 0.0, 1.3), (0.5, 0.0, 0.7), (np.array([0.1, 0.2]), 0.0, np.array([1.0, 1.25]))]:
        with pytest.raises(ValueError, match=r"speed_mps = .* outside the trained range \[0.8, 1.2\] m/s.*"
                                             r"extrapolate=True .*normalisation range \[0.6, 1.4\] m/s"):
            evaluator(*args)
    # asked for explicitly: the model's answer inside the normalisation range
    x = np.array([[0.5, 0.5, (1.3 - 0.6) / 0.8]])
    np.testing.assert_allclose(evaluator(0.5, 0.0, 1.3, extrapolate=True), evaluator.predict_normalised(x)[0],
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(evaluator(np.array([0.5]), 0.0, 1.3, extrapolate=True),
                               evaluator.predict_normalised(x), rtol=0, atol=1e-6)
    extrapolating = controller.load(path, extrapolate=True)
    np.testing.assert_array_equal(extrapolating(0.5, 0.0, 1.3), evaluator(0.5, 0.0, 1.3, extrapolate=True))
    with pytest.raises(ValueError, match="trained range"):
        extrapolating(0.5, 0.0, 1.3, extrapolate=False)
    # beyond the normalisation range even extrapolation stops, and the message names that range only
    for args in [(0.5, 0.0, 1.5), (0.5, -12.0, 1.0), (np.array([0.5, 0.5]), 0.0, np.array([1.0, 0.5]))]:
        with pytest.raises(ValueError, match=r"outside the normalisation range") as caught:
            evaluator(*args, extrapolate=True)
        assert "trained range" not in str(caught.value)
    np.testing.assert_array_equal(evaluator(0.5, 0.0, 1.5, extrapolate=True, clamp=True),
                                  evaluator(0.5, 0.0, 1.4, extrapolate=True))
    with pytest.raises(ValueError, match=r"phase = 1.5 is outside \[0, 1\]"):
        evaluator(1.5, 0.0, 1.0, extrapolate=True)
    with pytest.raises(ValueError, match="speed_mps is NaN"):
        evaluator(0.5, 0.0, float("nan"), extrapolate=True, clamp=True)


def _small_dnn(name="dnn"):
    from gaitlib import models
    from gaitlib.models import training

    training.set_seed(3)
    return models.build_model(name, (8, 8, 4))


@pytest.mark.parametrize("case, speed, incline", [(1, [0.8, 1.2], [-10.0, 10.0]), (2, [0.8, 1.2], [-10.0, 10.0])])
def test_both_cases_record_their_training_tasks(tmp_path, study, case, speed, incline):
    from gaitlib.common.config import load_case
    from gaitlib.deploy import controller
    from gaitlib.models import export

    tasks = load_case(case, study)
    path = export.export_controller(_small_dnn(), tmp_path / "c.npz", study, train_tasks=tasks)
    spec, _ = controller.read(path)
    assert spec["trained_ranges"]["speed"] == speed and spec["trained_ranges"]["incline"] == incline
    assert [tuple(t) for t in spec["train_tasks"]] == [tuple(t) for t in tasks]
    assert controller.load(path).train_tasks == tuple(tuple(t) for t in tasks)


def test_a_narrower_training_set_narrows_the_trained_range(tmp_path, study):
    from gaitlib.deploy import controller
    from gaitlib.models import export

    path = export.export_controller(_small_dnn(), tmp_path / "c.npz", study,
                                    train_tasks=[(1.0, -5.0), (1.0, 5.0), (1.2, 0.0)])
    evaluator = controller.load(path)
    assert evaluator.trained_ranges["incline_deg"] == (-5.0, 5.0)
    assert evaluator.trained_ranges["speed_mps"] == (1.0, 1.2)
    with pytest.raises(ValueError, match=r"incline_deg = 7.5 is outside the trained range \[-5, 5\] deg"):
        evaluator(0.5, 7.5, 1.1)
    np.testing.assert_array_equal(evaluator(0.5, 7.5, 1.1, clamp=True), evaluator(0.5, 5.0, 1.1))
    assert evaluator(0.5, 7.5, 0.9, extrapolate=True).shape == (3,)


def test_export_needs_valid_training_tasks(tmp_path, study):
    from gaitlib.models import export

    model = _small_dnn()
    with pytest.raises(TypeError, match="train_tasks"):
        export.export_controller(model, tmp_path / "a.npz", study)
    for bad, message in [([], "empty"), ([(1.0, 0.0), (1.6, 0.0)], "outside the normalisation range"),
                         ([(1.0, 0.0, 2.0)], "pair"), ([(float("nan"), 0.0)], "pair"), (None, "expected")]:
        with pytest.raises(ValueError, match=message):
            export.export_controller(model, tmp_path / "a.npz", study, train_tasks=bad)
    assert not list(tmp_path.iterdir()), "nothing is written for bad training tasks"


def test_version_1_files_still_load(tmp_path, exported):
    """Files from before the trained range: one "ranges" entry; its trained range is the normalisation range."""
    import json

    from gaitlib.deploy import controller

    spec, arrays = controller.read(exported["lstm"][0])
    old = {k: v for k, v in spec.items() if k not in ("trained_ranges", "normalisation_ranges", "train_tasks",
                                                        "trained_ranges_note")}
    old.update(version=1, ranges=spec["normalisation_ranges"])
    arrays = {k: v for k, v in arrays.items() if k not in ("trained_ranges", "normalisation_ranges")}
    np.savez(tmp_path / "v1.npz", spec=np.array(json.dumps(old)), ranges=np.array([[0, 1], [-10, 10], [0.6, 1.4]]),
             **arrays)
    evaluator, current = controller.load(tmp_path / "v1.npz"), controller.load(exported["lstm"][0])
    assert not evaluator.trained_range_known and evaluator.trained_ranges == evaluator.normalisation_ranges
    assert "trained range unknown" in repr(evaluator)
    np.testing.assert_array_equal(evaluator(0.3, 2.5, 1.3), current(0.3, 2.5, 1.3, extrapolate=True))
    with pytest.raises(ValueError, match=r"trained range \[0.6, 1.4\] m/s \(not recorded in this file"):
        evaluator(0.3, 2.5, 1.5)
