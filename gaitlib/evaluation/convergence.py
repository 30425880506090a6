"""How each trained seed's training ended and whether it failed (docs/study.md 16), read from its history.csv and
params.yaml: the convergence table, its one-line summary, and each run's failed seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from gaitlib.common.config import Study
from gaitlib.common.runs import ERRORS_SEEDS, TIMING, read_params

from .failures import NOT_RECORDED, RULES, seed_failures, seed_loss
from .runs_found import ENCODINGS, find_runs


def final_losses(run_folder: Path) -> dict[int, float]:
    """{seed: its last epoch's training loss} from each seed's history.csv (seeds of errors_seeds.csv)."""
    gathered = run_folder / ERRORS_SEEDS
    if not gathered.is_file():
        return {}
    found = {}
    for seed in sorted(set(pd.read_csv(gathered, usecols=["seed"])["seed"])):
        path = run_folder / f"seed{int(seed)}" / "history.csv"
        if path.is_file():
            history = pd.read_csv(path)
            found[int(seed)] = float(history["loss"].iloc[-1]) if len(history) and "loss" in history else np.nan
    return found


CONVERGENCE_FIELDS = ("recipe", "epochs_run", "epoch_cap", "stop_reason", "best_epoch", "wall_s")
# Per seed: whether it failed (docs/study.md 16), by which rule, and the numbers the rule judged it by.
FAILURE_COLUMNS = ["failed", "failed_rule", "best_loss", "noise_floor", "siblings_median", "no_skill_loss",
                   "not_checked"]
FINAL_LOSS_COLUMNS = ["case", "model", "loss", "encoding", "seed", *FAILURE_COLUMNS, "final_loss",
                      *CONVERGENCE_FIELDS]


def _not_checked_text(rules: str) -> str:
    return "; ".join(f"({rule}) {NOT_RECORDED[rule]}" for rule in rules.split(", ") if rule)


def run_final_losses(output_dir: Path | str, study: Study) -> pd.DataFrame:
    """Each trained seed's losses (its history.csv read once) and how its training ended (params.yaml's
    ``convergence``; empty for a seed trained before it was kept), and whether it failed, by which rule, with
    the noise floor, its siblings' median and its run's no-skill loss (docs/study.md 16)."""
    rows = []
    for encoding in ENCODINGS:
        runs = find_runs(output_dir, encoding)
        for run in runs[(runs["kind"] == "model") & ~runs["model"].isin(list(study.ensembles))].itertuples():
            records, seeds = {}, {}
            for seed, loss in final_losses(Path(run.path)).items():
                folder = Path(run.path) / f"seed{seed}"
                record = dict((read_params(folder) or {}).get("convergence") or {})
                if (folder / TIMING).is_file():  # the wall time, kept apart from params.yaml
                    record.update(yaml.safe_load((folder / TIMING).read_text()) or {})
                records[seed] = (loss, record)
                seeds[seed] = seed_loss(record, run.loss, loss)
            for seed, failure in seed_failures(seeds).items():
                loss, record = records[seed]
                rows.append((run.case, run.model, run.loss, encoding, seed, failure.failed, failure.rules,
                             seeds[seed].loss, seeds[seed].floor, failure.siblings_median, seeds[seed].no_skill,
                             _not_checked_text(failure.not_checked), loss,
                             *(record.get(field) for field in CONVERGENCE_FIELDS)))
    return pd.DataFrame(rows, columns=FINAL_LOSS_COLUMNS)


def convergence_summary(final: pd.DataFrame) -> str:
    """One line on how every trained seed's training ended: stop reasons, epochs run, how many failed and by
    which rule, and which rule could not be checked for want of a recorded reference."""
    if final.empty:
        return "no trained seed"
    reasons = final["stop_reason"].fillna("not recorded").value_counts()
    epochs = pd.to_numeric(final["epochs_run"], errors="coerce").dropna()
    text = f"{len(final)} trained seeds; stopped: " + ", ".join(f"{why} {n}" for why, n in reasons.items())
    if len(epochs):
        text += (f"; epochs run: median {int(epochs.median())}, range {int(epochs.min())}-{int(epochs.max())}"
                 f" (cap {', '.join(str(int(c)) for c in sorted(set(final['epoch_cap'].dropna())))})")
    broken = [set(str(rules).split(", ")) for rules in final["failed_rule"].fillna("")]
    by_rule = [f"({rule}) {why}: {n}" for rule, why in RULES.items() if (n := sum(rule in b for b in broken))]
    text += f"; failed: {int(final['failed'].sum())}" + (f" ({'; '.join(by_rule)})" if by_rule else "")
    unchecked = final["not_checked"].fillna("").astype(str)
    for rule, why in NOT_RECORDED.items():
        n = int(unchecked.str.contains(f"({rule})", regex=False).sum())
        if n:
            text += f"; rule ({rule}) not checked for {n} seed(s): {why} (trained before it was kept)"
    return text


def failed_seed_text(row) -> str:
    """One failed seed of ``run_final_losses``' frame, named with the rule it broke and the numbers it broke it by."""
    no_skill = "not recorded" if pd.isna(row.no_skill_loss) else f"{row.no_skill_loss:.3g}"
    return (f"seed {int(row.seed)} (rule {row.failed_rule}: best loss {row.best_loss:.3g}, noise floor "
            f"{row.noise_floor:.3g}, siblings' median {row.siblings_median:.3g}, no-skill loss {no_skill})")


def failed_by_run(final: pd.DataFrame, study: Study) -> dict[tuple, list[int]]:
    """{(case, model, loss): its failed seeds} from ``run_final_losses``' frame (the loss carries '-periodic'
    for the periodic runs); an ensemble's seed fails with its member's (it is never trained)."""
    found: dict[tuple, list[int]] = {}
    for (case, model, loss, encoding), rows in final.groupby(["case", "model", "loss", "encoding"], sort=False):
        suffix = "" if encoding == "linear" else f"-{encoding}"
        found[(case, model, loss + suffix)] = sorted(int(s) for s in rows.loc[rows["failed"].astype(bool), "seed"])
    for name, members in study.ensembles.items():
        for case, model, loss in list(found):
            if model == members[0]:
                seeds = {s for m in members for s in found.get((case, m, loss), [])}
                found[(case, name, loss)] = sorted(seeds)
    return found
