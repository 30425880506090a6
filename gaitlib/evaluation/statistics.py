"""Uncertainty over training seeds (docs/study.md section 12): intervals whose coverage was measured.

A learned result is a set of per-seed errors E_s. Its mean gets Student's t interval; a comparison
A vs B, r = 1 - mean(E_A) / mean(E_B), gets Fieller's interval for the ratio of paired means: the
ratios theta for which a t test on the paired differences E_A,s - theta E_B,s does not reject zero.
Both are exact for normal seeds at any seed count, and their coverage at the study's seed counts
(normal, skewed, and good seeds mixed with a rare slow one) is measured by
``gaitlib.experiments.interval_coverage`` (docs/reproducibility.md). The percentile bootstrap used
before covered 84 % at 5 seeds (measured). Seeds are paired: seed k means the same k for every model,
loss and case, so a comparison uses the seed indices both runs have. With one seed there is no
interval: ``ci_low``/``ci_high`` are NaN and ``n_seeds`` says 1, never a zero-width interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
MEAN_METHOD = "Student's t"
RATIO_METHOD = "Fieller's interval on the paired seeds"
METHOD_TEXT = f"{MEAN_METHOD} for a mean, {RATIO_METHOD} for r"
# The fewest seeds a verdict may rest on: the smallest n of the coverage grid from which both intervals' measured
# coverage is at least 93 % on normal seeds and on skewed seeds more spread than the seed pool's, at every pairing
# (``interval_coverage.smallest_deciding_n``; tests/test_interval_coverage.py checks it). Two seeds: a t interval
# on 2 is exact, if wide (its quantile is 12.7), so it rarely decides; it is never wrong more often.
MIN_SEEDS = 2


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


def t_quantile(n: np.ndarray | int) -> np.ndarray:
    """The two-sided 95 % quantile of Student's t for ``n`` seeds (n - 1 degrees of freedom): every t interval and
    test of the study and its experiments uses this one."""
    return stats.t.ppf(0.5 + CONFIDENCE / 2, np.asarray(n) - 1)


def t_interval(values: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Student's t 95 % interval of the mean along ``axis`` (vectorised: one interval per row of a batch)."""
    values = np.asarray(values, dtype=float)
    n = values.shape[axis]
    if n < 2:
        shape = np.delete(values.shape, axis % values.ndim) if values.ndim > 1 else ()
        return np.full(shape, np.nan), np.full(shape, np.nan)
    mean = values.mean(axis=axis)
    half = t_quantile(n) * values.std(axis=axis, ddof=1) / np.sqrt(n)
    return mean - half, mean + half


def fieller_interval(a: np.ndarray, b: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Fieller's 95 % interval of theta = mean(a) / mean(b) for paired samples along ``axis`` (vectorised).

    The interval is {theta: (mean(a) - theta mean(b))^2 <= q^2 var(a - theta b) / n}, q the t quantile with n - 1
    degrees of freedom: exact for bivariate normal pairs. A constant ``b`` (a baseline) gives the t interval of
    mean(a) scaled by 1 / b. Where mean(b) is not clearly away from 0 the set is unbounded: NaN bounds."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n = a.shape[axis]
    mean_a, mean_b = a.mean(axis=axis), b.mean(axis=axis)
    if n < 2:
        return np.full(np.shape(mean_a), np.nan), np.full(np.shape(mean_a), np.nan)
    da, db = a - np.expand_dims(mean_a, axis), b - np.expand_dims(mean_b, axis)
    s_aa, s_bb = (da * da).sum(axis=axis) / (n - 1), (db * db).sum(axis=axis) / (n - 1)
    s_ab = (da * db).sum(axis=axis) / (n - 1)
    q2n = t_quantile(n) ** 2 / n
    quad = mean_b ** 2 - q2n * s_bb      # theta^2 coefficient
    lin = mean_a * mean_b - q2n * s_ab   # half the theta coefficient, sign flipped
    const = mean_a ** 2 - q2n * s_aa
    disc = np.maximum(lin ** 2 - quad * const, 0.0)  # >= 0 whenever quad > 0: the point estimate is inside
    bounded = quad > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        low = np.where(bounded, (lin - np.sqrt(disc)) / quad, np.nan)
        high = np.where(bounded, (lin + np.sqrt(disc)) / quad, np.nan)
    return low, high


def seed_mean(errors: np.ndarray | list[float]) -> Interval:
    """Mean of per-seed E with its Student's t 95 % CI over seeds."""
    values = np.asarray(errors, dtype=float)
    if values.size == 0:
        return Interval(np.nan, np.nan, np.nan, 0)
    low, high = t_interval(values)
    return Interval(float(values.mean()), float(low), float(high), int(values.size))


def seed_sd(errors: np.ndarray | list[float]) -> float:
    """Sample SD over seeds (ddof=1); NaN for a single seed."""
    values = np.asarray(errors, dtype=float)
    return float(values.std(ddof=1)) if values.size > 1 else np.nan


def reduction(errors_a: np.ndarray | list[float], errors_b: np.ndarray | list[float]) -> Interval:
    """r = 1 - mean(E_A) / mean(E_B), with Fieller's paired 95 % CI over seed indices.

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
    ratio_low, ratio_high = fieller_interval(a, b)
    return Interval(float(1.0 - a.mean() / b.mean()), float(1.0 - ratio_high), float(1.0 - ratio_low), int(a.size))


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


def verdicts_in_range(value, ci_low, ci_high, n_seeds, low: float = -np.inf, high: float = np.inf,
                      open_low: bool = False) -> np.ndarray:
    """``verdict_in_range`` over arrays of intervals (the seed pool judges thousands of subsets at once)."""
    value, ci_low, ci_high = (np.asarray(v, dtype=float) for v in (value, ci_low, ci_high))
    bounded = np.isfinite(ci_low) & np.isfinite(ci_high) & (np.asarray(n_seeds) >= MIN_SEEDS)
    with np.errstate(invalid="ignore"):
        above = ci_low > low if open_low else ci_low >= low
        below = ci_high <= low if open_low else ci_high < low
        holds = bounded & above & (ci_high <= high)
        fails = bounded & ~holds & (below | (ci_low > high))
    found = np.where(holds, "holds", np.where(fails, "does not hold", "inconclusive"))
    return np.where(np.isfinite(value), found, "not run")


def verdict_in_range(interval: Interval, low: float = -np.inf, high: float = np.inf, open_low: bool = False) -> str:
    """``holds`` when the whole CI lies in [low, high] ((low, high] with ``open_low``: a claim "r > 0" is not
    shown by a CI that reaches 0), ``does not hold`` when wholly outside, ``inconclusive`` otherwise, including
    when there is no CI (one seed) or fewer than MIN_SEEDS seeds; ``not run`` without a value."""
    return str(verdicts_in_range(interval.value, interval.ci_low, interval.ci_high, interval.n_seeds, low, high,
                                 open_low))


NOT_COMPARABLE = "not comparable"  # the runs compared were made differently (profile, settings, code, targets)
ON_ALL_SEEDS = "on all seeds"      # the mark of a verdict that the failed seeds would change (docs/study.md 16)


def paired_verdict(on_all_seeds: str, without_failed: str) -> str:
    """The one verdict of a check made on the seeds that did not fail and again on all seeds (docs/study.md 16):
    the verdict on the seeds that trained, carrying the all-seed verdict where that differs
    (``does not hold; on all seeds: inconclusive``)."""
    if on_all_seeds == without_failed:
        return without_failed
    return f"{without_failed}; {ON_ALL_SEEDS}: {on_all_seeds}"


def base_verdict(verdict: str) -> str:
    """A verdict without the all-seed verdict it may carry: ``does not hold; on all seeds: ...`` -> does not hold."""
    return verdict.split(f"; {ON_ALL_SEEDS}:", 1)[0]


def combine_verdicts(verdicts: list[str]) -> str:
    """A conjunction of checks (each one plain verdict): any ``not run`` -> not run; then any ``not comparable
    (...)`` (runs made differently) -> the first of those; any ``does not hold`` -> does not hold; all ``holds``
    -> holds; otherwise inconclusive."""
    verdicts = [base_verdict(v) for v in verdicts]
    if not verdicts or "not run" in verdicts:
        return "not run"
    mixed = [v for v in verdicts if v.startswith(NOT_COMPARABLE)]
    if mixed:
        return mixed[0]
    if "does not hold" in verdicts:
        return "does not hold"
    return "holds" if all(v == "holds" for v in verdicts) else "inconclusive"
