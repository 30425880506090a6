"""The leave-one-subject-out table (docs/study.md 13): per setting, model and joint, the RMSE against the held-out
subjects beside the floor, how the folds were made and which of them failed."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from gaitlib.common.config import Study, load_study
from gaitlib.common.runs import (
    LOSO_BASELINES,
    LOSO_SETTINGS,
    PROPOSED,
    combine_loso,
    loso_dir,
    read_params,
    study_for,
)

from .failures import SeedLoss, seed_failures, seed_loss
from .row_order import model_order, rank_in
from .runs_found import how_made
from .statistics import reduction, seed_mean

LOSO_TABLE_COLUMNS = ["setting", "model", "joint", "rmse_deg", "ci_low", "ci_high", "floor_rmse_deg", "ratio",
                      "ratio_ci_low", "ratio_ci_high", "max_abs_deg", "n_subjects", "n_seeds", "made_with",
                      "failed_folds"]


def rebuild_loso(output_dir: Path | str, study: Study) -> list[Path]:
    """Every combined loso/<setting>/<model>/errors.csv rebuilt from its folds (the report's first step)."""
    written = []
    for setting in LOSO_SETTINGS:
        for model in (*study.model_names, *LOSO_BASELINES):
            if loso_dir(output_dir, setting, model).is_dir():
                path = combine_loso(output_dir, setting, model)
                written += [path] if path is not None else []
    return written


def loso_made(output_dir: Path | str, setting: str, model: str, subjects: list[str]) -> str:
    """How a model's LOSO folds were made: the profile they share (a baseline: '-'), or 'not comparable
    (<fields>)' when its folds were made with different profiles, settings or code."""
    folder_name = next((k for k, v in LOSO_SETTINGS.items() if v == setting), setting)
    records = [read_params(loso_dir(output_dir, folder_name, model) / subject) or {}
               for subject in subjects]
    records = [r for r in records if r]
    if not records:
        return "?"
    made = [how_made(r) for r in records]
    differs = [f for f in ("profile", "training", "code") if any(m[f] != made[0][f] for m in made[1:])]
    if differs:
        return f"not comparable ({', '.join(differs)})"
    profile, training = made[0]["profile"], made[0]["training"] or {}
    if profile is None:
        return "-"
    try:
        from gaitlib.common.config import load_profile

        main = load_profile(str(profile), load_study()).main.training
    except (ValueError, OSError):  # a profile that is no longer in params/: its name alone
        return str(profile)
    smaller = [f"{training[k]} {k.replace('_', ' ')}" for k in ("epochs",) if k in training and training[k] != main[k]]
    return f"{profile}, {', '.join(smaller)} (main runs {main['epochs']})" if smaller else str(profile)


def loso_failed(output_dir: Path | str, setting: str, model: str, subjects: list[str]) -> dict[str, str]:
    """{held-out subject: the rules broken} for the folds of this model that failed (docs/study.md 16's rule, the
    siblings being the other folds at the same seed); an ensemble's fold fails with a member's. From each
    fold's params.yaml ``convergence``; {} when not recorded."""
    folder_name = next((k for k, v in LOSO_SETTINGS.items() if v == setting), setting)
    seeds: dict[tuple[str, int], dict[str, SeedLoss]] = {}  # (member, seed) -> {subject: its losses}
    for subject in subjects:
        record = (read_params(loso_dir(output_dir, folder_name, model) / subject) or {}).get("convergence") or {}
        for seed, entry in record.items():
            members = entry if "final_loss" not in entry else {model: entry}
            for member, fields in members.items():
                seeds.setdefault((member, int(seed)), {})[subject] = seed_loss(fields, PROPOSED)  # LOSO: proposed
    found: dict[str, set[str]] = {}
    for by_subject in seeds.values():
        for subject, failure in seed_failures(by_subject).items():
            if failure.failed:
                found.setdefault(subject, set()).update(failure.rules.split(", "))
    return {subject: ", ".join(sorted(rules)) for subject, rules in sorted(found.items())}


def loso_budget_note(table: pd.DataFrame) -> str:
    """'' when every LOSO fold trained as the main runs did; else the sentence every LOSO table, caption, figure
    and summary line carries (docs/study.md 13: a smaller budget must say so wherever a LOSO number is shown)."""
    made = sorted({str(m) for m in table.get("made_with", pd.Series(dtype=str)) if "(main runs" in str(m)})
    if not made:
        return ""
    return ("LOSO's learned models trained with a smaller budget than the main runs (" + "; ".join(made)
            + "): their distance to the floor is partly undertraining")


def collect_loso(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Every loso/<setting>/<model>/errors.csv present, with columns setting and model added."""
    study = study or study_for(output_dir)
    frames = []
    for setting, name in LOSO_SETTINGS.items():
        for model in (*study.model_names, *LOSO_BASELINES):
            path = loso_dir(output_dir, setting, model) / "errors.csv"
            if path.is_file():
                frames.append(pd.read_csv(path).assign(setting=name, model=model))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["setting", "model"])


def loso_table(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """Per setting, model and joint (and 'all': the mean over joints): the mean over held-out subjects of
    their RMSE (over tasks and seeds) with a Student's t 95 % CI over subjects, the floor's RMSE, and the
    ratio of the two means with Fieller's paired CI over subjects (docs/study.md 13)."""
    study = study or study_for(output_dir)
    rows_in = collect_loso(output_dir, study)
    rows = []
    if rows_in.empty:
        return pd.DataFrame(columns=LOSO_TABLE_COLUMNS)
    both = pd.concat([rows_in, rows_in.assign(joint="all")], ignore_index=True)
    made, failed = {}, {}
    for (setting, model), group in rows_in.groupby(["setting", "model"], sort=False):
        made[setting, model] = loso_made(output_dir, setting, model, sorted(set(group["subject"])))
        folds = loso_failed(output_dir, setting, model, sorted(set(group["subject"])))
        failed[setting, model] = ", ".join(f"{subject} (rule {rules})" for subject, rules in folds.items())
    for (setting, model, joint), group in both.groupby(["setting", "model", "joint"], sort=False):
        per_subject = group.groupby("subject")[["rmse", "floor_rmse"]].mean()
        model_rmse = seed_mean(per_subject["rmse"].to_numpy())
        ratio = reduction(per_subject["rmse"].to_numpy(), per_subject["floor_rmse"].to_numpy())
        rows.append((setting, model, joint, model_rmse.value, model_rmse.ci_low, model_rmse.ci_high,
                     float(per_subject["floor_rmse"].mean()), 1 - ratio.value, 1 - ratio.ci_high, 1 - ratio.ci_low,
                     float(group["max_abs"].max()), len(per_subject), int(group["seed"].nunique()),
                     made[setting, model], failed[setting, model]))
    table = pd.DataFrame(rows, columns=LOSO_TABLE_COLUMNS)
    table = table.assign(rank=rank_in(table["model"], model_order(study)),
                         joint_rank=rank_in(table["joint"], [*study.joints, "all"]))
    return table.sort_values(["setting", "rank", "joint_rank"]).drop(columns=["rank", "joint_rank"]).reset_index(
        drop=True)
