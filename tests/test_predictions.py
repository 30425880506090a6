"""The study's predictions come from each model's controller, not Keras' ``predict``: the same numbers.

A seed's task predictions, surface and ``controller.npz`` are computed by the NumPy controller the seed
exports (``deploy.controller_files.controller_of``), and an ensemble's predictions are its members' saved ones,
averaged. Both must equal Keras' own ``predict`` within float32 rounding, for every model kind and both
phase encodings. The models are built, not trained (the maths are the same for any weights), and small,
so that the check costs seconds; the biases are drawn so that no unit sits at zero.
"""

from __future__ import annotations

import numpy as np
import pytest

from gaitlib import models
from gaitlib.common.config import load_case
from gaitlib.data.preprocess import model_inputs, task_inputs
from gaitlib.deploy.controller_files import controller_of
from gaitlib.evaluation.run_outputs import predict_tasks
from gaitlib.models.export import controller_content

HIDDEN = (8, 16, 4)
ATOL_DEG = 2e-4  # float32 rounding of angles of tens of degrees, summed over a few layers


def _built(name: str, encoding: str, seed: int) -> object:
    """The model ``name`` with random weights (an ensemble: of its members, each with its own)."""
    from gaitlib.data.preprocess import n_model_inputs

    rng = np.random.default_rng(seed)
    members = models.ENSEMBLES.get(name, (name,))
    built = []
    for member in members:
        model = models.build_model(member, HIDDEN, n_inputs=n_model_inputs(encoding))
        model.set_weights([rng.normal(0, 1.0, w.shape).astype("float32") for w in model.get_weights()])
        built.append(model)
    return models.ensemble_model(name, built) if name in models.ENSEMBLES else built[0]


@pytest.mark.parametrize("encoding", ["linear", "periodic"])
@pytest.mark.parametrize("name", ["dnn", "lstm", "gru", "bilstm", "bigru", "lstm_gru", "bilstm_bigru"])
def test_controller_predictions_equal_keras_predict(name, encoding, study, keras_training):
    model = _built(name, encoding, seed=len(name))
    controller = controller_of(*controller_content(model, study, train_tasks=load_case(1, study),
                                                   phase_encoding=encoding))
    tasks = list(study.tasks)
    ours = predict_tasks(controller, tasks, study)
    theirs = model.predict(task_inputs(tasks, study, encoding), batch_size=4096, verbose=0)
    theirs = theirs.reshape(ours.shape)
    assert np.abs(theirs).max() > 1e-2, "a model whose outputs are all near zero checks nothing"
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=ATOL_DEG * max(1.0, np.abs(theirs).max() / 10))
    phase, incline = np.meshgrid(np.linspace(0, 1, 7), np.linspace(-10, 10, 5), indexing="ij")
    surface = controller.predict_normalised(model_inputs(phase.ravel(), incline.ravel(), 1.0, study))
    keras_surface = model.predict(model_inputs(phase.ravel(), incline.ravel(), 1.0, study, encoding), verbose=0)
    np.testing.assert_allclose(surface, keras_surface, rtol=0,
                               atol=ATOL_DEG * max(1.0, np.abs(keras_surface).max() / 10))


def test_an_ensemble_is_the_mean_of_its_members_saved_predictions(study, tmp_path, keras_training):
    """What ``_write_seed`` does for an ensemble (averages its members' predictions.csv) equals Keras' predict
    of the ensemble model, and a member whose rows differ is refused by name."""
    import pandas as pd

    from gaitlib.study.training import _mean_of_members

    members = [_built(m, "linear", seed=n + 3) for n, m in enumerate(models.ENSEMBLES["lstm_gru"])]
    ensemble = models.ensemble_model("lstm_gru", members)
    tasks = list(study.tasks)[:4]
    folders = []
    for member in members:
        controller = controller_of(*controller_content(member, study, train_tasks=load_case(1, study)))
        pred = predict_tasks(controller, tasks, study)
        folder = tmp_path / member.name
        folder.mkdir()
        pd.DataFrame({"row": np.arange(pred.size), "pred": pred.ravel()}).to_csv(folder / "p.csv", index=False)
        folders.append(folder)
    mean = _mean_of_members(folders, "p.csv")["pred"].to_numpy()
    theirs = ensemble.predict(task_inputs(tasks, study), verbose=0).ravel()
    np.testing.assert_allclose(mean, theirs, rtol=0, atol=ATOL_DEG * max(1.0, np.abs(theirs).max() / 10))
    shuffled = pd.read_csv(folders[1] / "p.csv").iloc[::-1]
    shuffled.to_csv(folders[1] / "p.csv", index=False)
    with pytest.raises(ValueError, match=str(folders[1] / "p.csv")):
        _mean_of_members(folders, "p.csv")
