"""Personalization (docs/study.md 15) on constructed people: what each method must recover, and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlib.personalization import METHODS, fit_map, personalize, recommended_method

T, J, P, S = 6, 3, 150, 9
PHASE = np.arange(P) / (P - 1)


def _population(rng) -> np.ndarray:
    speeds = np.linspace(0.8, 1.2, T)[:, None, None]
    joint = np.arange(J)[None, :, None]
    return 20 * np.sin(2 * np.pi * PHASE + joint) * speeds + 3 * joint + rng.normal(0, 0.1, (T, 1, 1))


def _shape(rng) -> np.ndarray:
    """A smooth personal deviation curve (J, P)."""
    a, b, c = rng.normal(0, 1, (3, J, 1))
    return 2 * a + 1.5 * b * np.sin(2 * np.pi * PHASE) + c * np.cos(4 * np.pi * PHASE)


def _people(rng, n=S, wobble=0.0):
    """Training subjects: the mean plus a personal deviation that persists over tasks, plus a per-task wobble."""
    population = _population(rng)
    subjects = np.stack([population + _shape(rng)[None] + wobble * rng.normal(0, 1, (T, J, 1)) for _ in range(n)])
    return population, subjects


def test_offset_recovers_a_constant_offset_exactly():
    rng = np.random.default_rng(1)
    population, subjects = _people(rng)
    offset = np.array([4.0, -2.0, 1.5])[:, None]
    strides = np.repeat((population[2] + offset)[None], 3, axis=0)
    got = personalize(population, subjects, strides, 2, method="offset", stride_sd=np.zeros((J, P)))
    np.testing.assert_allclose(got, population + offset[None], atol=1e-12)


def test_deviation_recovers_a_deviation_that_is_the_same_at_every_task():
    rng = np.random.default_rng(2)
    population, subjects = _people(rng)
    own = _shape(rng)
    strides = (population[4] + own)[None]
    got = personalize(population, subjects, strides, 4, method="deviation", n_strides=5)
    np.testing.assert_allclose(got, population + own[None], atol=1e-12)


def test_noise_only_strides_leave_the_map_near_the_population():
    rng = np.random.default_rng(3)
    population, _ = _people(rng)
    subjects = population[None] + rng.normal(0, 0.05, (S, T, J, 1))  # training subjects barely differ
    sd = np.full((J, P), 3.0)
    strides = population[1][None] + sd * rng.normal(0, 1, (1, J, P))  # the mean person, one noisy stride
    mapped = personalize(population, subjects, strides, 1, method="map", stride_sd=sd)
    raw = personalize(population, subjects, strides, 1, method="deviation", stride_sd=sd)
    assert np.abs(mapped - population).mean() < 0.05 * np.abs(raw - population).mean()


def test_map_learns_how_much_of_a_deviation_carries_over():
    rng = np.random.default_rng(4)
    population = _population(rng)
    gains = np.linspace(0.0, 1.0, T)[:, None, None]  # task 0 carries nothing of the calibration task's deviation
    shapes = [_shape(rng) for _ in range(S + 1)]
    subjects = np.stack([population + gains * shape[None] for shape in shapes[:S]])
    person = population + gains * shapes[S][None]
    strides = person[T - 1][None]
    fitted = fit_map(population, subjects, T - 1, stride_sd=np.zeros((J, P)))
    np.testing.assert_allclose(fitted.coefficients, np.broadcast_to(gains[:, :, 0], (T, J)), atol=0.05)
    got = personalize(population, subjects, strides, T - 1, method="map", stride_sd=np.zeros((J, P)))
    assert np.abs(got - person).max() < 0.05 * np.abs(person - population).max()
    # the deviation method assumes full carry-over and is wrong at the low-gain tasks
    raw = personalize(population, subjects, strides, T - 1, method="deviation")
    assert np.abs(raw - person)[0].mean() > 10 * np.abs(got - person)[0].mean()


def test_recommended_is_chosen_on_the_training_subjects():
    rng = np.random.default_rng(5)
    population, subjects = _people(rng, wobble=0.2)
    quiet = np.full((J, P), 0.1)
    assert recommended_method(population, subjects, 0, quiet, 5) in ("deviation", "map")
    # training subjects that are the population plus noise: nothing to personalize, whatever the strides
    flat = population[None] + rng.normal(0, 0.01, (S, T, J, 1))
    assert recommended_method(population, flat, 0, np.full((J, P), 5.0), 1) in ("population", "map")
    strides = population[0][None] + 5.0 * rng.normal(0, 1, (1, J, P))
    got = personalize(population, flat, strides, 0, stride_sd=np.full((J, P), 5.0))
    assert np.abs(got - population).mean() < 0.5


@pytest.mark.parametrize("method", METHODS)
def test_every_method_keeps_the_shape(method):
    rng = np.random.default_rng(6)
    population, subjects = _people(rng)
    strides = population[3][None] + rng.normal(0, 1, (2, J, P))
    assert personalize(population, subjects, strides, 3, method=method).shape == (T, J, P)


@pytest.mark.parametrize("change, message", [
    ({"method": "magic"}, "method='magic'"),
    ({"population": np.zeros((T, J))}, "population: expected 3 dimensions"),
    ({"subjects": np.zeros((S, T, J, P - 1))}, "subjects: expected shape"),
    ({"calibration": np.zeros((2, J + 1, P))}, "calibration: expected shape"),
    ({"calibration": np.full((2, J, P), np.nan)}, "calibration: contains NaN"),
    ({"calibration_task": T}, "calibration_task=6"),
    ({"n_strides": 4}, "n_strides=4: calibration holds 2 strides"),
    ({"stride_sd": np.ones((J, 2))}, "stride_sd: expected"),
])
def test_bad_input_names_the_argument(change, message):
    rng = np.random.default_rng(7)
    population, subjects = _people(rng)
    arguments = {"population": population, "subjects": subjects, "calibration": np.zeros((2, J, P)),
                 "calibration_task": 0, "method": "offset", "n_strides": None, "stride_sd": None, **change}
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        personalize(**arguments)


def test_a_correction_is_the_same_at_one_query_as_over_arrays_and_exact_at_the_grid():
    from gaitlib.deploy.personal import Correction, TaskGrid

    rng = np.random.default_rng(5)
    tasks = [(s, i) for s in (0.8, 1.0, 1.2) for i in (-10.0, -5.0, 0.0, 5.0, 10.0)]
    table = rng.normal(0, 3, (len(tasks), 3, 150))
    correction = Correction(TaskGrid(tasks), table)
    phase, speed, incline = rng.uniform(0, 1, 200), rng.uniform(0.8, 1.2, 200), rng.uniform(-10, 10, 200)
    together = correction(phase, speed, incline)
    one_by_one = np.array([correction.scalar(p, s, i) for p, s, i in zip(phase, speed, incline)])
    np.testing.assert_allclose(one_by_one, together, rtol=0, atol=1e-12)
    np.testing.assert_allclose(correction.scalar(40 / 149, 1.0, 5.0), table[tasks.index((1.0, 5.0)), :, 40],
                               rtol=0, atol=1e-12)
