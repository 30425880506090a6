"""The budget choice's kernel-initialiser candidate (gaitlib.experiments.recipe_choice, docs/convergence.md)."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.parametrize("name", ["dnn", "gru", "bilstm"])
def test_he_candidates_redraw_only_the_input_kernels(name):
    from gaitlib.experiments.recipe_choice import with_initializer
    from gaitlib.models import build_model
    from gaitlib.models.training import set_seed

    set_seed(3)
    built = build_model(name, (32, 64, 8))
    before = {w.path: np.array(w.numpy()) for w in built.weights}
    with_initializer(built, "he_uniform", seed=3)
    kernels = 0
    for weight in built.weights:
        value, old = np.array(weight.numpy()), before[weight.path]
        if weight.path.split("/")[-1] == "kernel":
            kernels += 1
            fan_in = value.shape[0]
            assert not np.allclose(value, old), weight.path
            assert np.abs(value).max() <= np.sqrt(6.0 / fan_in) + 1e-6, weight.path  # he_uniform's limit
            # glorot's limit is sqrt(6 / (fan_in + fan_out)): he's draws reach past it
            assert np.abs(value).max() > np.sqrt(6.0 / (fan_in + value.shape[1])), weight.path
        else:  # recurrent kernels and biases as built
            np.testing.assert_array_equal(value, old, err_msg=weight.path)
    assert kernels == 3 * (2 if name.startswith("bi") else 1) + 1  # three hidden layers (each direction) + output


def test_the_default_initializer_leaves_the_model_as_built():
    from gaitlib.common.config import load_study
    from gaitlib.experiments.recipe_choice import INITIALIZERS, budget_candidates, with_initializer
    from gaitlib.models import build_model

    built = build_model("dnn", (8, 8, 4))
    before = [np.array(w.numpy()) for w in built.weights]
    with_initializer(built, INITIALIZERS[0], seed=1)
    for value, old in zip(built.weights, before):
        np.testing.assert_array_equal(np.array(value.numpy()), old)
    known = budget_candidates(load_study())
    assert known["converge-lr0.01-b64-he"].initializer == "he_uniform"
    assert known["converge-lr0.01-b64"].initializer == "glorot_uniform"
