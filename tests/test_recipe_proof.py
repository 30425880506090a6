"""The recipe proof's rule (gaitlib.experiments.recipe_proof) on pools whose answer is known."""

import json

import numpy as np
import pandas as pd
import pytest

from gaitlib.experiments import recipe_proof as rp
from gaitlib.experiments.seed_pool_analysis import EPOCHS_CSV, RECORD_JSON, SEEDS_CSV


def _pool(folder, model, E, cpu_s, failed=()):
    folder.mkdir(parents=True)
    seeds = np.arange(1, len(E) + 1)
    pd.DataFrame({"model": model, "seed": seeds, "E": E, "failed": [s in failed for s in seeds],
                  "failed_rule": ["c" if s in failed else "" for s in seeds], "epochs": 100, "best_epoch": 100,
                  "stop_reason": "x", "best_loss": 0.1, "wall_s": cpu_s, "cpu_s": cpu_s}).to_csv(folder / SEEDS_CSV,
                                                                                                 index=False)
    pd.DataFrame({"model": model, "seed": seeds, "epoch": 10, "E": E}).to_csv(folder / EPOCHS_CSV, index=False)
    (folder / RECORD_JSON).write_text(json.dumps({"profile": "quick", "jobs": 2, "cpus": 2, "cpu": "test"}))


@pytest.fixture
def old_E():
    return np.random.default_rng(4).normal(2.0, 0.2, 12)


def test_a_recipe_better_cheaper_and_without_failures_wins(tmp_path, old_E):
    _pool(tmp_path / "converge_c1", "gru", old_E, 10.0, failed=(3,))
    _pool(tmp_path / "budget_c1", "gru", 0.9 * old_E, 5.0)
    _pool(tmp_path / "converge_c2", "lstm", old_E, 10.0)
    _pool(tmp_path / "budget_c2", "lstm", 0.95 * old_E, 5.0)
    table = rp.comparison(rp.pools(tmp_path))
    assert set(zip(table["case"], table["model"])) == {(1, "gru"), (2, "lstm")}
    gru = table[table["model"] == "gru"].iloc[0]
    assert gru["seeds_trained_both"] == 11 and gru["ratio"] == pytest.approx(0.9)
    assert gru["ratio_low"] == pytest.approx(0.9) and gru["failed_old"] == 1 and gru["failed_new"] == 0
    assert rp.verdict(table)["wins"] and rp.verdict(table)["cpu_ratio"] == pytest.approx(0.5)


@pytest.mark.parametrize("change", ["worse", "slow", "lstm fails", "no fewer failures"])
def test_each_criterion_can_stop_the_win(tmp_path, old_E, change):
    new = 1.05 * old_E if change == "worse" else 0.9 * old_E
    _pool(tmp_path / "converge_c1", "gru", old_E, 10.0, failed=() if change == "no fewer failures" else (3,))
    _pool(tmp_path / "budget_c1", "gru", new, 7.0 if change == "slow" else 5.0)
    _pool(tmp_path / "converge_c2", "lstm", old_E, 10.0)
    _pool(tmp_path / "budget_c2", "lstm", 0.95 * old_E, 7.0 if change == "slow" else 5.0,
          failed=(2,) if change == "lstm fails" else ())
    decided = rp.verdict(rp.comparison(rp.pools(tmp_path)))
    assert not decided["wins"]
    key = {"worse": "no model worse", "slow": "cpu within bound", "lstm fails": "no LSTM Case 2 failure",
           "no fewer failures": "fewer Case 1 failures"}[change]
    criteria = {k: v for k, v in decided.items() if k not in ("wins", "cpu_ratio")}
    assert [k for k, v in criteria.items() if not v] == [key]
