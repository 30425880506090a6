"""Controller.personalized (docs/study.md 15): NumPy only, equal to personalize at the grid tasks, continuous,
saved and reloaded, and refusing what it cannot do."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def population(tmp_path_factory, synthetic_outputs, study):
    """A DNN with spread random weights exported with the synthetic subjects' curves; the strides of one."""
    from test_controller import _spread_weights

    from gaitlib import models
    from gaitlib.common.config import load_case
    from gaitlib.data.preprocess import personal_reference, task_inputs
    from gaitlib.deploy import controller
    from gaitlib.models import export, training

    _, result = synthetic_outputs
    gait = result.gait
    held_out = gait.subjects[0]
    reference = personal_reference(gait.without(held_out), study, study.tasks)
    training.set_seed(3)
    model = models.build_model("dnn", study.hidden)
    _spread_weights(model, 3, task_inputs(study.tasks, study).astype("float32"))
    path = export.export_controller(model, tmp_path_factory.mktemp("personal") / "dnn.npz", study,
                                    train_tasks=load_case(1, study), personal=reference)
    strides = np.stack([gait.strides[(held_out, 1.0, 0.0)][j][:5] for j in study.joints], axis=-1)  # (5, 150, J)
    return controller.load(path), reference, strides, path


def _population_curves(gait_controller, tasks):
    phase = np.arange(150) / 149
    tasks = np.asarray(tasks, float)
    return np.transpose(gait_controller._float64()(phase[None, :], tasks[:, 1:2], tasks[:, 0:1]), (0, 2, 1))


@pytest.mark.parametrize("method", ["population", "offset", "deviation", "map", "recommended"])
def test_equals_personalize_at_the_grid_tasks(population, study, method):
    from gaitlib.personalization import personalize

    gait_controller, reference, strides, _ = population
    person = gait_controller.personalized(strides, 1.0, 0.0, method=method)
    tasks = reference["personal_tasks"]
    curves = _population_curves(gait_controller, tasks)
    task = [tuple(t) for t in tasks.tolist()].index((1.0, 0.0))
    expected = personalize(curves, reference["personal_subjects"], np.transpose(strides, (0, 2, 1)), task,
                           method=method, stride_sd=reference["personal_stride_sd"])
    phase = np.arange(150) / 149
    got = np.transpose(person(phase[None, :], tasks[:, 1:2], tasks[:, 0:1]), (0, 2, 1))
    assert np.abs(got - expected).max() < 1e-4
    # the scalar query path gives the same
    assert np.abs(person(float(phase[40]), float(tasks[5, 1]), float(tasks[5, 0])) - expected[5, :, 40]).max() < 1e-4
    if method != "population":
        assert np.abs(got - curves).max() > 0.1  # it did personalize


def test_the_file_carries_the_population_curves_it_personalizes(population):
    """The export stores the model's own curves at the subjects' tasks, so personalizing never evaluates it there."""
    gait_controller, reference, _, path = population
    stored = np.load(path)["personal_population"]
    np.testing.assert_array_equal(stored, _population_curves(gait_controller, reference["personal_tasks"]))
    np.testing.assert_array_equal(gait_controller.population_at_personal_tasks(), stored)


def test_continuous_across_tasks_and_saved(population, tmp_path):
    from gaitlib.deploy import controller

    gait_controller, _, strides, _ = population
    person = gait_controller.personalized(strides, 0.9, 1.25, method="map")  # between grid tasks
    assert person.personal["calibration_task"] == [0.9, 1.25] and person.personal["method"] == "map"
    phase = np.linspace(0, 1, 7)
    for speed, incline in ((1.0, 0.0), (0.85, 7.5), (1.1, -2.5)):
        left = person(phase, incline - 1e-6, speed - 1e-6)
        right = person(phase, incline + 1e-6, speed + 1e-6)
        assert np.abs(left - right).max() < 1e-3
    path = person.save(tmp_path / "person.npz")
    again = controller.load(path)
    queries = (np.linspace(0, 1, 50), np.linspace(-10, 10, 50), np.linspace(0.8, 1.2, 50))
    np.testing.assert_array_equal(again(*queries), person(*queries))
    assert again.personal == person.personal


def test_refuses_what_it_cannot_do(population, study, tmp_path):
    from gaitlib.common.config import load_case
    from gaitlib.deploy import controller
    from gaitlib.models import export

    gait_controller, _, strides, _ = population
    with pytest.raises(ValueError, match="speed_mps = 1.3 is outside the trained range"):
        gait_controller.personalized(strides, 1.3, 0.0)
    with pytest.raises(ValueError, match=r"strides_deg: expected \(k, 150, 3\)"):
        gait_controller.personalized(strides[:, :100], 1.0, 0.0)
    with pytest.raises(ValueError, match="contains NaN"):
        gait_controller.personalized(np.full_like(strides, np.nan), 1.0, 0.0)
    with pytest.raises(ValueError, match="method='magic'"):
        gait_controller.personalized(strides, 1.0, 0.0, method="magic")
    with pytest.raises(ValueError, match="already personalized"):
        gait_controller.personalized(strides, 1.0, 0.0).personalized(strides, 1.0, 0.0)
    from gaitlib import models

    bare = export.export_controller(models.build_model("dnn", (4, 4, 4)), tmp_path / "bare.npz", study,
                                    train_tasks=load_case(1, study))
    with pytest.raises(ValueError, match="carries no training subjects' curves"):
        controller.load(bare).personalized(strides, 1.0, 0.0)


def test_personalizes_without_tensorflow(population, tmp_path):
    _, _, strides, path = population
    np.save(tmp_path / "strides.npy", strides)
    blocker = textwrap.dedent("""
        import sys
        import numpy as np
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("tensorflow", "keras", "pandas", "scipy"):
                    raise ImportError(f"{name} is blocked in this test")
                return None
        sys.meta_path.insert(0, Block())
        from gaitlib.deploy import controller
        gait = controller.load(sys.argv[1])
        person = gait.personalized(np.load(sys.argv[2]), 1.0, 0.0, method="recommended")
        assert person(0.5, 2.0, 1.1).shape == (3,)
        person.save(sys.argv[3])
        assert controller.load(sys.argv[3]).personal["method"] in ("population", "offset", "deviation", "map")
        print("OK", person.personal["method"])
    """)
    done = subprocess.run([sys.executable, "-c", blocker, str(path), str(tmp_path / "strides.npy"),
                           str(tmp_path / "person.npz")], capture_output=True, text=True, cwd=REPO, timeout=120,
                          check=False)
    assert done.returncode == 0 and "OK" in done.stdout, done.stderr[-3000:]
