"""The seed pool's statistics, from its CSVs only (``gaitlib.experiments.seed_pool``; docs/reproducibility.md); its
figures are ``seed_pool_figures``, its page ``seed_pool_page``.

- How often a 5-seed interval (the study's, and the old percentile bootstrap) holds the mean of all the pool's
  seeds: over every 5-subset of the seeds (15,504 of 20), for each model's E and each comparison's r; beside it,
  what a calibrated interval would cover from a finite pool of that size (``finite_pool_coverage``): subsets of a
  finite pool scored against that pool's own mean cover more than 95 % even for an exact interval.
- How often two disjoint 5-seed sets reach opposite verdicts on the same comparison, or one is inconclusive.
- Each model's seed SD, and how many seeds a comparison needs to decide.
- E against epochs: whether the last half of a training still lowers E beyond seed noise.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pandas as pd

from gaitlib.evaluation.statistics import MIN_SEEDS, fieller_interval, t_interval, verdicts_in_range

from .interval_coverage import bootstrap_interval, ratio_of_means

SEEDS_CSV, EPOCHS_CSV, RECORD_JSON = "seed_pool.csv", "seed_pool_epochs.csv", "seed_pool.json"  # what the pool writes
SUBSET = 5
MAX_SUBSETS = 20000        # every k-subset up to this many, else this many drawn
OLD_SUBSETS = 5000         # the old bootstrap's coverage over this many of them
DISJOINT_PAIRS = 5000
RNG_SEED = 5
REFERENCE_POOLS = 400      # normal pools drawn for each finite-pool reference
REFERENCE_SUBSETS = 2000   # subsets of each of them
DECIDE_SUBSETS = 4000      # n-subsets, drawn at random, behind each step of seeds_to_decide
# The comparisons among the pool's models, (A, B, what uses it): r = 1 - E_A / E_B
COMPARISONS = [("lstm", "dnn", "claim 1"), ("gru", "dnn", "claim 1"), ("bigru", "dnn", "claims 2-3 (as a learned "
               "model)"), ("bigru", "lstm", "claim 2 (best model)"), ("bigru", "gru", "claim 2 (best model)")]
CLAIM1_SIZE = (0.25, 0.55)
LABELS = {"dnn": "DNN", "lstm": "LSTM", "gru": "GRU", "bigru": "BiGRU"}


def subsets(n: int, k: int = SUBSET, limit: int = MAX_SUBSETS, seed: int = RNG_SEED) -> np.ndarray:
    """(subsets, k) indices into n seeds: all k-subsets where there are at most ``limit``, else ``limit`` of them
    drawn uniformly at random (a fixed stream per n and k), never the first ones in order."""
    from math import comb

    if comb(n, k) <= limit:
        return np.array(list(combinations(range(n), k)))
    rng = np.random.default_rng([seed, n, k])
    return np.sort(np.argsort(rng.random((limit, n)), axis=1)[:, :k], axis=1)


def _some(picks: np.ndarray, count: int = OLD_SUBSETS) -> np.ndarray:
    """At most ``count`` of ``picks``, drawn: the old bootstrap's 2,000 resamples per subset cost seconds."""
    if len(picks) <= count:
        return picks
    return picks[np.sort(np.random.default_rng(RNG_SEED).choice(len(picks), count, replace=False))]


def _old_mean(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return bootstrap_interval((values,), np.mean, rng=RNG_SEED)


def _old_ratio(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return bootstrap_interval((a, b), ratio_of_means, paired=True, rng=RNG_SEED)


def r_intervals(a: np.ndarray, b: np.ndarray, old: bool = True) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The r = 1 - ratio intervals of paired (subsets, k) arrays: {'new': Fieller, 'old': percentile bootstrap}."""
    found = {}
    for name, method in (("new", fieller_interval), ("old", _old_ratio))[:2 if old else 1]:
        with np.errstate(all="ignore"):
            low, high = method(a, b)
        found[name] = (1 - np.asarray(high, float), 1 - np.asarray(low, float))
    return found


def verdicts(low: np.ndarray, high: np.ndarray, bounds: tuple[float, float], n: int) -> np.ndarray:
    """The study's verdict (``statistics.verdicts_in_range``) of each interval of r against ``bounds``: a claim
    "r > 0" (bounds (0, inf)) is open at 0, as the study judges it."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return verdicts_in_range(np.zeros_like(low), low, high, n, *bounds, open_low=bounds == (0.0, np.inf))


def _pool(seeds: pd.DataFrame) -> dict[str, pd.Series]:
    return {m: g.set_index("seed")["E"].sort_index() for m, g in seeds.groupby("model", sort=False)}


def trained(seeds: pd.DataFrame) -> pd.DataFrame:
    """The seeds that did not fail (docs/study.md 16), as the verdicts use them."""
    return seeds[~seeds["failed"].astype(bool)]


def finite_pool_coverage(pool_size: int, k: int = SUBSET, correlation: float | None = None,
                         cv: tuple[float, float] = (0.15, 0.15), pools: int = REFERENCE_POOLS,
                         seed: int = RNG_SEED) -> float:
    """What an exact interval covers when k-subsets of a finite pool of ``pool_size`` seeds are scored against that
    pool's own mean: the reference for the pool's coverage, by simulation.

    Without ``correlation``: Student's t of the mean over normal pools (exact for normal seeds drawn from an
    endless supply). With it: Fieller's interval of the ratio over bivariate normal pools, the two runs with
    coefficients of variation ``cv`` and that correlation between their paired seeds (as the pool's own)."""
    pairing = 0 if correlation is None else 1 + int(round(1000 * (1 + correlation)))  # a stream per cell
    rng = np.random.default_rng([seed, pool_size, k, pairing])
    picks = subsets(pool_size, k, limit=REFERENCE_SUBSETS, seed=seed)
    z = rng.standard_normal((pools, pool_size))
    if correlation is None:
        values = 1.0 + 0.1 * z
        low, high = t_interval(values[:, picks])
        truth = values.mean(axis=1)[:, None]
        return float(np.mean((low <= truth) & (truth <= high)))
    rho = float(np.clip(correlation, -0.999, 0.999))
    a = 1.0 + cv[0] * z
    b = 1.0 + cv[1] * (rho * z + np.sqrt(1 - rho ** 2) * rng.standard_normal((pools, pool_size)))
    with np.errstate(all="ignore"):
        low, high = fieller_interval(a[:, picks], b[:, picks])
    truth = (a.mean(axis=1) / b.mean(axis=1))[:, None]
    return float(np.mean((low <= truth) & (truth <= high)))


def model_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per model, on all its seeds and on those that trained: seeds, failed seeds, mean E, seed SD, and the
    coverage of the 5-seed intervals of the mean."""
    return pd.concat([_model_rows(seeds, "all"), _model_rows(trained(seeds), "trained")], ignore_index=True)


def _model_rows(seeds: pd.DataFrame, which: str) -> pd.DataFrame:
    rows = []
    for model, E in _pool(seeds).items():
        values = E.to_numpy()
        picks = values[subsets(len(values))]
        truth = values.mean()
        coverage = {}
        for name, method in (("new", t_interval), ("old", _old_mean)):
            low, high = method(picks if name == "new" else _some(picks))
            coverage[name] = float(np.mean((low <= truth) & (truth <= high)))
            coverage[f"{name}_width"] = float(np.median(np.asarray(high) - np.asarray(low)))
        mine = seeds[seeds["model"] == model]
        rows.append({"model": model, "of seeds": which, "seeds": len(values),
                     "failed": int(mine["failed"].astype(bool).sum()),
                     "E": truth, "sd": values.std(ddof=1), "cv": values.std(ddof=1) / truth,
                     "subsets": len(picks), "coverage_t": coverage["new"],
                     "coverage_exact_interval": finite_pool_coverage(len(values)),
                     "coverage_bootstrap": coverage["old"],
                     "width_t": coverage["new_width"], "width_bootstrap": coverage["old_width"]})
    return pd.DataFrame(rows)


def _common(pool: dict[str, pd.Series], a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
    seeds = pool[a].index.intersection(pool[b].index)
    return pool[a].loc[seeds].to_numpy(), pool[b].loc[seeds].to_numpy()


def _disjoint_pairs(n: int, k: int = SUBSET, count: int = DISJOINT_PAIRS) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(RNG_SEED)
    draws = np.array([rng.permutation(n)[: 2 * k] for _ in range(count)])
    return np.sort(draws[:, :k], axis=1), np.sort(draws[:, k:], axis=1)


def comparison_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per comparison and check, on the seeds that trained (as the study's verdicts are made): r on all of them, the
    coverage of 5-seed intervals of it, how often two disjoint 5-seed sets disagree, and the fewest seeds that
    decide it in 90 % of subsets (new method)."""
    pool = _pool(trained(seeds))
    rows = []
    for a, b, used in COMPARISONS:
        if a not in pool or b not in pool:
            continue
        x, y = _common(pool, a, b)
        truth = 1 - x.mean() / y.mean()
        exact = finite_pool_coverage(len(x), correlation=float(np.corrcoef(x, y)[0, 1]),
                                     cv=(x.std(ddof=1) / x.mean(), y.std(ddof=1) / y.mean()))
        checks = [("direction r > 0", (0.0, np.inf))] + ([("size r in [25 %, 55 %]", CLAIM1_SIZE)]
                                                         if used == "claim 1" else [])
        picks = subsets(len(x))
        covering = {"new": r_intervals(x[picks], y[picks], old=False)["new"],
                    "old": r_intervals(x[_some(picks)], y[_some(picks)])["old"]}
        first, second = _disjoint_pairs(len(x)) if len(x) >= 2 * SUBSET else (None, None)
        if first is not None:
            intervals_first, intervals_second = r_intervals(x[first], y[first]), r_intervals(x[second], y[second])
        for check, bounds in checks:
            full = r_intervals(x[None, :], y[None, :], old=False)["new"]
            row = {"a": a, "b": b, "used_by": used, "check": check, "seeds": len(x), "r": truth,
                   "correlation": float(np.corrcoef(x, y)[0, 1]), "coverage_exact_interval": exact,
                   "full_verdict": str(verdicts(*full, bounds, len(x))[0])}
            for name, (low, high) in covering.items():
                row[f"coverage_{name}"] = float(np.mean((low <= truth) & (truth <= high)))
                row[f"decided_{name}"] = float(np.mean(verdicts(low, high, bounds, SUBSET) != "inconclusive"))
            if first is not None:
                for name in ("new", "old"):
                    v1 = verdicts(*intervals_first[name], bounds, SUBSET)
                    v2 = verdicts(*intervals_second[name], bounds, SUBSET)
                    opposite = ((v1 == "holds") & (v2 == "does not hold")) | ((v1 == "does not hold") & (v2 == "holds"))
                    row[f"opposite_{name}"] = float(np.mean(opposite))
                    row[f"one_inconclusive_{name}"] = float(np.mean((v1 == "inconclusive") != (v2 == "inconclusive")))
            row["seeds_to_decide"] = seeds_to_decide(x, y, bounds)
            rows.append(row)
    return pd.DataFrame(rows)


def seeds_to_decide(x: np.ndarray, y: np.ndarray, bounds: tuple[float, float], share: float = 0.9) -> int | None:
    """The fewest seeds n (from MIN_SEEDS) at which at least ``share`` of n-seed subsets decide the check."""
    for n in range(MIN_SEEDS, len(x) + 1):
        picks = subsets(len(x), n, limit=DECIDE_SUBSETS)
        if np.mean(verdicts(*r_intervals(x[picks], y[picks], old=False)["new"], bounds, n) != "inconclusive") >= share:
            return n
    return None


def epoch_answer(seeds: pd.DataFrame, curves: pd.DataFrame) -> dict:
    """Whether the second half of each training lowered E: per seed that trained, E at the watched epoch nearest half
    its epochs against its final (kept) E; the paired mean change with its t interval, beside the seed SD."""
    seeds = trained(seeds)
    changes, sds = [], {}
    for model, mine in seeds.groupby("model", sort=False):
        sds[model] = float(mine["E"].std(ddof=1))
        for row in mine.itertuples():
            curve = curves[(curves["model"] == model) & (curves["seed"] == row.seed)]
            if curve.empty or not np.isfinite(row.epochs):
                continue
            half = curve.iloc[int(np.argmin(np.abs(curve["epoch"].to_numpy() - row.epochs / 2)))]
            changes.append({"model": model, "seed": row.seed, "half_epoch": int(half.epoch), "E_half": half.E,
                            "E_final": row.E, "change": row.E - half.E})
    frame = pd.DataFrame(changes)
    summary = {}
    for model, mine in frame.groupby("model", sort=False) if len(frame) else []:
        low, high = t_interval(mine["change"].to_numpy())
        summary[model] = {"mean_change": float(mine["change"].mean()), "ci": [float(low), float(high)],
                          "seed_sd": sds[model], "seeds": len(mine),
                          "median_epochs": float(seeds.loc[seeds["model"] == model, "epochs"].median())}
    return summary


