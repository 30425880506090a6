"""The claims check of docs/study.md sections 10 and 12: each of the paper's claims, judged on the seeds that exist.

The statistic. For a run and seed s, E_s = the mean over the case's test tasks of g (eq. 13),
averaged over hip, knee and ankle. A comparison A vs B is the reduction
r = 1 - mean(E_A) / mean(E_B) with Fieller's 95 % CI over the paired seed indices
(``gaitlib.evaluation.statistics``, coverage measured); a baseline is one deterministic run and pairs with
every seed.

The rule (section 12). A check *holds* when the whole 95 % CI of r lies inside its range, *does
not hold* when the CI lies wholly outside, and is *inconclusive* otherwise (one seed: no CI,
so inconclusive). A claim with a direction and a size gets both verdicts: the direction
(CI of r above 0) and the size (CI inside the claimed range). A claim is the conjunction of its
checks over cases and models: ``not run`` if a run it needs is missing, ``does not hold`` if any
check does not hold, ``holds`` if all hold, else ``inconclusive``. Fewer than ``MIN_SEEDS`` seeds
decide nothing.

Failed seeds (section 16, amended). Every check and claim is judged twice: on the seed indices
that failed in none of the runs it compares, and on all seeds. The verdict is the one on the seeds
that trained; where the all-seed verdict differs it is carried beside it
(``does not hold; on all seeds: inconclusive``). Each run's failed seeds are a result of their own
(``failures``: 'case1 lstm-proposed: 1 of 5 seeds failed').

The ranges, where the paper says "about":

1. "LSTM and GRU have about 40 % less error than the DNN": per case, LSTM vs DNN and GRU vs
   DNN; direction r > 0; size r in [25 %, 55 %] (40 % +/- 15 points).
2. "LSTM+GRU is the best model": per case, LSTM+GRU vs every other learned model run with the
   proposed loss; direction only, r > 0 (baselines are claim 3's business).
3. "The learned models beat the basis and FSM models by 20-50 %": per case, the mean E over the
   learned models (proposed loss, on their common seeds) vs basis and vs FSM; direction r > 0;
   size r in [20 %, 50 %], the paper's own range.
4. "The proposed loss beats MAE by more than about 20 % and MSE by large margins" (DNN): per case,
   direction: DNN-proposed vs DNN-MAE and vs DNN-MSE, r > 0; size: vs MAE r >= 15 % ("more than
   about 20 %"), and DNN-MAE vs DNN-MSE r > 0 (the margin over MSE larger than over MAE).
5. "Case 2 errors are lower than Case 1": per learned model, Case 2 vs Case 1 on the test
   tasks both cases share (not on their different test sets); direction only, r > 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, load_study
from gaitlib.common.runs import PROPOSED

from .comparisons import (
    LEARNED_MEAN,
    SHARED_CASES,
    WITHOUT_FAILED,
    Compared,
    Comparison,
    compare_pairs,
    run_name,
)
from .e_statistic import E_by_run
from .runs_found import run_label
from .statistics import METHOD_TEXT, MIN_SEEDS, ON_ALL_SEEDS, Interval, combine_verdicts, paired_verdict

HOLDS, FAILS, INCONCLUSIVE, NOT_RUN = "holds", "does not hold", "inconclusive", "not run"
POSITIVE = (0.0, np.inf)  # r > 0: the CI must lie above 0, not touch it
ABOUT_40 = (0.25, 0.55)
BASELINE_RANGE = (0.20, 0.50)
MAE_MIN = 0.15
STATISTIC = ("E = mean over test tasks of g (eq. 13), averaged over hip, knee and ankle, per seed; "
             f"r = 1 - mean(E_A) / mean(E_B); 95 % CIs over seeds: {METHOD_TEXT} (coverage measured: "
             "docs/reproducibility.md)")
RULE = ("holds: the whole 95 % CI inside the range; does not hold: wholly outside; inconclusive: "
        f"neither, or fewer than {MIN_SEEDS} seeds; not run: a run is missing; judged on the seeds that did not fail, "
        f"and again on all seeds (docs/study.md 16): '; {ON_ALL_SEEDS}: ...' where the two differ")
VERDICTS = ("direction", "size", "verdict")
CLAIM_COLUMNS = ["id", "claim", "rule", "numbers", *VERDICTS, "n_failed", "failed_seeds", "failures",
                 *(f"{v}_all" for v in VERDICTS), *(f"{v}{WITHOUT_FAILED}" for v in VERDICTS), "missing", "statistic"]
DETAIL_COLUMNS = ["id", "case", "a", "b", "check", "range", "reduction", "ci_low", "ci_high", "p_improvement",
                  "n_seeds", "verdict", "n_failed", "failed_seeds", f"reduction{WITHOUT_FAILED}",
                  f"ci_low{WITHOUT_FAILED}", f"ci_high{WITHOUT_FAILED}", f"n_seeds{WITHOUT_FAILED}", "verdict_all",
                  f"verdict{WITHOUT_FAILED}"]


def shown_verdict(verdict: str, on_all_seeds: str, without_failed: str, n_failed: int) -> str:
    """A verdict as the report shows it: the verdict on the seeds that trained, which carries the all-seed verdict
    where that differs (``paired_verdict``), and says where failed seeds were left out without changing it."""
    if on_all_seeds == without_failed and n_failed and verdict in (HOLDS, FAILS, INCONCLUSIVE):
        seeds = f"{n_failed} failed seed{'s' if n_failed > 1 else ''}"
        return f"{verdict} ({seeds} left out; the same on all seeds)"
    return verdict


@dataclass
class Check:
    case: object
    a: str
    b: str
    kind: str             # "direction" or "size"
    bounds: tuple[float, float]
    comparison: Comparison  # r on all seeds and without the failed ones; how the runs were made

    @property
    def interval(self) -> Interval:
        return self.comparison.interval

    @property
    def verdicts(self) -> tuple[str, str, str]:
        """(the verdict, on all seeds, without the failed seeds)."""
        return self.comparison.verdicts(*self.bounds, open_low=self.bounds == POSITIVE)

    @property
    def verdict(self) -> str:
        return self.verdicts[0]

    def range_text(self) -> str:
        low, high = self.bounds
        if np.isinf(high):
            return "> 0" if low == 0 else f">= {100 * low:.0f} %"
        return f"[{100 * low:.0f} %, {100 * high:.0f} %]"


class _Claim:
    """Collects one claim's checks, read from the study's comparisons, and the runs it needed but did not find."""

    def __init__(self, E: dict, compared: Compared, cases: list[int], learned: list[str], sized: bool = False,
                 failed: dict[tuple, list[int]] | None = None):
        self.E, self.compared, self.failed = E, compared, failed or {}
        self.cases, self.learned = cases, learned
        self.sized = sized  # the claim has a size as well as a direction
        self.checks: list[Check] = []
        self.missing: list[str] = []
        self.runs: list[tuple[int, str, str]] = []  # the learned runs it reads, for their failure counts

    def need(self, case: int, model: str, loss: str) -> bool:
        if (case, model, loss) in self.E:
            if loss and (case, model, loss) not in self.runs:
                self.runs.append((case, model, loss))
            return True
        self.missing.append(run_label(case, model, loss, "baseline" if not loss else "model"))
        return False

    def add(self, case, a_name: str, b_name: str, *ranges: tuple[str, tuple[float, float]]) -> None:
        """The checks on comparison (case, a_name, b_name) of ``compare_pairs``."""
        if (case, a_name, b_name) not in self.compared:
            self.missing.append(f"case {case}: {a_name} vs {b_name} was not compared")
            return
        comparison = self.compared[(case, a_name, b_name)]
        if comparison.interval.n_seeds == 0:
            self.missing.append(f"case {case}: {a_name} and {b_name} share no seed")
        for kind, bounds in ranges:
            self.checks.append(Check(case, a_name, b_name, kind, bounds, comparison))

    def failures(self) -> str:
        """Each run it reads with failed seeds, as a result of its own: 'case1 lstm-proposed: 1 of 5 seeds failed'."""
        counted = []
        for run in self.runs:
            seeds = {int(s) for s in self.E[run].index}
            bad = [s for s in self.failed.get(run, []) if s in seeds]
            if bad:
                counted.append(failure_count(run, len(seeds), bad))
        return "; ".join(counted)

    def failed_seeds(self) -> list[str]:
        """The failed seeds its comparisons use, each once."""
        return list(dict.fromkeys(name for c in self.checks for name in c.comparison.failed))

    def verdicts(self) -> dict[str, str]:
        """The direction, size and overall verdicts on all seeds ('_all'), without the failed seeds
        (WITHOUT_FAILED), and the ones that stand: each claim judged twice (docs/study.md 16)."""
        def of(kind: str, index: int) -> str:
            mine = [c.verdicts[index] for c in self.checks if c.kind == kind]
            if self.missing:
                mine.append(NOT_RUN)
            return combine_verdicts(mine)

        found = {}
        for suffix, index in (("_all", 1), (WITHOUT_FAILED, 2)):
            direction = of("direction", index)
            size = of("size", index) if self.sized else "-"
            overall = combine_verdicts([direction] + ([size] if size != "-" else []))
            found.update({f"direction{suffix}": direction, f"size{suffix}": size, f"verdict{suffix}": overall})
        for name in VERDICTS:
            found[name] = paired_verdict(found[f"{name}_all"], found[f"{name}{WITHOUT_FAILED}"])
        return found


def failure_count(run: tuple[int, str, str], n_seeds: int, failed: list[int]) -> str:
    """'case1 lstm-proposed: 1 of 5 seeds failed (seed 3)': a run's failed seeds of the ``n_seeds`` it has."""
    case, model, loss = run
    listed = f" (seed{'s' if len(failed) > 1 else ''} {', '.join(map(str, failed))})" if failed else ""
    return f"case{case} {run_name(model, loss)}: {len(failed)} of {n_seeds} seeds failed{listed}"


def _pair(claim: _Claim, case: int, a: tuple[str, str], b: tuple[str, str], *ranges) -> None:
    (ma, la), (mb, lb) = a, b
    if claim.need(case, ma, la) & claim.need(case, mb, lb):
        claim.add(case, run_name(ma, la), run_name(mb, lb), *ranges)


def _claim1(claim: _Claim) -> _Claim:
    for case in claim.cases:
        for model in ("lstm", "gru"):
            _pair(claim, case, (model, PROPOSED), ("dnn", PROPOSED), ("direction", POSITIVE), ("size", ABOUT_40))
    return claim


def _claim2(claim: _Claim) -> _Claim:
    for case in claim.cases:
        for other in claim.learned:
            if other != "lstm_gru":
                _pair(claim, case, ("lstm_gru", PROPOSED), (other, PROPOSED), ("direction", POSITIVE))
    return claim


def _claim3(claim: _Claim) -> _Claim:
    for case in claim.cases:
        present = [m for m in claim.learned if claim.need(case, m, PROPOSED)]
        for baseline in ("basis", "fsm"):
            if not claim.need(case, baseline, "") or not present:
                continue
            if (case, LEARNED_MEAN, baseline) not in claim.compared:
                claim.missing.append(f"case {case}: the learned models share no seed")
                continue
            claim.add(case, LEARNED_MEAN, baseline, ("direction", POSITIVE), ("size", BASELINE_RANGE))
    return claim


def _claim4(claim: _Claim) -> _Claim:
    for case in claim.cases:
        _pair(claim, case, ("dnn", PROPOSED), ("dnn", "mae"), ("direction", POSITIVE), ("size", (MAE_MIN, np.inf)))
        _pair(claim, case, ("dnn", PROPOSED), ("dnn", "mse"), ("direction", POSITIVE))
        _pair(claim, case, ("dnn", "mae"), ("dnn", "mse"), ("size", POSITIVE))
    return claim


def _claim5(claim: _Claim) -> _Claim:
    for model in claim.learned:
        if claim.need(1, model, PROPOSED) & claim.need(2, model, PROPOSED):
            key = (SHARED_CASES, f"case2 {run_name(model, PROPOSED)}", f"case1 {run_name(model, PROPOSED)}")
            if key not in claim.compared:
                claim.missing.append(f"{model}: no results on the shared test tasks")
                continue
            claim.add(*key, ("direction", POSITIVE))
    return claim


CLAIMS = [
    (1, "LSTM and GRU have about 40 % less error than the DNN",
     "per case: r(LSTM vs DNN) and r(GRU vs DNN); direction r > 0, size r in [25 %, 55 %]"),
    (2, "LSTM+GRU is the best model",
     "per case: r(LSTM+GRU vs each other learned model) > 0"),
    (3, "The learned models beat the basis and FSM models by 20-50 %",
     "per case: r(mean E of the learned models vs basis, vs FSM); direction r > 0, size r in [20 %, 50 %]"),
    (4, "The proposed loss beats MAE by more than about 20 % and MSE by large margins (DNN)",
     "per case: direction r(proposed vs MAE) > 0 and r(proposed vs MSE) > 0; size r(proposed vs MAE) >= 15 % "
     "and r(MAE vs MSE) > 0"),
    (5, "Case 2 errors are lower than Case 1",
     "per learned model: r(Case 2 vs Case 1) > 0 on the test tasks both cases share"),
]


JUDGES = {1: _claim1, 2: _claim2, 3: _claim3, 4: _claim4, 5: _claim5}
SIZED = {1, 3, 4}  # the claims with a size ("about 40 %", "20-50 %", "more than about 20 %")


def judge(E: dict, compared: Compared, study: Study, failed: dict[tuple, list[int]] | None = None
          ) -> list[tuple[int, str, str, _Claim]]:
    """Every claim judged on ``E`` (``E_by_run``: which runs exist) and the study's comparisons (``compare_pairs``);
    ``failed``: each run's failed seeds (``failed_by_run``), for the claims' failure counts."""
    cases = sorted({key[0] for key in E} | {1, 2})
    learned = list(study.model_names)
    return [(number, text, rule, JUDGES[number](_Claim(E, compared, cases, learned, number in SIZED, failed)))
            for number, text, rule in CLAIMS]


def _numbers(checks: list[Check]) -> str:
    """Each comparison once, with the verdict of every check made on it."""
    groups: dict[tuple, list[Check]] = {}
    for check in checks:
        groups.setdefault((str(check.case), check.a, check.b), []).append(check)
    parts = []
    for (case, a, b), mine in groups.items():
        comparison = mine[0].comparison
        verdicts = ", ".join(f"{c.kind} {c.range_text()}: {shown_verdict(*c.verdicts, comparison.n_failed)}"
                             for c in mine)
        text = f"case {case}: {a} vs {b}: r = {comparison.without_failed[0].text(percent=True)}"
        if comparison.n_failed:
            text += (f" without the failed seeds ({', '.join(comparison.failed)}); on all seeds "
                     f"r = {comparison.interval.text(percent=True)}")
        parts.append(f"{text} ({verdicts})")
    return "; ".join(parts) or "-"


def claim_table(judged: list[tuple[int, str, str, _Claim]]) -> pd.DataFrame:
    """One row per claim: the rule in words, every check's r with its CI, the direction, size and overall
    verdicts that stand, the failed seeds they include, the same verdicts on all seeds and without the failed
    seeds (docs/study.md 16), and the runs it needed but did not find (tables/claims.csv)."""
    rows = []
    for number, text, rule, claim in judged:
        failed = claim.failed_seeds()
        rows.append({"id": number, "claim": text, "rule": rule, "numbers": _numbers(claim.checks),
                     **claim.verdicts(), "n_failed": len(failed), "failed_seeds": ", ".join(failed),
                     "failures": claim.failures() or "none",
                     "missing": ", ".join(dict.fromkeys(claim.missing)), "statistic": STATISTIC})
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def shown_claim_verdict(row, name: str = "verdict") -> str:
    """One claim's direction, size or overall verdict (a row of ``claim_table``) as the report shows it."""
    return shown_verdict(getattr(row, name), getattr(row, f"{name}_all"), getattr(row, f"{name}{WITHOUT_FAILED}"),
                         int(row.n_failed))


def detail_table(judged: list[tuple[int, str, str, _Claim]]) -> pd.DataFrame:
    """One row per check of every claim (tables/claims_detail.csv)."""
    rows = []
    for number, _, _, claim in judged:
        for c in claim.checks:
            kept = c.comparison.without_failed[0]
            verdict, on_all, without = c.verdicts
            rows.append((number, c.case, c.a, c.b, c.kind, c.range_text(), c.interval.value, c.interval.ci_low,
                         c.interval.ci_high, c.comparison.p_improvement, c.interval.n_seeds, verdict,
                         c.comparison.n_failed, ", ".join(c.comparison.failed), kept.value, kept.ci_low, kept.ci_high,
                         kept.n_seeds, on_all, without))
    return pd.DataFrame(rows, columns=DETAIL_COLUMNS)


def check_claims(errors: pd.DataFrame, study: Study | None = None, settings: dict[tuple, dict] | None = None,
                 failed: dict[tuple, list[int]] | None = None) -> pd.DataFrame:
    """The claims table for a frame of errors (``collect_errors``'), e.g. one changed by hand; ``settings``:
    how each run was made (``runs_found.run_settings``); ``failed``: each run's failed seeds (``failed_by_run``)."""
    study = study or load_study()
    return claim_table(judge(E_by_run(errors), compare_pairs(errors, study, settings, failed=failed), study, failed))
