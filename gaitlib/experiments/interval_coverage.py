"""How often each candidate 95 % interval over seeds covers the truth, by simulation (docs/reproducibility.md).

The study's intervals (``gaitlib.evaluation.statistics``) were chosen here: for the mean of per-seed E,
Student's t against the percentile bootstrap (the method used before) and BCa; for the ratio of paired means
(r = 1 - ratio), Fieller's interval against the paired percentile bootstrap, BCa and a t interval through
the delta method. Each cell draws ``draws`` sets of n seeds from a known distribution and counts the sets whose
interval contains the true mean (or the true ratio 0.8 of two paired runs' means). The distributions stand for
real seeds: normal; lognormal (skewed, with a long upper tail); and good seeds mixed with a rare slow one (10 %
of seeds converge to 3 x the error). The coverage's own binomial error is sqrt(p (1 - p) / draws): 0.5 points
at 2,000 draws.

    python -m gaitlib.experiments.interval_coverage              # the table, and the chosen methods
    python -m gaitlib.experiments.interval_coverage --write-docs  # also docs/interval_coverage.csv and the page
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from gaitlib.common.doc_blocks import write_between
from gaitlib.evaluation.statistics import CONFIDENCE, fieller_interval, t_interval, t_quantile

SEED_COUNTS = (2, 3, 4, 5, 10, 20)
DRAWS = 2000
N_RESAMPLES = 2000      # the bootstrap's resamples, as the study used them
RATIO = 0.8             # the true mean(E_A) / mean(E_B) of the ratio cells
NORMAL_FLOOR = 0.93     # a method is eligible when its coverage on normal seeds never falls under this
SIMULATION_SEED = 20261221
OLD = {"mean": "percentile bootstrap", "ratio": "percentile bootstrap (paired)"}
CHOSEN = {"mean": "Student's t", "ratio": "Fieller"}  # what gaitlib.evaluation.statistics uses


# Each distribution is made from two standard normal arrays (z, w) of one shape: a ratio cell draws a's and b's
# (z, w) with correlation rho between the two runs (a Gaussian copula), as seeds are paired: seed k gives both
# models the same initialisation stream and batch order.
def _normal(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    return 1.0 + 0.1 * z


def _lognormal(sigma: float) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    def draw(z: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.exp(-sigma ** 2 / 2 + sigma * z)  # mean 1
    return draw


SLOW_SHARE = 0.1


def _rare_slow(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Good seeds around 1 (SD 0.1), and one seed in ten (z in its lowest tenth) converged to about 3 x the error."""
    slow = z < stats.norm.ppf(SLOW_SHARE)
    return np.where(slow, 3.0 + 0.3 * w, 1.0 + 0.1 * w)


# name: (draw from (z, w), true mean)
DISTRIBUTIONS: dict[str, tuple[Callable, float]] = {
    "normal (SD 10 %)": (_normal, 1.0),
    "lognormal (sigma 0.25)": (_lognormal(0.25), 1.0),
    "lognormal (sigma 0.5)": (_lognormal(0.5), 1.0),
    "rare slow seed (10 % at 3 x)": (_rare_slow, (1 - SLOW_SHARE) * 1.0 + SLOW_SHARE * 3.0),
}
# What MIN_SEEDS must also hold on: skewed seeds at least as spread as the seed pool's (its models' trained seeds
# have log-SDs of 0.12-0.17; tests/test_interval_coverage.py checks the pool against SKEWED_SIGMAS).
SKEWED_SIGMAS = (0.25,)
SKEWED = tuple(f"lognormal (sigma {sigma:g})" for sigma in SKEWED_SIGMAS)
CORRELATIONS = (0.0, 0.5, 0.9)  # between the paired runs' seeds, in the ratio cells


def standard_pairs(rng: np.random.Generator, shape: tuple[int, ...], rho: float) -> tuple[np.ndarray, ...]:
    """(z_a, w_a, z_b, w_b): standard normals, z_b correlated with z_a and w_b with w_a by ``rho``."""
    z_a, w_a, z_own, w_own = (rng.standard_normal(shape) for _ in range(4))
    other = np.sqrt(1.0 - rho ** 2)
    return z_a, w_a, rho * z_a + other * z_own, rho * w_a + other * w_own


def bootstrap_interval(data: tuple[np.ndarray, ...], statistic, method: str = "percentile", paired: bool = False,
                       rng: int = SIMULATION_SEED) -> tuple[np.ndarray, np.ndarray]:
    """A 95 % bootstrap interval along the last axis with the study's old settings (2,000 resamples): the old
    percentile bootstrap is this with ``method='percentile'``, wherever it is measured."""
    result = stats.bootstrap(data, statistic, axis=-1, vectorized=True, paired=paired, n_resamples=N_RESAMPLES,
                             confidence_level=CONFIDENCE, method=method, batch=100, rng=rng)
    return result.confidence_interval.low, result.confidence_interval.high


def ratio_of_means(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) / np.mean(b, axis=axis)


def delta_t_interval(a: np.ndarray, b: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """The ratio of paired means +/- t x its delta-method standard error (a candidate, not the study's)."""
    n = a.shape[axis]
    ratio = ratio_of_means(a, b, axis)
    d = a - np.expand_dims(ratio, axis) * b  # the linearised residuals
    se = d.std(axis=axis, ddof=1) / np.sqrt(n) / np.abs(np.mean(b, axis=axis))
    half = t_quantile(n) * se
    return ratio - half, ratio + half


def fieller_accepts(a: np.ndarray, b: np.ndarray, theta: float, axis: int = -1) -> np.ndarray:
    """Whether the paired t test of mean(a - theta b) = 0 does not reject at 5 %: theta is in Fieller's set."""
    d = a - theta * b
    n = d.shape[axis]
    t = np.abs(d.mean(axis=axis)) / (d.std(axis=axis, ddof=1) / np.sqrt(n))
    return t <= t_quantile(n)


MEAN_METHODS: dict[str, Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]] = {
    "percentile bootstrap": lambda x: bootstrap_interval((x,), np.mean, "percentile"),
    "BCa bootstrap": lambda x: bootstrap_interval((x,), np.mean, "BCa"),
    "Student's t": t_interval,
}
RATIO_METHODS: dict[str, Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]] = {
    "percentile bootstrap (paired)": lambda a, b: bootstrap_interval((a, b), ratio_of_means, "percentile", True),
    "BCa bootstrap (paired)": lambda a, b: bootstrap_interval((a, b), ratio_of_means, "BCa", True),
    "delta method, t": delta_t_interval,
    "Fieller": fieller_interval,
}


def _cells(seed_counts: tuple[int, ...], correlations: tuple[float, ...]):
    """(statistic, distribution index, name, n, correlation) of every cell: the mean has no pairing (NaN)."""
    for statistic in ("mean", "ratio"):
        for index, name in enumerate(DISTRIBUTIONS):
            for n in seed_counts:
                for rho in (np.nan,) if statistic == "mean" else correlations:
                    yield statistic, index, name, n, rho


def coverage_table(draws: int = DRAWS, seed_counts: tuple[int, ...] = SEED_COUNTS,
                   methods: set[str] | None = None, correlations: tuple[float, ...] = CORRELATIONS) -> pd.DataFrame:
    """One row per (statistic, distribution, n, correlation, method): coverage, its binomial standard error, and
    the median interval width relative to the truth. ``methods``: only these (all by default)."""
    rows = []
    for statistic, index, name, n, rho in _cells(seed_counts, correlations):
        draw, true_mean = DISTRIBUTIONS[name]
        key = [SIMULATION_SEED, index, n] + ([] if statistic == "mean" else [int(round(100 * rho))])
        rng = np.random.default_rng(key)
        if statistic == "mean":
            samples, truth = (draw(rng.standard_normal((draws, n)), rng.standard_normal((draws, n))),), true_mean
        else:
            z_a, w_a, z_b, w_b = standard_pairs(rng, (draws, n), rho)
            samples, truth = (RATIO * draw(z_a, w_a), draw(z_b, w_b)), RATIO
        candidates = MEAN_METHODS if statistic == "mean" else RATIO_METHODS
        for method, interval in candidates.items():
            if methods is not None and method not in methods:
                continue
            with np.errstate(all="ignore"):
                low, high = (np.asarray(v, dtype=float) for v in interval(*samples))
                unbounded = ~(np.isfinite(low) & np.isfinite(high))
                covered = (low <= truth) & (truth <= high)
                if method == "Fieller":  # an unbounded Fieller set still holds what its t test accepts
                    covered |= unbounded & fieller_accepts(*samples, truth)
            p = float(covered.mean())
            rows.append({"statistic": statistic, "distribution": name, "n": n, "correlation": rho,
                         "method": method, "coverage": p, "binomial_se": float(np.sqrt(p * (1 - p) / draws)),
                         "unbounded": float(unbounded.mean()),
                         "median_width": float(np.nanmedian(np.where(unbounded, np.nan, high - low)) / truth),
                         "draws": draws})
    return pd.DataFrame(rows)


NORMAL = next(iter(DISTRIBUTIONS))


def choose_methods(table: pd.DataFrame) -> dict[str, str]:
    """Per statistic, among the methods that never fall under NORMAL_FLOOR on normal seeds, those closest to 95 %
    there (their largest miss over n, within two binomial SEs of the best: closer is noise), and of those the one
    that falls least on the other distributions (its lowest coverage there)."""
    chosen = {}
    for statistic, rows in table.groupby("statistic"):
        normal = rows[rows["distribution"] == NORMAL].groupby("method")
        worst = normal["coverage"].agg(lambda c: np.max(np.abs(c - CONFIDENCE)))
        eligible = worst[normal["coverage"].min() >= NORMAL_FLOOR]
        if not len(eligible):
            chosen[statistic] = ""
            continue
        noise = 2 * float(rows["binomial_se"].max())
        close = eligible[eligible <= eligible.min() + noise].index
        others = rows[(rows["distribution"] != NORMAL) & rows["method"].isin(close)]
        chosen[statistic] = str(others.groupby("method")["coverage"].min().idxmax()) if len(others) else close[0]
    return chosen


def smallest_deciding_n(table: pd.DataFrame, chosen: dict[str, str] | None = None,
                        skewed: tuple[str, ...] = SKEWED) -> int | None:
    """``MIN_SEEDS``: the smallest n of the grid from which on both chosen intervals cover at least NORMAL_FLOOR
    on normal seeds and on the ``skewed`` ones, at every correlation of the paired runs; None if no n of the grid
    does. The rare slow seed is left out: the study judges on the seeds that trained, and its failed-seed rule
    (docs/study.md 16) is what removes such a seed."""
    chosen = chosen or CHOSEN
    judged = table[table["distribution"].isin((NORMAL, *skewed))]
    mine = pd.concat([judged[(judged["statistic"] == s) & (judged["method"] == m)] for s, m in chosen.items()])
    holds = mine.groupby("n")["coverage"].min() >= NORMAL_FLOOR
    for n in sorted(holds.index):
        if holds.loc[n:].all():
            return int(n)
    return None


def markdown(table: pd.DataFrame) -> str:
    """The coverage table as the docs show it: per statistic, one row per (distribution, method), for a ratio also
    per correlation of the paired runs, one column per n, in percent, the old and the chosen method marked."""
    parts = []
    for statistic, rows in table.groupby("statistic", sort=False):
        index = ["distribution", "method"] if statistic == "mean" else ["distribution", "correlation", "method"]
        wide = rows.pivot_table(index=index, columns="n", values="coverage", sort=False)
        wide = (100 * wide).round(1)
        wide.columns = [f"n = {n}" for n in wide.columns]
        wide = wide.reset_index()
        wide["method"] = [m + (" (old)" if m == OLD[statistic] else " (chosen)" if m == CHOSEN[statistic] else "")
                          for m in wide["method"]]
        draws = int(rows["draws"].iloc[0])
        title = "the mean of E over seeds" if statistic == "mean" else (
            f"the ratio of two paired runs' means (true ratio {RATIO}; r = 1 - ratio; `correlation`: between the "
            "two runs' seeds)")
        parts.append(f"Coverage (%) of the 95 % interval of {title}, {draws} draws per cell "
                     f"(binomial SE about 0.5 points):\n\n{wide.to_markdown(index=False)}\n")
        open_sets = rows[rows["unbounded"] > 0]
        if len(open_sets):
            shares = open_sets.pivot_table(index=index, columns="n", values="unbounded",
                                           sort=False)
            shares = (100 * shares.fillna(0.0)).round(1)
            shares.columns = [f"n = {n}" for n in shares.columns]
            parts.append("Share (%) of draws whose interval is unbounded (a mean not clearly away from 0 in the "
                         "denominator: no CI, so the verdict is inconclusive; such a set still counts as covering "
                         f"where it holds the truth):\n\n{shares.reset_index().to_markdown(index=False)}\n")
    return "\n".join(parts)


DOCS = Path(__file__).resolve().parents[2] / "docs"
BEGIN, END = "<!-- coverage:begin -->", "<!-- coverage:end -->"


def write_docs(table: pd.DataFrame, docs: Path = DOCS) -> None:
    """docs/interval_coverage.csv, and the table between the coverage markers of docs/reproducibility.md."""
    table.to_csv(docs / "interval_coverage.csv", index=False, float_format="%.4f")
    chosen = choose_methods(table)
    body = (f"\n_Written by `python -m gaitlib.experiments.interval_coverage --write-docs`._\n\n{markdown(table)}\n"
            f"Chosen (closest to 95 % on normal seeds, never under {100 * NORMAL_FLOOR:.0f} % there): "
            f"{chosen['mean']} for the mean, {chosen['ratio']} for the ratio. `MIN_SEEDS`, the fewest seeds a verdict "
            f"rests on: {smallest_deciding_n(table, chosen)}, the smallest n from which both chosen intervals cover "
            f"at least {100 * NORMAL_FLOOR:.0f} % on normal seeds and on {', '.join(SKEWED)} (more spread than "
            "the seed pool's), at every correlation of the paired runs (the rare slow seed is what the failed-seed "
            "rule removes); with lognormal (sigma 0.5) too it would be "
            f"{smallest_deciding_n(table, chosen, (*SKEWED, 'lognormal (sigma 0.5)'))}.\n")
    write_between(docs / "reproducibility.md", BEGIN, END, body)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=DRAWS)
    parser.add_argument("--write-docs", action="store_true", help="write docs/interval_coverage.csv and the page")
    args = parser.parse_args(argv)
    table = coverage_table(args.draws)
    print(markdown(table))
    chosen = choose_methods(table)
    print(f"chosen: {chosen}; smallest n that decides: {smallest_deciding_n(table, chosen)}")
    if chosen != CHOSEN:
        print(f"warning: the study uses {CHOSEN}, the simulation chose {chosen}")
    if args.write_docs:
        write_docs(table)


if __name__ == "__main__":
    main()
