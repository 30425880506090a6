"""Table T11 and its figure's numbers: every model as the measurement model of the online estimator
(docs/estimation.md; the runs: ``gaitlib.study.estimation``).

Reads ``estimation/loso/<model>/<subject>/subjects.csv`` (the LOSO folds: held-out people) and
``estimation/case<c>/<model>/subjects.csv`` (the main runs' seeds). Per part, model and measurement set, over
subjects (a subject's value: its mean over the seeds): phase, speed and incline RMSE, each with Student's t 95 %
interval over subjects, and the phase RMSE's ratio to the basis model's (the anchor row) with Fieller's paired
interval over subjects; kidnap recovery within k strides, the share of trials that recovered (pooled over subjects
and seeds) with Wilson's 95 % interval. ``ranking_table``: whether the models rank as estimators (phase RMSE) as
they rank by their curve error (LOSO RMSE for the folds, E for the main runs): Spearman's rho over models, with a
bootstrap interval over subjects.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study
from gaitlib.common.runs import LOSO_BASELINES, study_for

from .estimation import METRICS
from .statistics import fieller_interval, seed_mean

ANCHOR = "basis"           # the field's measurement model: every comparison is against it
BOOTSTRAP_DRAWS = 2000     # ranking_table's bootstrap over subjects
BOOTSTRAP_SEED = 44
WILSON_Z = 1.959963984540054  # the two-sided 95 % normal quantile
T11_COLUMNS = ["part", "model", "set", "n_subjects", "n_seeds",
               *(c for m in METRICS for c in (m, f"{m}_ci_low", f"{m}_ci_high")),
               "phase_ratio", "phase_ratio_ci_low", "phase_ratio_ci_high", "skipped", "resets", "relocks"]
RANKING_COLUMNS = ["part", "set", "curve_error", "n_models", "n_subjects", "rho", "rho_ci_low", "rho_ci_high",
                   "best_estimator", "best_curve_model", "verdict"]

NEW_PERSON = "new-person"  # the LOSO setting whose folds hold the models (study.generalization.PERSONAL_SETTING)


def collect_estimation(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Every model's subjects.csv under estimation/ (the LOSO folds' and the main runs')."""
    study = study or study_for(output_dir)
    root = Path(output_dir) / "estimation"
    names = (*study.model_names, *LOSO_BASELINES)
    paths = [p for m in names for p in sorted((root / "loso" / m).glob("*/subjects.csv"))]
    paths += [p for p in sorted(root.glob("case*/*/subjects.csv")) if p.parent.name in names]
    frames = [frame for frame in (pd.read_csv(p) for p in paths) if len(frame)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def wilson_interval(successes: int, trials: int) -> tuple[float, float, float]:
    """(share, low, high): Wilson's 95 % score interval of a binomial share; NaN without trials."""
    if trials <= 0:
        return np.nan, np.nan, np.nan
    share, z2 = successes / trials, WILSON_Z ** 2
    centre = (share + z2 / (2 * trials)) / (1 + z2 / trials)
    half = WILSON_Z * np.sqrt(share * (1 - share) / trials + z2 / (4 * trials ** 2)) / (1 + z2 / trials)
    return float(share), float(max(centre - half, 0.0)), float(min(centre + half, 1.0))


def per_subject(rows: pd.DataFrame) -> pd.DataFrame:
    """Each (part, model, set, subject): its RMSEs averaged over seeds."""
    return rows.groupby(["part", "model", "set", "subject"], sort=False)[list(METRICS)].mean().reset_index()


def recover_ks(rows: pd.DataFrame) -> list[int]:
    return sorted(int(c.rsplit("_", 1)[1]) for c in rows.columns if c.startswith("kidnap_trials_"))


def t11_table(output_dir: Path | str, study: Study | None = None, rows: pd.DataFrame | None = None) -> pd.DataFrame:
    """T11 (module docstring); empty when the estimation part has not run."""
    study = study or study_for(output_dir)
    rows = collect_estimation(output_dir, study) if rows is None else rows
    if rows.empty:
        return pd.DataFrame(columns=T11_COLUMNS)
    ks = recover_ks(rows)
    subjects = per_subject(rows)
    found = []
    for (part, model, name), mine in subjects.groupby(["part", "model", "set"], sort=False):
        raw = rows[(rows["part"] == part) & (rows["model"] == model) & (rows["set"] == name)]
        row = {"part": part, "model": model, "set": name, "n_subjects": len(mine),
               "n_seeds": int(raw["seed"].nunique()) or 1}
        for metric in METRICS:
            interval = seed_mean(mine[metric].dropna().to_numpy())
            row |= {metric: interval.value, f"{metric}_ci_low": interval.ci_low, f"{metric}_ci_high": interval.ci_high}
        anchor = subjects[(subjects["part"] == part) & (subjects["model"] == ANCHOR) & (subjects["set"] == name)]
        paired = mine.merge(anchor[["subject", "phase_rmse_pct"]], on="subject", suffixes=("", "_anchor")).dropna()
        if len(paired):
            a, b = paired["phase_rmse_pct"].to_numpy(), paired["phase_rmse_pct_anchor"].to_numpy()
            low, high = fieller_interval(a, b)
            row |= {"phase_ratio": float(a.mean() / b.mean()), "phase_ratio_ci_low": float(low),
                    "phase_ratio_ci_high": float(high)}
        row |= {"skipped": int(raw["skipped"].sum()), "resets": int(raw["resets"].sum() + raw["kidnap_resets"].sum()),
                "relocks": int(raw["relocks"].sum() + raw["kidnap_relocks"].sum())}
        for k in ks:
            share, low, high = wilson_interval(int(raw[f"recovered_{k}"].sum()), int(raw[f"kidnap_trials_{k}"].sum()))
            row |= {f"kidnap_{k}": share, f"kidnap_{k}_ci_low": low, f"kidnap_{k}_ci_high": high,
                    f"kidnap_trials_{k}": int(raw[f"kidnap_trials_{k}"].sum())}
        found.append(row)
    columns = T11_COLUMNS + [c for k in ks for c in (f"kidnap_{k}", f"kidnap_{k}_ci_low", f"kidnap_{k}_ci_high",
                                                       f"kidnap_trials_{k}")]
    table = pd.DataFrame(found).reindex(columns=columns)
    order = {m: n for n, m in enumerate((ANCHOR, *[b for b in LOSO_BASELINES if b != ANCHOR], *study.model_names))}
    table = table.assign(_p=table["part"].map(lambda p: (p != "loso", p)), _m=table["model"].map(order))
    return table.sort_values(["_p", "set", "_m"]).drop(columns=["_p", "_m"]).reset_index(drop=True)


def loso_curve_errors(output_dir: Path | str, models: list[str]) -> pd.DataFrame:
    """Per model and held-out subject: its LOSO RMSE (new-person setting: the held-out subject's own mean curve at
    Case 1's training tasks; mean over tasks, joints and seeds)."""
    from gaitlib.common.runs import fold_dir


    rows = []
    for model in models:
        for path in sorted(fold_dir(output_dir, NEW_PERSON, model, "x").parent.glob("*/errors.csv")):
            errors = pd.read_csv(path, usecols=["subject", "rmse"])
            rows += [(model, subject, float(group["rmse"].mean())) for subject, group in errors.groupby("subject")]
    return pd.DataFrame(rows, columns=["model", "subject", "curve_error"])


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho of two vectors (average ranks for ties); NaN with fewer than 3 or a constant one."""
    if len(a) < 3:
        return np.nan
    ra, rb = pd.Series(a).rank().to_numpy(), pd.Series(b).rank().to_numpy()
    if ra.std() == 0 or rb.std() == 0:
        return np.nan
    return float(np.corrcoef(ra, rb)[0, 1])


def rank_agreement(estimator_error: pd.DataFrame, curve_error: pd.DataFrame,
                   draws: int = BOOTSTRAP_DRAWS, seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float, int, int]:
    """(rho, low, high, models, subjects): Spearman's rho over models between the mean over subjects of
    ``estimator_error`` (model x subject) and ``curve_error`` (model x subject, or one column per model's
    value repeated), and its bootstrap 95 % percentile interval, subjects resampled with replacement (the same
    draw for both)."""
    models = [m for m in estimator_error.index if m in curve_error.index]
    subjects = [s for s in estimator_error.columns if s in curve_error.columns]
    est = estimator_error.loc[models, subjects].to_numpy(dtype=float)
    cur = curve_error.loc[models, subjects].to_numpy(dtype=float)
    keep = np.all(np.isfinite(est), axis=0) & np.all(np.isfinite(cur), axis=0)
    est, cur = est[:, keep], cur[:, keep]
    n = est.shape[1]
    if len(models) < 3 or n == 0:
        return np.nan, np.nan, np.nan, len(models), n
    rho = spearman(est.mean(axis=1), cur.mean(axis=1))
    if n < 2:
        return rho, np.nan, np.nan, len(models), n
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, n, size=(draws, n))
    boot = np.array([spearman(est[:, p].mean(axis=1), cur[:, p].mean(axis=1)) for p in picks])
    boot = boot[np.isfinite(boot)]
    low, high = (np.quantile(boot, [0.025, 0.975]) if len(boot) else (np.nan, np.nan))
    return rho, float(low), float(high), len(models), n


def ranking_table(output_dir: Path | str, study: Study | None = None, E: pd.DataFrame | None = None,
                  rows: pd.DataFrame | None = None) -> pd.DataFrame:
    """Per part and measurement set: do the models (learned and baselines) rank as estimators (phase RMSE) as
    they rank by curve error? ``E``: the report's E table (case, model, loss, E), for the main runs; without it
    those parts are left out."""
    study = study or study_for(output_dir)
    rows = collect_estimation(output_dir, study) if rows is None else rows
    if rows.empty:
        return pd.DataFrame(columns=RANKING_COLUMNS)
    subjects = per_subject(rows)
    loso_curves = loso_curve_errors(output_dir, sorted(set(subjects["model"])))
    found = []
    for (part, name), mine in subjects.groupby(["part", "set"], sort=False):
        estimator = mine.pivot_table(index="model", columns="subject", values="phase_rmse_pct")
        if part == "loso":
            curves, label = loso_curves.pivot_table(index="model", columns="subject", values="curve_error"), "LOSO RMSE"
        elif E is not None and len(E):
            case = int(part.removeprefix("case"))
            runs = E[(E["case"] == case) & ((E["loss"] == "proposed") | (E["kind"] != "model"))]
            values = runs.drop_duplicates("model").set_index("model")["E"]
            curves = pd.DataFrame({s: values for s in estimator.columns})
            label = "E"
        else:
            continue
        rho, low, high, n_models, n_subjects = rank_agreement(estimator, curves)
        means = estimator.mean(axis=1)
        best_est = str(means.idxmin()) if len(means) else ""
        curve_means = curves.loc[[m for m in means.index if m in curves.index]].mean(axis=1)
        best_curve = str(curve_means.idxmin()) if len(curve_means) else ""
        found.append({"part": part, "set": name, "curve_error": label, "n_models": n_models,
                      "n_subjects": n_subjects, "rho": rho, "rho_ci_low": low, "rho_ci_high": high,
                      "best_estimator": best_est, "best_curve_model": best_curve,
                      "verdict": ranking_verdict(rho, low, high)})
    return pd.DataFrame(found, columns=RANKING_COLUMNS)


def ranking_verdict(rho: float, low: float, high: float) -> str:
    """In words, from rho's interval: the same ranking, the opposite, or not told apart."""
    if not np.isfinite(rho):
        return "too few models or subjects to rank"
    if np.isfinite(low) and low > 0:
        return "the same ranking (rho's interval above 0)"
    if np.isfinite(high) and high < 0:
        return "the opposite ranking (rho's interval below 0)"
    if not np.isfinite(low):
        return "one subject: no interval"
    return "not told apart from no relation (rho's interval holds 0)"


def summary_line(table: pd.DataFrame, ranking: pd.DataFrame, study: Study) -> str:
    """The results block's line: the held-out people's best learned model and the basis model from the hip
    angle alone (phase RMSE with its interval, kidnap recovery within 3 strides), and the ranking's verdict."""
    if table.empty:
        return ""
    loso = table[(table["part"] == "loso") & (table["set"] == "hip")]
    if loso.empty:
        loso = table[table["set"] == "hip"]
    parts = []
    learned = loso[loso["model"].isin(study.model_names)].sort_values("phase_rmse_pct")
    for row in [*learned.head(1).itertuples(), *loso[loso["model"] == ANCHOR].itertuples()]:
        kidnap = getattr(row, "kidnap_3", np.nan)
        parts.append(f"{row.model} {row.phase_rmse_pct:.1f} % [{row.phase_rmse_pct_ci_low:.1f}, "
                     f"{row.phase_rmse_pct_ci_high:.1f}] of the cycle, kidnap recovery within 3 strides "
                     f"{100 * kidnap:.0f} %")
    text = (f"Online estimation (docs/estimation.md; {loso['part'].iloc[0] if len(loso) else ''}, hip angle and "
            "velocity; 95 % CI over subjects): " + "; ".join(parts) + ".")
    rank = ranking[(ranking["set"] == "hip")] if len(ranking) else ranking
    for row in rank.itertuples():
        text += (f" Ranking as estimators vs {row.curve_error} ({row.part}): rho {row.rho:.2f} "
                 f"[{row.rho_ci_low:.2f}, {row.rho_ci_high:.2f}], {row.verdict}.")
    return text


def trace_frame(output_dir: Path | str, table: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """The figure's walk: trace.csv of the best learned model (lowest phase RMSE, hip set, held-out people where
    they ran) and of the basis model, on the same walk of the same subject."""
    study = study or study_for(output_dir)
    if table.empty:
        return pd.DataFrame()
    hip = table[table["set"] == "hip"] if (table["set"] == "hip").any() else table
    part = "loso" if (hip["part"] == "loso").any() else str(hip["part"].iloc[0])
    mine = hip[hip["part"] == part]
    learned = mine[mine["model"].isin(study.model_names)].sort_values("phase_rmse_pct")
    models = [*learned["model"].head(1), *mine[mine["model"] == ANCHOR]["model"]]
    root = Path(output_dir) / "estimation"
    frames = []
    for model in models:
        folders = sorted((root / "loso" / model).glob("*/trace.csv"))[:1] if part == "loso" else [
            root / part / model / "trace.csv"]
        for path in folders:
            if path.is_file():
                trace = pd.read_csv(path)
                frames.append(trace[trace["set"] == mine["set"].iloc[0]])
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
