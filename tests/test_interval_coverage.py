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
    rows = chosen_coverage[(chosen_coverage["statistic"] == statistic) & (chosen_coverage["n"] == n)
                           & (chosen_coverage["distribution"] == ic.NORMAL)]
    assert len(rows) == (1 if statistic == "mean" else len(ic.CORRELATIONS))  # a ratio: each pairing
    assert (abs(rows["coverage"] - 0.95) <= TOLERANCE).all(), rows.to_string()


def test_the_ratio_cells_pair_the_seeds_as_asked():
    """Fieller's covariance term is exercised: the two runs' draws have the correlation of their cell."""
    rng = np.random.default_rng(3)
    found = {}
    for rho in ic.CORRELATIONS:
        z_a, w_a, z_b, w_b = ic.standard_pairs(rng, (20000,), rho)
        assert np.corrcoef(z_a, z_b)[0, 1] == pytest.approx(rho, abs=0.02)
        assert np.corrcoef(w_a, w_b)[0, 1] == pytest.approx(rho, abs=0.02)
        for name, (draw, _) in ic.DISTRIBUTIONS.items():
            found[name, rho] = np.corrcoef(draw(z_a, w_a), draw(z_b, w_b))[0, 1]
    for name in ic.DISTRIBUTIONS:  # every distribution's draws follow the pairing, more with a higher rho
        assert abs(found[name, 0.0]) < 0.03 < found[name, 0.5] < found[name, 0.9], (name, found)


def test_the_old_bootstrap_covers_far_less_at_five_seeds():
    table = ic.coverage_table(DRAWS, seed_counts=(5,), methods={ic.OLD["mean"]})
    normal = table[(table["distribution"] == ic.NORMAL) & (table["statistic"] == "mean")]
    assert normal["coverage"].item() < 0.95 - TOLERANCE  # measured 83.8 %: why the method changed


def test_min_seeds_is_the_smallest_n_from_which_coverage_holds_on_skewed_seeds_too():
    """MIN_SEEDS is what the argument gives on a grid from the fewest seeds with an interval (2); the argument
    can give another n: with a more skewed distribution among those it must hold on, it is larger."""
    full = ic.coverage_table(DRAWS, methods=set(ic.CHOSEN.values()))
    assert min(ic.SEED_COUNTS) == 2
    assert ic.smallest_deciding_n(full) == st.MIN_SEEDS
    judged = full[full["distribution"].isin((ic.NORMAL, *ic.SKEWED)) & (full["n"] >= st.MIN_SEEDS)]
    assert judged["coverage"].min() >= ic.NORMAL_FLOOR
    wider = ic.smallest_deciding_n(full, skewed=(*ic.SKEWED, "lognormal (sigma 0.5)"))
    assert wider is None or wider > st.MIN_SEEDS


def test_the_skewed_distributions_are_as_spread_as_the_pools_seeds():
    """The skew MIN_SEEDS is judged on is at least the seed pool's: each model's trained seeds' log-SD."""
    seeds = pd.read_csv(COMMITTED.parent / "seed_pool.csv")
    kept = seeds[~seeds["failed"].astype(bool)]
    widest = kept.groupby("model")["E"].agg(lambda e: np.log(e).std(ddof=1)).max()
    assert 0 < widest <= max(ic.SKEWED_SIGMAS), widest


def test_the_committed_table_chooses_the_studys_methods():
    table = pd.read_csv(COMMITTED)
    assert set(table["n"]) == set(ic.SEED_COUNTS) and table["draws"].min() >= 2000
    assert set(table["distribution"]) == set(ic.DISTRIBUTIONS)
    assert ic.choose_methods(table) == ic.CHOSEN
    assert ic.smallest_deciding_n(table) == st.MIN_SEEDS


def test_the_t_interval_is_scipys():
    """statistics.t_interval against scipy's own t interval of a mean: an independent computation."""
    from scipy import stats

    rng = np.random.default_rng(0)
    for n in (2, 3, 5, 20):
        values = rng.normal(0.8, 0.08, n)
        expected = stats.t.interval(0.95, n - 1, loc=values.mean(), scale=stats.sem(values))
        assert tuple(map(float, st.t_interval(values))) == pytest.approx(expected, rel=1e-12)
        found = st.seed_mean(values)
        assert (found.ci_low, found.ci_high) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_fiellers_bounds_are_where_the_paired_t_test_turns(rho):
    """Fieller's interval inverts the paired t test: just inside each bound the test accepts, just outside it
    rejects (checked through interval_coverage.fieller_accepts, written apart from it)."""
    rng = np.random.default_rng(int(10 * rho))
    z_a, w_a, z_b, w_b = ic.standard_pairs(rng, (6,), rho)
    a, b = 0.8 * (1 + 0.1 * z_a), 1 + 0.1 * z_b
    low, high = (float(v) for v in st.fieller_interval(a, b))
    assert low < a.mean() / b.mean() < high
    eps = 1e-6 * (high - low)
    assert ic.fieller_accepts(a, b, low + eps) and ic.fieller_accepts(a, b, high - eps)
    assert not ic.fieller_accepts(a, b, low - eps) and not ic.fieller_accepts(a, b, high + eps)
    r = st.reduction(a, b)
    assert (r.ci_low, r.ci_high) == pytest.approx((1 - high, 1 - low))
