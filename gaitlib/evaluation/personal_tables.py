"""Table T10 and figure F8's numbers: personalization per model, method and k (docs/study.md section 15).

Reads ``personal/<model>/errors.csv`` (written by ``gaitlib.study.personalization``) and, for the floor,
both LOSO settings' ``loso/<setting>/<model>/errors.csv`` (together they cover every grid task). Per model,
tasks (``all``; ``trained``: the tasks the population model trained on, Case 1's training tasks;
``not trained``: the others), method and k: the RMSE (mean over each subject's tasks,
joints and draws, then over subjects) with a Student's t 95 % CI over subjects; its ratio to ``population``
with Fieller's paired CI over subjects; the share of (subject, task, joint) cells where it is worse than
``population``; and the method ``recommended`` chose most often.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study
from gaitlib.common.runs import LOSO_BASELINES, LOSO_SETTINGS, read_params, study_for

from .statistics import reduction, seed_mean

T10_COLUMNS = ["model", "tasks", "method", "k", "rmse_deg", "ci_low", "ci_high", "ratio", "ratio_ci_low",
               "ratio_ci_high", "worse_share", "floor_rmse_deg", "n_subjects", "chosen"]
K_ORDER = ("1", "2", "5", "all")
METHOD_ORDER = ("population", "offset", "deviation", "map", "recommended")
TASK_SCOPES = ("all", "trained", "not trained")  # docs/study.md 15: the tasks the population trained on, and the others


def collect_personal(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Every fold's personal/<model>/<subject>/errors.csv (the folds themselves, as for LOSO: a combined
    file edited or deleted by hand never reaches the report)."""
    study = study or study_for(output_dir)
    frames = [pd.read_csv(path) for model in (*study.model_names, *LOSO_BASELINES)
              for path in sorted((Path(output_dir) / "personal" / model).glob("*/errors.csv"))]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _floor(output_dir: Path, model: str, subjects: list[str], tasks: set) -> float:
    """The LOSO floor (the N-1 subjects' mean scored against s) at the scored tasks, mean over subjects."""
    paths = [output_dir / "loso" / setting / model / "errors.csv" for setting in LOSO_SETTINGS]
    frames = [pd.read_csv(path) for path in paths if path.is_file()]
    if not frames:
        return np.nan
    loso = pd.concat(frames, ignore_index=True).drop_duplicates(["subject", "speed", "incline", "joint"])
    loso = loso[loso["subject"].isin(subjects)]
    loso = loso[[(s, i) in tasks for s, i in zip(loso["speed"], loso["incline"])]]
    return float(loso.groupby("subject")["floor_rmse"].mean().mean()) if len(loso) else np.nan


def _chosen(output_dir: Path, model: str, subjects: list[str]) -> dict[str, str]:
    """k -> the method ``recommended`` picked in most folds (ties: listed)."""
    picks: dict[str, list[str]] = {}
    for subject in subjects:
        record = read_params(Path(output_dir) / "personal" / model / subject) or {}
        for k, method in (record.get("recommended") or {}).items():
            picks.setdefault(str(k), []).append(method)
    found = {}
    for k, methods in picks.items():
        counts = pd.Series(methods).value_counts()
        found[k] = "/".join(counts.index[counts == counts.max()])
    return found


def _t10_rows(output_dir: Path, model: str, scope: str, mine: pd.DataFrame, chosen: dict[str, str]) -> list[tuple]:
    """T10's rows of one model at one scope of tasks, per method and k."""
    subjects = sorted(set(mine["subject"]))
    floor = _floor(output_dir, model, subjects, set(zip(mine["speed"], mine["incline"])))
    rows = []
    for (method, k), group in mine.groupby(["method", "k"], sort=False):
        per_subject = group.groupby("subject")[["rmse", "population_rmse"]].mean()
        value = seed_mean(per_subject["rmse"].to_numpy())
        ratio = reduction(per_subject["rmse"].to_numpy(), per_subject["population_rmse"].to_numpy())
        cells = group.groupby(["subject", "speed", "incline", "joint"])[["rmse", "population_rmse"]].mean()
        worse = float((cells["rmse"] > cells["population_rmse"] + 1e-12).mean())
        rows.append((model, scope, method, k, value.value, value.ci_low, value.ci_high, 1 - ratio.value,
                     1 - ratio.ci_high, 1 - ratio.ci_low, worse, floor, len(per_subject),
                     chosen.get(k, "") if method == "recommended" else ""))
    return rows


def t10_table(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """T10 (module docstring); empty when no personalization ran."""
    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    rows_in = collect_personal(output_dir, study)
    if rows_in.empty:
        return pd.DataFrame(columns=T10_COLUMNS)
    rows_in["k"] = rows_in["k"].astype(str)
    if "trained" not in rows_in:
        rows_in["trained"] = np.nan  # written before the split was kept: only 'all' can be shown
    rows = []
    for model, of_model in rows_in.groupby("model", sort=False):
        chosen = _chosen(output_dir, model, sorted(set(of_model["subject"])))
        for scope in TASK_SCOPES:
            mine = of_model if scope == "all" else of_model[of_model["trained"] == (scope == "trained")]
            if len(mine):
                rows += _t10_rows(output_dir, model, scope, mine, chosen)
    table = pd.DataFrame(rows, columns=T10_COLUMNS)
    order = {m: n for n, m in enumerate((*study.model_names, *LOSO_BASELINES))}
    table = table.assign(_m=table["model"].map(order), _k=table["k"].map({k: n for n, k in enumerate(K_ORDER)}),
                         _t=table["method"].map({m: n for n, m in enumerate(METHOD_ORDER)}),
                         _s=table["tasks"].map({s: n for n, s in enumerate(TASK_SCOPES)}))
    return table.sort_values(["_m", "_s", "_k", "_t"]).drop(columns=["_m", "_s", "_k", "_t"]).reset_index(drop=True)


def joint_means(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Per model, method, k and joint: mean RMSE and the population's, over subjects, tasks and draws (for
    the check that no joint is made worse)."""
    rows_in = collect_personal(output_dir, study)
    if rows_in.empty:
        return pd.DataFrame(columns=["model", "method", "k", "joint", "rmse", "population_rmse"])
    rows_in["k"] = rows_in["k"].astype(str)
    return rows_in.groupby(["model", "method", "k", "joint"], sort=False)[["rmse", "population_rmse"]].mean(
        ).reset_index()


def summary_line(table: pd.DataFrame, study: Study) -> str:
    """The results block's line: with 5 strides, the recommended method's ratio to the population (95 % CI over
    subjects) for the best learned model and the basis model, and with 1 stride."""
    if table.empty:
        return ""
    rec = table[(table["method"] == "recommended") & (table["tasks"] == "all")]
    learned = rec[rec["model"].isin(study.model_names) & (rec["k"] == "5")]
    parts = []
    if len(learned):
        best = learned.sort_values("rmse_deg").iloc[0]
        parts.append(_ratio_text(best))
    for name in LOSO_BASELINES:
        row = rec[(rec["model"] == name) & (rec["k"] == "5")]
        if len(row):
            parts.append(_ratio_text(row.iloc[0]))
    one = rec[rec["k"] == "1"]
    worst = float(one["ratio"].max()) if len(one) else np.nan
    return ("Personalization (docs/study.md 15; recommended method, 5 strides at the calibration task; ratio to the "
            "population model, 95 % CI over subjects): " + "; ".join(parts)
            + f". With 1 stride the worst model's ratio is {worst:.2f}.")


def _ratio_text(row) -> str:
    from .labels import label

    return (f"{label(row.model)} {row.rmse_deg:.2f} deg, {row.ratio:.2f} [{row.ratio_ci_low:.2f}, "
            f"{row.ratio_ci_high:.2f}] x population ({row.chosen})")
