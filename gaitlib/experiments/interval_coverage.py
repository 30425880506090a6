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
from gaitlib.evaluation.statistics import CONFIDENCE, fieller_interval, t_interval

SEED_COUNTS = (3, 4, 5, 10, 20)
DRAWS = 2000
N_RESAMPLES = 2000      # the bootstrap's resamples, as the study used them
RATIO = 0.8             # the true mean(E_A) / mean(E_B) of the ratio cells
NORMAL_FLOOR = 0.93     # a method is eligible when its coverage on normal seeds never falls under this
SIMULATION_SEED = 20261221
OLD = {"mean": "percentile bootstrap", "ratio": "percentile bootstrap (paired)"}
CHOSEN = {"mean": "Student's t", "ratio": "Fieller"}  # what gaitlib.evaluation.statistics uses


def _normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    return rng.normal(1.0, 0.1, shape)


def _lognormal(sigma: float) -> Callable[[np.random.Generator, tuple[int, ...]], np.ndarray]:
    def draw(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        return rng.lognormal(-sigma ** 2 / 2, sigma, shape)  # mean 1
    return draw


def _rare_slow(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Good seeds around 1 (SD 0.1), and one seed in ten that converged to about 3 x the error."""
    slow = rng.random(shape) < 0.1
    return np.where(slow, rng.normal(3.0, 0.3, shape), rng.normal(1.0, 0.1, shape))


# name: (draw, true mean)
DISTRIBUTIONS: dict[str, tuple[Callable, float]] = {
    "normal (SD 10 %)": (_normal, 1.0),
    "lognormal (sigma 0.25)": (_lognormal(0.25), 1.0),
    "lognormal (sigma 0.5)": (_lognormal(0.5), 1.0),
    "rare slow seed (10 % at 3 x)": (_rare_slow, 0.9 * 1.0 + 0.1 * 3.0),
}


def _bootstrap(data: tuple[np.ndarray, ...], statistic, method: str, paired: bool) -> tuple[np.ndarray, np.ndarray]:
    result = stats.bootstrap(data, statistic, axis=-1, vectorized=True, paired=paired, n_resamples=N_RESAMPLES,
                             confidence_level=CONFIDENCE, method=method, batch=100, rng=SIMULATION_SEED)
    return result.confidence_interval.low, result.confidence_interval.high


def _ratio(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) / np.mean(b, axis=axis)


def delta_t_interval(a: np.ndarray, b: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """The ratio of paired means +/- t x its delta-method standard error (a candidate, not the study's)."""
    n = a.shape[axis]
    ratio = _ratio(a, b, axis)
    d = a - np.expand_dims(ratio, axis) * b  # the linearised residuals
    se = d.std(axis=axis, ddof=1) / np.sqrt(n) / np.abs(np.mean(b, axis=axis))
    half = stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * se
    return ratio - half, ratio + half


def fieller_accepts(a: np.ndarray, b: np.ndarray, theta: float, axis: int = -1) -> np.ndarray:
    """Whether the paired t test of mean(a - theta b) = 0 does not reject at 5 %: theta is in Fieller's set."""
    d = a - theta * b
    n = d.shape[axis]
    t = np.abs(d.mean(axis=axis)) / (d.std(axis=axis, ddof=1) / np.sqrt(n))
    return t <= stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1)


MEAN_METHODS: dict[str, Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]] = {
    "percentile bootstrap": lambda x: _bootstrap((x,), np.mean, "percentile", False),
    "BCa bootstrap": lambda x: _bootstrap((x,), np.mean, "BCa", False),
    "Student's t": t_interval,
}
RATIO_METHODS: dict[str, Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]] = {
    "percentile bootstrap (paired)": lambda a, b: _bootstrap((a, b), _ratio, "percentile", True),
    "BCa bootstrap (paired)": lambda a, b: _bootstrap((a, b), _ratio, "BCa", True),
    "delta method, t": delta_t_interval,
    "Fieller": fieller_interval,
}


def coverage_table(draws: int = DRAWS, seed_counts: tuple[int, ...] = SEED_COUNTS,
                   methods: set[str] | None = None) -> pd.DataFrame:
    """One row per (statistic, distribution, n, method): coverage, its binomial standard error, and the median
    interval width relative to the truth. ``methods``: only these (all by default)."""
    rows = []
    for statistic, candidates in (("mean", MEAN_METHODS), ("ratio", RATIO_METHODS)):
        for dist_index, (name, (draw, true_mean)) in enumerate(DISTRIBUTIONS.items()):
            for n in seed_counts:
                rng = np.random.default_rng([SIMULATION_SEED, dist_index, n])
                samples = (draw(rng, (draws, n)),) if statistic == "mean" else (
                    RATIO * draw(rng, (draws, n)), draw(rng, (draws, n)))
                truth = true_mean if statistic == "mean" else RATIO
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
                    rows.append({"statistic": statistic, "distribution": name, "n": n, "method": method,
                                 "coverage": p, "binomial_se": float(np.sqrt(p * (1 - p) / draws)),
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


def smallest_deciding_n(table: pd.DataFrame, chosen: dict[str, str] | None = None) -> int | None:
    """The smallest n of the grid from which on both chosen intervals' coverage on normal seeds stays at or above
    NORMAL_FLOOR: ``MIN_SEEDS``."""
    chosen = chosen or CHOSEN
    normal = table[table["distribution"] == NORMAL]
    mine = pd.concat([normal[(normal["statistic"] == s) & (normal["method"] == m)] for s, m in chosen.items()])
    holds = mine.groupby("n")["coverage"].min() >= NORMAL_FLOOR
    for n in sorted(holds.index):
        if holds.loc[n:].all():
            return int(n)
    return None


def markdown(table: pd.DataFrame) -> str:
    """The coverage table as the docs show it: per statistic, one row per (distribution, method), one column per
    n, in percent, the old and the chosen method marked."""
    parts = []
    for statistic, rows in table.groupby("statistic", sort=False):
        wide = rows.pivot_table(index=["distribution", "method"], columns="n", values="coverage", sort=False)
        wide = (100 * wide).round(1)
        wide.columns = [f"n = {n}" for n in wide.columns]
        wide = wide.reset_index()
        wide["method"] = [m + (" (old)" if m == OLD[statistic] else " (chosen)" if m == CHOSEN[statistic] else "")
                          for m in wide["method"]]
        draws = int(rows["draws"].iloc[0])
        title = "the mean of E over seeds" if statistic == "mean" else (
            f"the ratio of two paired runs' means (true ratio {RATIO}; r = 1 - ratio)")
        parts.append(f"Coverage (%) of the 95 % interval of {title}, {draws} draws per cell "
                     f"(binomial SE about 0.5 points):\n\n{wide.to_markdown(index=False)}\n")
        open_sets = rows[rows["unbounded"] > 0]
        if len(open_sets):
            shares = open_sets.pivot_table(index=["distribution", "method"], columns="n", values="unbounded",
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
            f"{chosen['mean']} for the mean, {chosen['ratio']} for the ratio; the smallest n that decides "
            f"(`MIN_SEEDS`): {smallest_deciding_n(table, chosen)}.\n")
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
