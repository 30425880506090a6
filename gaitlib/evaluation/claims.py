"""The claims check of STUDY.md sections 10 and 12: each of the paper's claims, judged on the seeds that exist.

The statistic. For a run and seed s, E_s = the mean over the case's test tasks of g (eq. 13),
averaged over hip, knee and ankle. A comparison A vs B is the reduction
r = 1 - mean(E_A) / mean(E_B) with a 95 % CI by a paired bootstrap over seed indices
(``gaitlib.evaluation.statistics``); a baseline is one deterministic run and pairs with every seed.

The rule (section 12). A check *holds* when the whole 95 % CI of r lies inside its range, *does
not hold* when the CI lies wholly outside, and is *inconclusive* otherwise (one seed: no CI,
so inconclusive). A claim with a direction and a size gets both verdicts: the direction
(CI of r above 0) and the size (CI inside the claimed range). A claim is the conjunction of its
checks over cases and models: ``not run`` if a run it needs is missing, ``does not hold`` if any
check does not hold, ``holds`` if all hold, else ``inconclusive``.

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
5. "Case 2 errors are lower than Case 1": per learned model, Case 2 vs Case 1 on the 11 test
   tasks both cases share (not on their different test sets); direction only, r > 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, load_study
from gaitlib.common.runs import write_atomic, write_csv

from .statistics import Interval, combine_verdicts, verdict_in_range
from .tables import (
    BASELINES,
    LEARNED_MEAN,
    PROPOSED,
    E_by_run,
    caption,
    collect_errors,
    compare,
    is_synthetic,
    learned_matrix,
    run_label,
    run_name,
    shared_test_tasks,
)

HOLDS, FAILS, INCONCLUSIVE, NOT_RUN = "holds", "does not hold", "inconclusive", "not run"
POSITIVE = (0.0, np.inf)
ABOUT_40 = (0.25, 0.55)
BASELINE_RANGE = (0.20, 0.50)
MAE_MIN = 0.15
STATISTIC = ("E = mean over test tasks of g (eq. 13), averaged over hip, knee and ankle, per seed; "
             "r = 1 - mean(E_A) / mean(E_B) with a paired-bootstrap 95 % CI over seeds (2,000 resamples)")
RULE = ("holds: the whole 95 % CI inside the range; does not hold: wholly outside; inconclusive: "
        "neither, or fewer than 5 seeds; not run: a run is missing")
CLAIM_COLUMNS = ["id", "claim", "rule", "numbers", "direction", "size", "verdict", "missing", "statistic"]
DETAIL_COLUMNS = ["id", "case", "a", "b", "check", "range", "reduction", "ci_low", "ci_high", "p_improvement",
                  "n_seeds", "verdict"]


@dataclass
class Check:
    case: object
    a: str
    b: str
    kind: str             # "direction" or "size"
    bounds: tuple[float, float]
    interval: Interval
    p_improvement: float

    @property
    def verdict(self) -> str:
        return verdict_in_range(self.interval, *self.bounds)

    def range_text(self) -> str:
        low, high = self.bounds
        if np.isinf(high):
            return "> 0" if low == 0 else f">= {100 * low:.0f} %"
        return f"[{100 * low:.0f} %, {100 * high:.0f} %]"

    def text(self) -> str:
        return (f"case {self.case}: {self.a} vs {self.b}: r = {self.interval.text(percent=True)} "
                f"({self.kind} {self.range_text()}: {self.verdict})")


class _Claim:
    """Collects one claim's checks and the runs it needed but did not find."""

    def __init__(self, E: dict):
        self.E = E
        self.checks: list[Check] = []
        self.missing: list[str] = []

    def need(self, case: int, model: str, loss: str) -> bool:
        if (case, model, loss) in self.E:
            return True
        self.missing.append(run_label(case, model, loss, "baseline" if not loss else "model"))
        return False

    def add(self, case, a_name, b_name, result, *ranges: tuple[str, tuple[float, float]]) -> None:
        interval, p = result
        for kind, bounds in ranges:
            self.checks.append(Check(case, a_name, b_name, kind, bounds, interval, p))

    def verdicts(self) -> tuple[str, str, str]:
        def of(kind: str) -> str:
            mine = [c.verdict for c in self.checks if c.kind == kind]
            if self.missing:
                mine.append(NOT_RUN)
            return combine_verdicts(mine)

        direction = of("direction")
        size = of("size") if any(c.kind == "size" for c in self.checks) else "-"
        overall = combine_verdicts([direction] + ([size] if size != "-" else []))
        return direction, size, overall


def _pair(claim: _Claim, case: int, a: tuple[str, str], b: tuple[str, str], *ranges) -> None:
    (ma, la), (mb, lb) = a, b
    if claim.need(case, ma, la) & claim.need(case, mb, lb):
        result = compare(claim.E[(case, ma, la)], claim.E[(case, mb, lb)])
        if result[0].n_seeds == 0:
            claim.missing.append(f"case {case}: {run_name(ma, la)} and {run_name(mb, lb)} share no seed")
        claim.add(case, run_name(ma, la), run_name(mb, lb), result, *ranges)


def _claim1(E, cases, learned) -> _Claim:
    claim = _Claim(E)
    for case in cases:
        for model in ("lstm", "gru"):
            _pair(claim, case, (model, PROPOSED), ("dnn", PROPOSED), ("direction", POSITIVE), ("size", ABOUT_40))
    return claim


def _claim2(E, cases, learned) -> _Claim:
    claim = _Claim(E)
    for case in cases:
        for other in learned:
            if other != "lstm_gru":
                _pair(claim, case, ("lstm_gru", PROPOSED), (other, PROPOSED), ("direction", POSITIVE))
    return claim


def _claim3(E, cases, learned) -> _Claim:
    claim = _Claim(E)
    for case in cases:
        present = [m for m in learned if claim.need(case, m, PROPOSED)]
        for baseline in ("basis", "fsm"):
            if not claim.need(case, baseline, "") or not present:
                continue
            matrix = learned_matrix(E, case, present)
            if matrix is None:
                claim.missing.append(f"case {case}: the learned models share no seed")
                continue
            claim.add(case, LEARNED_MEAN, baseline, compare(matrix[0], E[(case, baseline, "")]),
                      ("direction", POSITIVE), ("size", BASELINE_RANGE))
    return claim


def _claim4(E, cases, learned) -> _Claim:
    claim = _Claim(E)
    for case in cases:
        _pair(claim, case, ("dnn", PROPOSED), ("dnn", "mae"), ("direction", POSITIVE), ("size", (MAE_MIN, np.inf)))
        _pair(claim, case, ("dnn", PROPOSED), ("dnn", "mse"), ("direction", POSITIVE))
        _pair(claim, case, ("dnn", "mae"), ("dnn", "mse"), ("size", POSITIVE))
    return claim


def _claim5(E, shared, learned) -> _Claim:
    """``E`` says which runs exist; ``shared`` holds their E on the test tasks both cases share."""
    claim = _Claim(E)
    for model in learned:
        if claim.need(1, model, PROPOSED) & claim.need(2, model, PROPOSED):
            if (1, model, PROPOSED) not in shared or (2, model, PROPOSED) not in shared:
                claim.missing.append(f"{model}: no results on the shared test tasks")
                continue
            claim.add("2 vs 1 (shared test tasks)", f"case2 {run_name(model, PROPOSED)}",
                      f"case1 {run_name(model, PROPOSED)}",
                      compare(shared[(2, model, PROPOSED)], shared[(1, model, PROPOSED)]), ("direction", POSITIVE))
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
     "per learned model: r(Case 2 vs Case 1) > 0 on the 11 test tasks both cases share"),
]


def _judge(errors: pd.DataFrame, study: Study) -> list[tuple[int, str, str, _Claim]]:
    E = E_by_run(errors)
    cases = sorted({key[0] for key in E} | {1, 2})
    learned = list(study.model_names)
    shared = E_by_run(errors, shared_test_tasks(study))
    built = {1: _claim1(E, cases, learned), 2: _claim2(E, cases, learned), 3: _claim3(E, cases, learned),
             4: _claim4(E, cases, learned), 5: _claim5(E, shared, learned)}
    return [(number, text, rule, built[number]) for number, text, rule in CLAIMS]


def _numbers(checks: list[Check]) -> str:
    """Each comparison once, with the verdict of every check made on it."""
    groups: dict[tuple, list[Check]] = {}
    for check in checks:
        groups.setdefault((str(check.case), check.a, check.b), []).append(check)
    parts = []
    for (case, a, b), mine in groups.items():
        verdicts = ", ".join(f"{c.kind} {c.range_text()}: {c.verdict}" for c in mine)
        parts.append(f"case {case}: {a} vs {b}: r = {mine[0].interval.text(percent=True)} ({verdicts})")
    return "; ".join(parts) or "-"


def _claim_table(judged: list[tuple[int, str, str, _Claim]]) -> pd.DataFrame:
    rows = []
    for number, text, rule, claim in judged:
        direction, size, overall = claim.verdicts()
        rows.append({"id": number, "claim": text, "rule": rule,
                     "numbers": _numbers(claim.checks),
                     "direction": direction, "size": size, "verdict": overall,
                     "missing": ", ".join(dict.fromkeys(claim.missing)), "statistic": STATISTIC})
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


def _detail_table(judged: list[tuple[int, str, str, _Claim]]) -> pd.DataFrame:
    rows = [(number, c.case, c.a, c.b, c.kind, c.range_text(), c.interval.value, c.interval.ci_low,
             c.interval.ci_high, c.p_improvement, c.interval.n_seeds, c.verdict)
            for number, _, _, claim in judged for c in claim.checks]
    return pd.DataFrame(rows, columns=DETAIL_COLUMNS)


def check_claims(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """One row per claim: the rule in words, every check's r with its CI, the direction, size and overall
    verdicts, and the runs it needed but did not find."""
    return _claim_table(_judge(errors, study or load_study()))


def claim_details(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """One row per check of every claim (tables/claims_detail.csv)."""
    return _detail_table(_judge(errors, study or load_study()))


def write_claims(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Check the claims on the runs under output_dir; write tables/claims.csv, claims.md and claims_detail.csv."""
    study = study or load_study()
    folder = Path(output_dir) / "tables"
    judged = _judge(collect_errors(output_dir, study), study)  # the bootstraps, once for both tables
    frame = _claim_table(judged)
    write_csv(frame, folder / "claims.csv")
    write_csv(_detail_table(judged), folder / "claims_detail.csv")
    text = caption("Claims check (STUDY.md sections 10 and 12)", is_synthetic(output_dir),
                   f"Statistic: {STATISTIC}. Rule: {RULE}")
    body = frame.drop(columns="statistic").to_markdown(index=False)  # the statistic is in the caption, once
    write_atomic(folder / "claims.md", lambda tmp: Path(tmp).write_text(f"**{text}**\n\n{body}\n"))
    return frame


__all__ = ["BASELINES", "CLAIM_COLUMNS", "STATISTIC", "RULE", "check_claims", "claim_details", "write_claims"]
