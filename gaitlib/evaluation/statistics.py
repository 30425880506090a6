"""Uncertainty over training seeds (docs/study.md section 12), on ``scipy.stats``.

A learned result is a set of per-seed errors E_s. Seeds are paired: seed k means the same k
for every model, loss and case, so a comparison A vs B resamples *seed indices* and recomputes
both means on the same draw. With one seed there is no interval: ``ci_low``/``ci_high`` are NaN
and ``n_seeds`` says 1, never a zero-width interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
N_RESAMPLES = 2000
BOOTSTRAP_SEED = 12345   # the bootstrap's own seed: the same E arrays give the same interval
METHOD = "percentile"    # robust for 2-10 seeds, where BCa's acceleration estimate is unstable
MIN_SEEDS = 5            # fewer seeds than this never decide a verdict: their bootstrap CI is too narrow


@dataclass(frozen=True)
class Interval:
    """A statistic with its 95 % CI (NaN bounds when it cannot be estimated) and how many seeds it rests on."""

    value: float
    ci_low: float
    ci_high: float
    n_seeds: int

    @property
    def has_ci(self) -> bool:
        return bool(np.isfinite(self.ci_low) and np.isfinite(self.ci_high))

    def text(self, percent: bool = False) -> str:
        scale, unit = (100.0, " %") if percent else (1.0, "")
        if not np.isfinite(self.value):
            return "n/a"
        head = f"{self.value * scale:.1f}{unit}" if percent else f"{self.value:.2f}"
        if not self.has_ci:
            return f"{head} (1 seed: no CI)" if self.n_seeds == 1 else f"{head} (no CI)"
        low, high = self.ci_low * scale, self.ci_high * scale
        bounds = f"[{low:.1f}, {high:.1f}]{unit}" if percent else f"[{low:.2f}, {high:.2f}]"
        return f"{head}, 95 % CI {bounds}, {self.n_seeds} seeds"


def _bootstrap(data: tuple[np.ndarray, ...], statistic, paired: bool) -> tuple[float, float]:
    if len(data[0]) < 2:
        return np.nan, np.nan
    if all(np.ptp(d) == 0 for d in data):  # no spread at all: the resampled statistic is constant
        value = float(statistic(*data))
        return value, value
    result = stats.bootstrap(data, statistic, paired=paired, vectorized=True, n_resamples=N_RESAMPLES,
                             confidence_level=CONFIDENCE, method=METHOD, random_state=BOOTSTRAP_SEED)
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def seed_mean(errors: np.ndarray | list[float]) -> Interval:
    """Mean of per-seed E with its bootstrap 95 % CI over seeds."""
    values = np.asarray(errors, dtype=float)
    if values.size == 0:
        return Interval(np.nan, np.nan, np.nan, 0)
    low, high = _bootstrap((values,), np.mean, paired=False)
    return Interval(float(values.mean()), low, high, int(values.size))


def seed_sd(errors: np.ndarray | list[float]) -> float:
    """Sample SD over seeds (ddof=1); NaN for a single seed."""
    values = np.asarray(errors, dtype=float)
    return float(values.std(ddof=1)) if values.size > 1 else np.nan


def reduction(errors_a: np.ndarray | list[float], errors_b: np.ndarray | list[float]) -> Interval:
    """r = 1 - mean(E_A) / mean(E_B), with a paired bootstrap 95 % CI over seed indices.

    ``errors_a[k]`` and ``errors_b[k]`` must come from the same seed k. A baseline (one
    deterministic run) can be passed as a single value: it is repeated for every seed.
    """
    a = np.asarray(errors_a, dtype=float)
    b = np.asarray(errors_b, dtype=float)
    if a.size == 0 or b.size == 0:
        return Interval(np.nan, np.nan, np.nan, 0)
    if b.size == 1 and a.size > 1:
        b = np.full_like(a, b.item())
    if a.size == 1 and b.size > 1:
        a = np.full_like(b, a.item())
    if a.shape != b.shape:
        raise ValueError(f"paired comparison needs one E per seed on both sides, got {a.size} and {b.size}")

    def statistic(x, y, axis=-1):
        return 1.0 - np.mean(x, axis=axis) / np.mean(y, axis=axis)

    low, high = _bootstrap((a, b), statistic, paired=True)
    return Interval(float(statistic(a, b)), low, high, int(a.size))


def mean_reduction(errors_a: np.ndarray, errors_b: np.ndarray | float) -> Interval:
    """r for the mean over several models: ``errors_a`` is (models, seeds), paired by seed column."""
    a = np.asarray(errors_a, dtype=float)
    return reduction(a.mean(axis=0), errors_b)


def probability_of_improvement(errors_a: np.ndarray | list[float], errors_b: np.ndarray | list[float]) -> float:
    """P(E_A,s < E_B,s') over all seed pairs (ties count one half), as rliable defines it."""
    a = np.asarray(errors_a, dtype=float)[:, None]
    b = np.asarray(errors_b, dtype=float)[None, :]
    if a.size == 0 or b.size == 0:
        return np.nan
    return float(np.mean((a < b) + 0.5 * (a == b)))


def verdict_in_range(interval: Interval, low: float = -np.inf, high: float = np.inf, open_low: bool = False) -> str:
    """``holds`` when the whole CI lies in [low, high] ((low, high] with ``open_low``: a claim "r > 0" is not
    shown by a CI that reaches 0), ``does not hold`` when wholly outside, ``inconclusive`` otherwise, including
    when there is no CI (one seed) or fewer than MIN_SEEDS seeds."""
    if not np.isfinite(interval.value):
        return "not run"
    if not interval.has_ci or interval.n_seeds < MIN_SEEDS:
        return "inconclusive"
    above = interval.ci_low > low if open_low else interval.ci_low >= low
    if above and interval.ci_high <= high:
        return "holds"
    below = interval.ci_high <= low if open_low else interval.ci_high < low
    if below or interval.ci_low > high:
        return "does not hold"
    return "inconclusive"


NOT_COMPARABLE = "not comparable"  # the runs compared were made differently (profile, settings, code, targets)
FAILED_SEED = "inconclusive (failed seed)"  # a verdict that changes without the failed seeds (docs/study.md 16)


def paired_verdict(on_all_seeds: str, without_failed: str) -> str:
    """The one verdict of a check made on all seeds and again without the failed ones (docs/study.md 16): the
    verdict where the two agree, else FAILED_SEED."""
    return on_all_seeds if on_all_seeds == without_failed else FAILED_SEED


def combine_verdicts(verdicts: list[str]) -> str:
    """A conjunction of checks: any ``not run`` -> not run; then any ``not comparable (...)`` (runs made
    differently) -> the first of those; then any ``inconclusive (failed seed)`` -> that; any ``does not
    hold`` -> does not hold; all ``holds`` -> holds; otherwise inconclusive."""
    if not verdicts or "not run" in verdicts:
        return "not run"
    mixed = [v for v in verdicts if v.startswith(NOT_COMPARABLE)]
    if mixed:
        return mixed[0]
    if FAILED_SEED in verdicts:  # a verdict that a failed seed decides decides nothing
        return FAILED_SEED
    if "does not hold" in verdicts:
        return "does not hold"
    return "holds" if all(v == "holds" for v in verdicts) else "inconclusive"
