"""The training recipe (docs/study.md 16): the stop rule, the schedule, the non-finite stop, the weights
kept, its thresholds' checks, and the fast and plain paths equal under it; the budget recipe's schedule, its
fixed epochs, last weights and checks (docs/convergence.md "The budget recipe")."""

from __future__ import annotations

import numpy as np
import pytest

from gaitlib.models.recipe import (
    PAPER,
    STOP_REASONS,
    Recipe,
    budget_schedule,
    convergence_record,
    load_recipe,
    without_wall_time,
)


class _Model:
    """What the recipe's callbacks touch: a learning rate, weights, stop_training."""

    class _Optimizer:
        learning_rate = 0.01

    def __init__(self):
        self.optimizer, self.stop_training, self.weights = self._Optimizer(), False, [np.zeros(2)]

    def get_weights(self):
        return [w.copy() for w in self.weights]

    def set_weights(self, weights):
        self.weights = [w.copy() for w in weights]


def _drive(recipe: Recipe, losses: list[float]):
    """Feed a loss sequence to the recipe's callbacks as a training would; the weights of epoch k are [k, k]."""
    model, callbacks = _Model(), recipe.callbacks()
    for callback in callbacks:
        callback.set_model(model)
        callback.on_train_begin()
    seen, rates = [], []
    for epoch, loss in enumerate(losses):
        for callback in callbacks:
            callback.on_epoch_begin(epoch)
        rates.append(float(model.optimizer.learning_rate))
        model.weights = [np.full(2, float(epoch))]
        seen.append(loss)
        logs = {"loss": loss}
        for callback in callbacks:
            callback.on_epoch_end(epoch, logs)
        if model.stop_training:
            break
    for callback in callbacks:
        callback.on_train_end()
    return model, rates, convergence_record(recipe, callbacks, seen, len(losses), 1.0)


RULE = Recipe("converge", clipnorm=1.0, lr_factor=0.5, lr_patience=2, min_lr=1e-5, stop_patience=3, min_delta=0.01)


def test_stop_rule_stops_after_patience_epochs_without_a_relative_improvement():
    # 4 -> 3.99 -> 3.98 -> 3.97: each under 1 % below the best (4), so epochs 4, 5, 6 wait; the 6th stops
    losses = [10.0, 5.0, 4.0, 3.99, 3.98, 3.97, 1.0, 0.5]
    model, rates, record = _drive(RULE, losses)
    assert record["epochs_run"] == 6 and record["stop_reason"] == "converged" and record["epoch_cap"] == 8
    # the weights kept are those of the lowest loss seen (epoch 6: 3.97), not of the last 1 % improvement
    assert record["best_epoch"] == 6 and record["best_loss"] == pytest.approx(3.97)
    np.testing.assert_array_equal(model.weights[0], [5.0, 5.0])
    # the plateau schedule halved the rate after lr_patience epochs without improvement
    assert rates[:5] == pytest.approx([0.01] * 5) and rates[5] == pytest.approx(0.005)
    assert record["lr_reductions"] == 1
    # a loss that keeps falling by more than 1 % runs to the cap
    _, _, capped = _drive(RULE, [10.0 * 0.9 ** k for k in range(12)])
    assert capped["epochs_run"] == 12 and capped["stop_reason"] == "epoch cap"


def test_hold_and_warmup():
    held = Recipe(**{**RULE.record(), "hold_epochs": 8, "warmup_epochs": 4})
    model, rates, record = _drive(held, [5.0] * 20)
    # flat from the start: nothing watched in the 8 held epochs; the 9th sets the best, 3 more stop it
    assert record["stop_reason"] == "converged" and record["epochs_run"] == 8 + 1 + 3
    assert rates[:4] == pytest.approx([0.0025, 0.005, 0.0075, 0.01])  # the ramp, then the rate itself
    assert rates[4:9] == pytest.approx([0.01] * 5)


def test_no_cut_and_no_stop_while_on_the_initial_plateau():
    """A seed that stays near its first epoch's loss (predicting about the mean) keeps its full rate and goes on;
    once below escape_fraction x that loss, the usual rules apply; one that never leaves runs to the cap."""
    aware = Recipe(**{**RULE.record(), "escape_fraction": 0.1})
    stuck_then_off = [100.0, 60.0] + [59.9] * 10 + [20.0, 5.0, 1.0, 0.99, 0.99, 0.99, 0.99, 0.99]
    _, rates, record = _drive(aware, stuck_then_off)
    assert rates[:13] == pytest.approx([0.01] * 13)      # 10 flat epochs at 0.6 x the first: no cut
    assert record["stop_reason"] == "converged" and record["epochs_run"] == 18  # 1.0 is best; 3 waits
    _, plain_rates, plain = _drive(RULE, stuck_then_off)  # without it: cut at once, stopped on the plateau
    assert plain["epochs_run"] == 5 and plain_rates[4] == pytest.approx(0.005)
    _, _, never = _drive(aware, [100.0] + [50.0] * 11)
    assert never["stop_reason"] == "epoch cap" and never["epochs_run"] == 12 and never["lr_reductions"] == 0


def test_paper_recipe_has_no_callbacks_and_fixed_epochs():
    assert PAPER.callbacks() == [] and PAPER.clipnorm is None
    _, _, record = _drive(PAPER, [3.0, 2.0, 2.5])
    assert record["stop_reason"] == "fixed epochs" and record["epochs_run"] == 3 and record["final_loss"] == 2.5


def test_the_wall_time_is_split_off_the_convergence_record():
    """params.yaml gets the record without the wall time (a retrained seed reproduces it), timing.yaml the time."""
    _, _, record = _drive(PAPER, [3.0, 2.0, 2.5])
    kept, wall_s = without_wall_time(record)
    assert wall_s == record["wall_s"] == 1.0 and "wall_s" not in kept
    assert kept == {k: v for k, v in record.items() if k != "wall_s"} and kept["final_loss"] == 2.5


def test_recipe_thresholds_are_checked():
    block = {k: v for k, v in RULE.record().items() if k != "name"}
    assert load_recipe("converge", block) == Recipe(**{**RULE.record(), "name": "converge"})
    assert load_recipe("paper", None) is PAPER
    with pytest.raises(ValueError, match="recipe.clipnorm=-1"):
        load_recipe("converge", {**block, "clipnorm": -1})
    with pytest.raises(ValueError, match="missing: stop_patience"):
        load_recipe("converge", {k: v for k, v in block.items() if k != "stop_patience"})
    with pytest.raises(ValueError, match="recipe='fast'"):
        load_recipe("fast", block)
    with pytest.raises(ValueError, match="escape_fraction must be below 1"):
        load_recipe("converge", {**block, "escape_fraction": 1.5})


def test_study_recipe_is_read_from_study_yaml(study):
    from gaitlib.study.training import study_recipe

    recipe = study_recipe({"recipe": "converge"}, study)
    assert recipe.converges and recipe.clipnorm == study.recipe["clipnorm"]
    assert recipe.stop_patience == study.recipe["stop_patience"]
    assert study_recipe({"recipe": "paper"}, study) is PAPER


# ---------------------------------------------------------------- real trainings, both paths

@pytest.fixture(scope="module")
def small_data():
    from gaitlib.models.losses import pack_targets

    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (60, 3)).astype("float32")
    mean = np.stack([20 * np.sin(2 * np.pi * x[:, 0]), 10 * x[:, 1], 5 * x[:, 2] - 3], axis=-1)
    return x, pack_targets(mean, np.ones_like(mean))


FAST_RULE = Recipe("converge", clipnorm=1.0, lr_factor=0.5, lr_patience=2, min_lr=1e-5, stop_patience=3,
                   min_delta=0.05, hold_epochs=2, warmup_epochs=2)


def _train_both_paths(x, y, name: str, **options) -> dict:
    """The same seed trained on the plain and the fast path: path -> (history, weights, model)."""
    from gaitlib import models
    from gaitlib.models import fastfit, training

    trained = {}
    for path, fit in (("plain", training.fit_plain), ("fast", fastfit.fit_fast)):
        training.set_seed(11)
        model = models.build_model(name, (16, 32, 8))
        trained[path] = (fit(model, x, y, **options), [w.numpy() for w in model.weights], model)
    return trained


@pytest.mark.parametrize("name", ["dnn", "gru"])
def test_fast_and_plain_paths_equal_under_the_recipe(small_data, name, keras_training):
    x, y = small_data
    trained = _train_both_paths(x, y, name, loss="mse", learning_rate=3e-2, batch_size=16, epochs=60,
                                verbose=False, shuffle="epoch", seed=4, recipe=FAST_RULE)
    plain, fast = trained["plain"][0], trained["fast"][0]
    record = fast.attrs["convergence"]
    assert record["stop_reason"] == "converged" and record["epochs_run"] < 60, record
    assert list(fast.columns) == list(plain.columns) == ["epoch", "loss", "learning_rate"]
    for key in ("epochs_run", "stop_reason", "best_epoch", "lr_reductions"):
        assert record[key] == plain.attrs["convergence"][key], key
    np.testing.assert_allclose(fast["loss"], plain["loss"], rtol=2e-3)
    np.testing.assert_allclose(fast["learning_rate"], plain["learning_rate"], rtol=1e-6)
    assert fast["learning_rate"].iloc[0] == pytest.approx(1.5e-2)  # the warm-up's first epoch
    # both keep the lowest-loss epoch's weights
    for ours, theirs in zip(trained["fast"][1], trained["plain"][1]):
        np.testing.assert_allclose(ours, theirs, rtol=1e-3, atol=5e-5)
    assert record["best_loss"] == pytest.approx(float(fast["loss"].min()))


def test_clipping_by_global_norm_matches_keras():
    import tensorflow as tf
    from keras.src.optimizers.base_optimizer import clip_by_global_norm

    from gaitlib.models.fastfit import _clip_by_global_norm

    grads = [tf.constant([[3.0, 4.0]]), tf.constant([12.0])]  # global norm 13
    for ours, theirs in zip(_clip_by_global_norm(grads, 1.0), clip_by_global_norm(grads, 1.0)):
        np.testing.assert_allclose(ours.numpy(), np.asarray(theirs), rtol=1e-6)
    assert float(tf.linalg.global_norm(_clip_by_global_norm(grads, 1.0))) == pytest.approx(1.0)
    small = _clip_by_global_norm(grads, 100.0)
    np.testing.assert_allclose(small[1].numpy(), [12.0])


# ---------------------------------------------------------------- the budget recipe

BUDGET_BLOCK = {"clipnorm": 1.0, "schedule": "linear", "warmup_epochs": 2, "floor": 0.0, "epsilon": 1e-7,
                "epochs": {"dense": 6, "recurrent": 7, "bidirectional": 8}}
BUDGET = load_recipe("budget", {"budget": BUDGET_BLOCK})


def _epoch_end_rates(schedule, epochs: int, steps: int) -> np.ndarray:
    return np.array([float(schedule((epoch + 1) * steps)) for epoch in range(epochs)])


@pytest.mark.parametrize("floor", [0.0, 0.05])
def test_budget_schedule_warms_up_linearly_then_decays_to_its_floor_at_the_last_epoch(floor):
    steps, peak = 4, 0.01
    linear = _epoch_end_rates(budget_schedule("linear", peak, 10, steps, 4, floor), 10, steps)
    # the warm-up: peak x epoch / warmup_epochs at each epoch's end, the converge recipe's ramp; within an epoch,
    # per step from 0 at the first
    np.testing.assert_allclose(linear[:4], [0.0025, 0.005, 0.0075, 0.01], rtol=1e-6)
    assert float(budget_schedule("linear", peak, 10, steps, 4, floor)(0)) == 0.0
    # then linear: equal steps down to floor x peak at the end of the last epoch
    np.testing.assert_allclose(linear[3:], peak * (floor + (1 - floor) * np.linspace(1, 0, 7)), rtol=1e-5, atol=1e-9)
    cosine = _epoch_end_rates(budget_schedule("cosine", peak, 10, steps, 4, floor), 10, steps)
    np.testing.assert_allclose(cosine[:4], linear[:4], rtol=1e-6)
    expected = peak * (floor + (1 - floor) * 0.5 * (1 + np.cos(np.pi * np.arange(7) / 6)))
    np.testing.assert_allclose(cosine[3:], expected, rtol=1e-5, atol=1e-9)
    assert cosine[-1] == pytest.approx(floor * peak, abs=1e-9) and linear[-1] == pytest.approx(floor * peak, abs=1e-9)
    assert np.all(np.diff(cosine[3:]) < 0) and np.all(np.diff(linear[3:]) < 0)
    # no warm-up: the decay from the first step
    assert float(budget_schedule("linear", peak, 5, steps, 0, floor)(0)) == pytest.approx(peak)


def test_budget_recipe_runs_its_budget_and_keeps_the_last_weights():
    """No plateau cut, no early stop: a flat loss (which the converge recipe stops) runs every epoch given; the
    weights kept are the last epoch's, whose loss is the one recorded as kept."""
    flat = [5.0, 4.0] + [4.0] * 10 + [4.5]
    model, rates, record = _drive(BUDGET, flat)
    assert record["stop_reason"] == "budget" and record["epochs_run"] == len(flat) == record["epoch_cap"]
    assert record["best_epoch"] == len(flat) and record["best_loss"] == record["final_loss"] == 4.5
    np.testing.assert_array_equal(model.weights[0], [12.0, 12.0])  # the last epoch's, not the lowest loss's
    assert "lr_reductions" not in record and rates == pytest.approx([0.01] * len(flat))  # no callback sets the rate
    assert "budget" in STOP_REASONS
    _, _, converge = _drive(RULE, flat)
    assert converge["stop_reason"] == "converged" and converge["epochs_run"] < len(flat)


def test_a_non_finite_loss_stops_a_budget_seed_with_its_last_finite_weights():
    model, _, record = _drive(BUDGET, [3.0, 2.0, float("nan"), 1.0, 1.0])
    assert record["stop_reason"] == "non-finite loss" and record["epochs_run"] == 3 and record["final_loss"] == "nan"
    assert record["best_epoch"] == 2 and record["best_loss"] == 2.0
    np.testing.assert_array_equal(model.weights[0], [1.0, 1.0])  # epoch 2's: the seed is written and judged (a)


def test_budget_recipe_is_read_and_recorded():
    assert BUDGET.budgeted and BUDGET.converges and not PAPER.converges
    assert dict(BUDGET.budgets) == BUDGET_BLOCK["epochs"] and BUDGET.schedule == "linear" and BUDGET.clipnorm == 1.0
    record = BUDGET.record()
    # the fingerprint has the schedule, warm-up, floor, clipping, epsilon and every family's budget ...
    assert record == {"name": "budget", "clipnorm": 1.0, "warmup_epochs": 2, "schedule": "linear", "floor": 0.0,
                      "epsilon": 1e-7, "budgets": {"dense": 6, "recurrent": 7, "bidirectional": 8}}
    assert Recipe(**record) == BUDGET  # as a distributed search rebuilds it
    # ... and the converge and paper recipes' records are as before the budget recipe
    before = {"name", "clipnorm", "lr_factor", "lr_patience", "min_lr", "stop_patience", "min_delta", "hold_epochs",
              "warmup_epochs", "escape_fraction"}
    assert set(RULE.record()) == set(PAPER.record()) == before


def test_study_yaml_has_a_budget_recipe(study):
    from gaitlib.common.validation import check_value
    from gaitlib.models.recipe import FAMILIES
    from gaitlib.study.training import study_recipe

    recipe = study_recipe({"recipe": "budget"}, study)
    assert recipe.budgeted and set(dict(recipe.budgets)) == set(FAMILIES)
    assert recipe.record()["budgets"] == study.recipe["budget"]["epochs"]
    assert study_recipe({"recipe": "converge"}, study).name == "converge"  # its block beside the converge keys
    assert check_value("recipe", "budget", "a profile") == "budget"


@pytest.mark.parametrize(("change", "message"), [
    ({"epochs": {"dense": 6, "recurrent": 0, "bidirectional": 8}}, r"recipe\.budget\.epochs\.recurrent=0"),
    ({"epochs": {"dense": 6, "recurrent": 7.5, "bidirectional": 8}}, r"recipe\.budget\.epochs\.recurrent=7\.5"),
    ({"epochs": {"dense": 6, "recurrent": 7}}, r"recipe\.budget\.epochs=.*dense, recurrent, bidirectional"),
    ({"schedule": "step"}, r"recipe\.budget\.schedule='step'"),
    ({"warmup_epochs": 6}, r"recipe\.budget\.warmup_epochs=6: must be below .*recipe\.budget\.epochs\.dense=6"),
    ({"floor": 1.0}, r"recipe\.budget\.floor=1\.0"),
    ({"clipnorm": 0}, r"recipe\.budget\.clipnorm=0"),
    ({"epsilon": -1e-7}, r"recipe\.budget\.epsilon"),
    ({"patience": 3}, r"'recipe\.budget' needs exactly the keys .*unknown: patience"),
])
def test_a_bad_budget_block_is_named(change, message):
    with pytest.raises(ValueError, match=message):
        load_recipe("budget", {"budget": {**BUDGET_BLOCK, **change}}, "study.yaml")


def test_a_missing_budget_block_or_key_is_named():
    with pytest.raises(ValueError, match="missing: floor"):
        load_recipe("budget", {"budget": {k: v for k, v in BUDGET_BLOCK.items() if k != "floor"}})
    with pytest.raises(ValueError, match=r"recipe\.budget=None"):
        load_recipe("budget", {"clipnorm": 1.0})


def test_each_model_trains_its_familys_budget(study):
    from gaitlib import models
    from gaitlib.common.budget import model_family

    families = {name: model_family(models.build_model(name, (4, 4, 2)).name) for name in models.SINGLE_MODELS}
    assert families == {"dnn": "dense", "lstm": "recurrent", "gru": "recurrent", "bilstm": "bidirectional",
                        "bigru": "bidirectional"}
    assert BUDGET.epochs_for(models.build_model("bigru", (4, 4, 2)), 300) == 8  # the profile's epochs not read
    assert RULE.epochs_for(models.build_model("bigru", (4, 4, 2)), 300) == 300


@pytest.mark.parametrize(("name", "shape"), [("dnn", "linear"), ("gru", "cosine")])
def test_fast_and_plain_paths_step_the_same_schedule(small_data, name, shape, keras_training):
    """Under the budget recipe both paths run exactly the family's budget (the epochs given are not read), with the
    same rate at the end of every epoch, down to the floor at the last, the same losses and the last weights."""
    from dataclasses import replace

    x, y = small_data  # 60 rows, batch 16: 4 steps an epoch, the last one partial
    recipe = replace(BUDGET, schedule=shape, floor=0.02)
    trained = _train_both_paths(x, y, name, loss="mse", learning_rate=2e-2, batch_size=16, epochs=300,
                                verbose=False, shuffle="epoch", seed=4, recipe=recipe)
    (plain, plain_weights, plain_model), (fast, fast_weights, fast_model) = trained["plain"], trained["fast"]
    budget = recipe.budget("dense" if name == "dnn" else "recurrent")
    expected = _epoch_end_rates(recipe.learning_rate(2e-2, budget, 4), budget, 4)
    for history in (plain, fast):
        record = history.attrs["convergence"]
        assert record["stop_reason"] == "budget" and record["epochs_run"] == record["epoch_cap"] == budget
        assert record["best_epoch"] == budget and record["best_loss"] == record["final_loss"]
        assert list(history.columns) == ["epoch", "loss", "learning_rate"]
        np.testing.assert_allclose(history["learning_rate"], expected, rtol=1e-6)
    np.testing.assert_array_equal(fast["learning_rate"].to_numpy(), plain["learning_rate"].to_numpy())
    assert fast["learning_rate"].iloc[0] == pytest.approx(1e-2)       # half the peak after 1 of 2 warm-up epochs
    assert fast["learning_rate"].iloc[-1] == pytest.approx(0.02 * 2e-2)  # the floor at the last epoch
    # both optimizers' rate is the schedule itself, and the fast path used the plain path's kind of Adam
    assert isinstance(plain_model.optimizer._learning_rate, type(fast_model.optimizer._learning_rate))
    np.testing.assert_allclose(fast["loss"], plain["loss"], rtol=2e-3)
    for ours, theirs in zip(fast_weights, plain_weights):  # the last epoch's weights on both
        np.testing.assert_allclose(ours, theirs, rtol=1e-3, atol=5e-5)


@pytest.mark.parametrize("recipe", ["converge", "budget"])
@pytest.mark.parametrize("fast", [True, False])
def test_non_finite_loss_stops_the_seed_at_once(small_data, fast, recipe, keras_training):
    from gaitlib import models
    from gaitlib.models import training

    x, y = small_data
    y = y.copy()
    y[7, 0] = np.nan  # one sample's target: every epoch's loss is NaN
    training.set_seed(2)
    history = training.fit(models.build_model("dnn", (8, 8, 4)), x, y, fast=fast, loss="mse", learning_rate=1e-2,
                           batch_size=16, epochs=40, verbose=False, seed=1,
                           recipe=BUDGET if recipe == "budget" else FAST_RULE)
    record = history.attrs["convergence"]
    assert record["stop_reason"] == "non-finite loss" and record["epochs_run"] == 1
    assert record["final_loss"] == "nan" and not np.isfinite(history["loss"].iloc[-1])
    if recipe == "budget":  # its cap is the family's budget, not the 40 asked for; no weights were better
        assert record["epoch_cap"] == 6 and record["best_loss"] == "nan" and record["best_epoch"] == 0


def test_the_budget_choice_trains_on_training_tasks_only(study):
    """The choice's candidates and hard runs, and its split: each case's training tasks less 2 held back."""
    from gaitlib.common.config import load_case
    from gaitlib.experiments.recipe_choice import budget_candidates, hard_runs, pick
    from gaitlib.models.tuning import validation_split

    known = budget_candidates(study)
    names = pick(["budget-*-lr0.01-b64", "converge-lr0.01-b64"], known)
    assert len(names) == 9 and names[-1] == "converge-lr0.01-b64"
    chosen = known["budget-cosine-120-lr0.003-b128-eps1e-08"]
    assert chosen.recipe.budget("bidirectional") == 120 and chosen.recipe.schedule == "cosine"
    assert chosen.recipe.epsilon == 1e-8 and (chosen.learning_rate, chosen.batch_size) == (0.003, 128)
    runs = hard_runs(["lstm-case2", "pool-failed"])
    assert runs == [(2, "lstm", 1), (2, "lstm", 2), (2, "lstm", 3), (1, "dnn", 8), (1, "dnn", 14), (1, "gru", 19)]
    for case, _, seed in runs:
        train = load_case(case, study)
        fitted, held = validation_split(train, 2, seed)
        assert len(held) == 2 and set(fitted) | set(held) == set(train) and not set(fitted) & set(held)
