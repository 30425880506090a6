"""The claims check of STUDY.md section 10: each of the paper's claims, tested on the runs that exist.

The statistic. "Error" of a model or baseline in a case is E = the mean over test
tasks of g (eq. 13), averaged over the three joints: the mean of the ``mean_test``
column of T5/T6 (T8 for the DNN loss variants) over joints. Test tasks, because the
claims are about predicting untrained tasks; the mean, because the max of one task
is too noisy to carry a percentage. A reduction of A relative to B is 1 - E_A / E_B.

The rules (tolerant, because the paper says "about"; each must hold in every case run):

1. "LSTM and GRU have about 40 % less error than the DNN": the reduction of LSTM and
   of GRU relative to DNN lies in [25 %, 55 %] (40 % +/- 15 points).
2. "LSTM+GRU is the best model": E(LSTM+GRU) <= E of every other learned model run
   with the proposed loss (baselines are claim 3's business).
3. "The learned models beat basis and FSM by 20-50 %": the reduction of the learned
   models' mean E (all learned models run, proposed loss) relative to basis and to FSM
   lies in [10 %, 60 %] (the paper's range widened by 10 points each side).
4. "The proposed loss beats MAE by about 20 % and MSE by more" (DNN): the reduction of
   DNN-proposed relative to DNN-MAE is >= 10 % (the paper says "more than approximately
   20 %", so no upper bound), and relative to DNN-MSE it is larger than relative to MAE
   (>= 10 % when MAE was not run).
5. "Case 2 errors are lower than Case 1": E(case 2) < E(case 1) for every learned model
   run with the proposed loss in both cases. (Case 2's test set is Case 1's minus its two
   hardest tasks, so this compares different task sets, as the paper does.)

A claim is ``not run`` when none of the comparisons it needs can be made; otherwise it is
judged on what exists and the ``missing`` column names the runs it lacked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .config import Study, load_study
from .runs import write_atomic, write_csv
from .tables import (PROPOSED, collect_errors, is_synthetic, loss_ablation_table, run_label,
                     summary_table, caption)

HOLDS, FAILS, NOT_RUN = "holds", "does not hold", "not run"
ABOUT_40 = (0.25, 0.55)
BASELINE_RANGE = (0.10, 0.60)
MAE_MIN = 0.10
STATISTIC = ("E = mean over test tasks of g (eq. 13), averaged over hip, knee and ankle, per case "
             "(mean of T5/T6's mean_test over joints; T8 for the DNN losses); reduction = 1 - E_a / E_b")
CLAIM_COLUMNS = ["id", "claim", "statistic", "rule", "numbers", "verdict", "missing"]


def error_by_run(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """E per case, model, loss and kind, from the summary tables (T5/T6 and T8)."""
    study = study or load_study()
    cases = sorted(set(errors["case"]))
    summaries = [summary_table(errors, case, study).assign(loss=lambda f: np.where(f["kind"] == "baseline", "",
                                                                                   PROPOSED))
                 for case in cases]
    ablation = loss_ablation_table(errors, study)
    ablation = ablation[ablation["loss"] != PROPOSED].assign(kind="model")
    frames = [f for f in [*summaries, ablation] if len(f)]
    columns = ["case", "model", "loss", "kind", "error"]
    if not frames:
        return pd.DataFrame(columns=columns)
    stats = pd.concat(frames, ignore_index=True)
    return stats.groupby(["case", "model", "loss", "kind"], as_index=False, sort=False)["mean_test"].mean() \
        .rename(columns={"mean_test": "error"})[columns]


def _lookup(table: pd.DataFrame) -> dict[tuple[int, str, str], float]:
    return {(int(r.case), r.model, r.loss): float(r.error) for r in table.itertuples() if np.isfinite(r.error)}


def _pct(value: float) -> str:
    return f"{100 * value:.1f}%"


def _verdict(checks: list[bool]) -> str:
    return NOT_RUN if not checks else HOLDS if all(checks) else FAILS


def _claim(number: int, claim: str, rule: str, lines: list[str], checks: list[bool], missing: list[str]) -> dict:
    return {"id": number, "claim": claim, "statistic": STATISTIC, "rule": rule,
            "numbers": "; ".join(lines) if lines else "-", "verdict": _verdict(checks),
            "missing": ", ".join(dict.fromkeys(missing))}


def _need(case: int, model: str, loss: str, kind: str = "model") -> str:
    return run_label(case, model, loss, kind)


def check_claims(errors: pd.DataFrame, study: Study | None = None, cases: list[int] | None = None) -> pd.DataFrame:
    """One row per claim of STUDY.md section 10: claim, statistic, rule, numbers, verdict, missing."""
    study = study or load_study()
    E = _lookup(error_by_run(errors, study))
    cases = cases or sorted({1, 2} | set(errors["case"]))
    learned = list(study.model_names)
    combined = "lstm_gru"
    return pd.DataFrame([
        _about_40(E, cases), _best(E, cases, learned, combined), _baselines(E, cases, learned),
        _losses(E, cases), _case2(E, cases, learned),
    ], columns=CLAIM_COLUMNS)


def _about_40(E: dict, cases: list[int]) -> dict:
    lines, checks, missing = [], [], []
    low, high = ABOUT_40
    for case in cases:
        for model in ("dnn", "lstm", "gru"):
            if (case, model, PROPOSED) not in E:
                missing.append(_need(case, model, PROPOSED))
        dnn = E.get((case, "dnn", PROPOSED))
        for model in ("lstm", "gru"):
            value = E.get((case, model, PROPOSED))
            if dnn is None or value is None:
                continue
            reduction = 1 - value / dnn
            checks.append(low <= reduction <= high)
            lines.append(f"case {case}: E({model})={value:.2f} vs E(dnn)={dnn:.2f}, reduction {_pct(reduction)}")
    return _claim(1, "LSTM and GRU have about 40 % less error than the DNN",
                  f"each reduction of LSTM and GRU vs DNN in [{_pct(low)}, {_pct(high)}], in every case run",
                  lines, checks, missing)


def _best(E: dict, cases: list[int], learned: list[str], combined: str) -> dict:
    lines, checks, missing = [], [], []
    for case in cases:
        missing += [_need(case, m, PROPOSED) for m in learned if (case, m, PROPOSED) not in E]
        others = {m: E[(case, m, PROPOSED)] for m in learned if m != combined and (case, m, PROPOSED) in E}
        mine = E.get((case, combined, PROPOSED))
        if mine is None or not others:
            continue
        best_other = min(others, key=others.get)
        checks.append(mine <= others[best_other])
        lines.append(f"case {case}: E({combined})={mine:.2f}, best other {best_other} {others[best_other]:.2f} "
                     f"(of {len(others)} other model(s))")
    return _claim(2, "LSTM+GRU is the best model",
                  "E(lstm_gru) <= E of every other learned model run (proposed loss), in every case run",
                  lines, checks, missing)


def _baselines(E: dict, cases: list[int], learned: list[str]) -> dict:
    lines, checks, missing = [], [], []
    low, high = BASELINE_RANGE
    for case in cases:
        models = {m: E[(case, m, PROPOSED)] for m in learned if (case, m, PROPOSED) in E}
        missing += [_need(case, m, PROPOSED) for m in learned if m not in models]
        for baseline in ("basis", "fsm"):
            value = E.get((case, baseline, ""))
            if value is None:
                missing.append(_need(case, baseline, "", "baseline"))
                continue
            if not models:
                continue
            mean = float(np.mean(list(models.values())))
            reduction = 1 - mean / value
            checks.append(low <= reduction <= high)
            each = ", ".join(f"{m} {_pct(1 - v / value)}" for m, v in models.items())
            lines.append(f"case {case}: learned mean E={mean:.2f} vs E({baseline})={value:.2f}, "
                         f"reduction {_pct(reduction)} (per model: {each})")
    return _claim(3, "The learned models beat the basis and FSM models by 20-50 %",
                  f"reduction of the learned models' mean E vs basis and vs FSM in [{_pct(low)}, {_pct(high)}], "
                  "in every case run", lines, checks, missing)


def _losses(E: dict, cases: list[int]) -> dict:
    lines, checks, missing = [], [], []
    for case in cases:
        have = {loss: E.get((case, "dnn", loss)) for loss in (PROPOSED, "mae", "mse")}
        missing += [_need(case, "dnn", loss) for loss, v in have.items() if v is None]
        proposed, mae, mse = have[PROPOSED], have["mae"], have["mse"]
        if proposed is None or (mae is None and mse is None):
            continue
        r_mae = None if mae is None else 1 - proposed / mae
        r_mse = None if mse is None else 1 - proposed / mse
        if r_mae is not None:
            checks.append(r_mae >= MAE_MIN)
        if r_mse is not None:
            checks.append(r_mse > r_mae if r_mae is not None else r_mse >= MAE_MIN)
        parts = [f"E(dnn-proposed)={proposed:.2f}"]
        parts += [] if mae is None else [f"vs E(dnn-mae)={mae:.2f} reduction {_pct(r_mae)}"]
        parts += [] if mse is None else [f"vs E(dnn-mse)={mse:.2f} reduction {_pct(r_mse)}"]
        lines.append(f"case {case}: " + ", ".join(parts))
    return _claim(4, "The proposed loss beats MAE by about 20 % and MSE by more (DNN)",
                  f"reduction vs MAE >= {_pct(MAE_MIN)} and reduction vs MSE > reduction vs MAE "
                  f"(>= {_pct(MAE_MIN)} without MAE), in every case run", lines, checks, missing)


def _case2(E: dict, cases: list[int], learned: list[str]) -> dict:
    lines, checks, missing = [], [], []
    for model in learned:
        one, two = E.get((1, model, PROPOSED)), E.get((2, model, PROPOSED))
        if one is None or two is None:
            missing += [_need(c, model, PROPOSED) for c, v in ((1, one), (2, two)) if v is None]
            continue
        checks.append(two < one)
        lines.append(f"{model}: case 1 {one:.2f}, case 2 {two:.2f}")
    return _claim(5, "Case 2 errors are lower than Case 1",
                  "E(case 2) < E(case 1) for every learned model run in both cases (proposed loss)",
                  lines, checks, missing)


def write_claims(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Check the claims on the runs under output_dir; write tables/claims.csv and tables/claims.md."""
    study = study or load_study()
    folder = Path(output_dir) / "tables"
    frame = check_claims(collect_errors(output_dir, study), study)
    write_csv(frame, folder / "claims.csv")
    text = caption("Claims check (STUDY.md section 10)", is_synthetic(output_dir),
                   f"Statistic: {STATISTIC}")
    body = frame.drop(columns="statistic").to_markdown(index=False)  # the statistic is in the caption, once
    write_atomic(folder / "claims.md", lambda tmp: Path(tmp).write_text(f"**{text}**\n\n{body}\n"))
    return frame
