"""The study's 95 % intervals cover 95 % on normal seeds, measured by drawing them (docs/reproducibility.md)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gaitlib.evaluation import statistics as st
from gaitlib.experiments import interval_coverage as ic

DRAWS = 2000
TOLERANCE = 3 * np.sqrt(0.95 * 0.05 / DRAWS)  # three binomial SEs: 1.5 points at 2,000 draws
COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "interval_coverage.csv"


@pytest.fixture(scope="module")
def chosen_coverage() -> pd.DataFrame:
    return ic.coverage_table(DRAWS, seed_counts=(3, 5, 10), methods=set(ic.CHOSEN.values()))


@pytest.mark.parametrize("n", [3, 5, 10])
@pytest.mark.parametrize("statistic", ["mean", "ratio"])
def test_the_chosen_interval_covers_95_percent_of_normal_seeds(chosen_coverage, statistic, n):
    row = chosen_coverage[(chosen_coverage["statistic"] == statistic) & (chosen_coverage["n"] == n)
                          & (chosen_coverage["distribution"] == ic.NORMAL)]
    assert len(row) == 1
    assert abs(row["coverage"].item() - 0.95) <= TOLERANCE, row.to_string()


def test_the_old_bootstrap_covers_far_less_at_five_seeds():
    table = ic.coverage_table(DRAWS, seed_counts=(5,), methods={ic.OLD["mean"]})
    normal = table[(table["distribution"] == ic.NORMAL) & (table["statistic"] == "mean")]
    assert normal["coverage"].item() < 0.95 - TOLERANCE  # measured 83.8 %: why the method changed


def test_min_seeds_is_the_smallest_n_at_which_the_chosen_intervals_hold(chosen_coverage):
    full = ic.coverage_table(DRAWS, methods=set(ic.CHOSEN.values()))
    assert ic.smallest_deciding_n(full) == st.MIN_SEEDS == 3


def test_the_committed_table_chooses_the_studys_methods():
    table = pd.read_csv(COMMITTED)
    assert set(table["n"]) == set(ic.SEED_COUNTS) and table["draws"].min() >= 2000
    assert set(table["distribution"]) == set(ic.DISTRIBUTIONS)
    assert ic.choose_methods(table) == ic.CHOSEN
    assert ic.smallest_deciding_n(table) == st.MIN_SEEDS


def test_the_study_computes_the_chosen_intervals():
    """statistics.seed_mean and reduction are the methods the simulation measured, not a second version."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(0.8, 0.08, 5), rng.normal(1.0, 0.1, 5)
    assert (st.seed_mean(a).ci_low, st.seed_mean(a).ci_high) == pytest.approx(tuple(map(float, st.t_interval(a))))
    low, high = ic.RATIO_METHODS[ic.CHOSEN["ratio"]](a, b)
    r = st.reduction(a, b)
    assert (r.ci_low, r.ci_high) == pytest.approx((1 - float(high), 1 - float(low)))
