"""The paper's tables T3-T8 (docs/study.md section 7), over seeds (section 12), from the files runs leave behind.

Every table is a tidy DataFrame (one row per observation); T3/T4 also come wide
(rows: tasks with their split; columns: model x joint), as the paper prints them.
A learned model's numbers are means over its seeds (``errors_seeds.csv``) with the seed
SD, and the summaries carry a 95 % bootstrap CI over seeds and ``n_seeds``; a baseline is
deterministic, one run, so its CI is empty and ``n_seeds`` is 1. Models appear with the
proposed loss; the baselines (basis, fsm, interp) appear as rows of T3-T7 with loss ''.
Whatever runs are missing are simply absent, and ``missing_runs`` names them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from gaitlib.baselines import BASELINE_NAMES
from gaitlib.common.config import Study, list_cases, load_study, task_key
from gaitlib.common.runs import (
    ERRORS_SEEDS,
    LOSO_BASELINES,
    LOSO_SETTINGS,
    PROPOSED,
    DataSource,
    baseline_dir,
    combine_loso,
    data_source,
    loso_dir,
    parse_run_folder,
    read_params,
    run_dir,
    study_for,
    study_runs,
)
from gaitlib.common.validation import PARALLELISM_SETTINGS

from .failures import NOT_RECORDED, RULES, SeedLoss, seed_failures, seed_loss
from .labels import synthetic_label
from .metrics import ERROR_COLUMNS
from .statistics import (
    MIN_SEEDS,
    NOT_COMPARABLE,
    Interval,
    mean_reduction,
    paired_verdict,
    probability_of_improvement,
    reduction,
    seed_mean,
    seed_sd,
    verdict_in_range,
)

BASELINES = BASELINE_NAMES
LEVEL_TASK = (1.0, 0.0)  # the paper's T7 and F3/F4 task: 1.0 m/s, 0 deg
STAT_COLUMNS = ["mean_train", "max_train", "mean_test", "max_test"]
RUN_COLUMNS = ["case", "model", "loss", "kind", "path"]
COLLECTED_COLUMNS = ["case", "model", "loss", "kind", "seed", *ERROR_COLUMNS]
KEYS = ["case", "model", "loss", "kind"]
CI_COLUMNS = ["ci_low", "ci_high", "n_seeds"]
E_COLUMNS = [*KEYS, "E", "sd", *CI_COLUMNS, "n_failed"]
WITHOUT_FAILED = "_without_failed"  # the suffix of a statistic or verdict made again without the failed seeds
COMPARISON_COLUMNS = ["case", "a", "b", "reduction", "ci_low", "ci_high", "p_improvement", "n_seeds", "comparable",
                      "n_failed", "failed_seeds", *(f"{c}{WITHOUT_FAILED}" for c in (
                          "reduction", "ci_low", "ci_high", "p_improvement", "n_seeds")),
                      "direction_all", f"direction{WITHOUT_FAILED}", "direction"]
LEARNED_MEAN = "learned models (mean)"
SHARED_CASES = "2 vs 1 (shared test tasks)"  # claim 5's "case"
SEEDS_NOTE = ("Learned models: means over seeds; 95 % CIs by bootstrap over seeds (training randomness on "
              "fixed data); baselines are deterministic (one run, no CI)")
# Paper numbering: (per-task g table, summary table) per case.
TABLE_IDS = {1: ("T3", "T5"), 2: ("T4", "T6")}
ENCODINGS = ("linear", "periodic")  # the phase encodings of docs/study.md 14


def _visible_dirs(folder: Path) -> list[Path]:
    """Sub-folders, skipping hidden ones: Staging writes '.<name>.tmp-*' scratch folders beside the real ones."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))


def _case_dirs(folder: Path) -> list[tuple[int, Path]]:
    found = []
    for path in _visible_dirs(folder):
        number = path.name.removeprefix("case")
        if path.name.startswith("case") and number.isdigit():
            found.append((int(number), path))
    return sorted(found)


def find_runs(output_dir: Path | str, encoding: str = "linear", fresh: bool = True) -> pd.DataFrame:
    """Every run and baseline folder present: case, model, loss, kind ('model'/'baseline'), path.

    A model run's path is its ``runs/case<k>/<model>-<loss>/`` folder, which holds its seeds.
    ``encoding``: the phase encoding of the model runs listed ('periodic': the ``-periodic``
    ablation of docs/study.md 14); baselines are listed with either. ``fresh``: leave out, with a warning, a model
    run whose errors_seeds.csv disagrees with its seed folders (a later run replaced some seeds but did not
    finish), so that no table or figure reads it."""
    output_dir = Path(output_dir)
    rows = []
    for case, case_path in _case_dirs(output_dir / "runs"):
        for run in _visible_dirs(case_path):
            parsed = parse_run_folder(run.name)
            if parsed is not None and parsed[2] == encoding:
                if fresh and _is_stale(run):
                    continue
                rows.append((case, parsed[0], parsed[1], "model", run))
    for case, case_path in _case_dirs(output_dir / "baselines"):
        for run in _visible_dirs(case_path):
            rows.append((case, run.name, "", "baseline", run))
    return pd.DataFrame(rows, columns=RUN_COLUMNS)


def model_order(study: Study) -> list[str]:
    """Models in the study's order, then the baselines: the row order of every table."""
    return [*study.model_names, *BASELINES]


def _rank(values: pd.Series, order: list[str]) -> pd.Series:
    """Position in ``order``; unknown names go last, alphabetically among themselves."""
    positions = {name: k for k, name in enumerate(order)}
    return values.map(lambda v: (positions.get(v, len(order)), str(v)))


def _sorted(frame: pd.DataFrame, study: Study) -> pd.DataFrame:
    keys = {"model": model_order(study), "loss": list(study.losses), "joint": list(study.joints)}
    by = [c for c in ["case", "model", "loss", "seed", "speed", "incline", "split", "joint"] if c in frame.columns]

    def key(column: pd.Series) -> pd.Series:
        return _rank(column, keys[column.name]) if column.name in keys else column

    return frame.sort_values(by, key=key, kind="stable").reset_index(drop=True)


def read_errors(path: Path | str, with_seed: bool = False) -> pd.DataFrame:
    """One errors.csv (or errors_seeds.csv, ``with_seed``), checked for the contract's columns."""
    frame = pd.read_csv(path)
    columns = [*ERROR_COLUMNS, "seed"] if with_seed else ERROR_COLUMNS
    missing = set(columns) - set(frame.columns)
    if missing:
        raise ValueError(f"{path}: lacks columns {sorted(missing)} (expected {columns})")
    return frame[columns]


def stale_seeds(run_folder: Path, gathered: pd.DataFrame) -> list[int]:
    """Seeds whose own ``seed<s>/errors.csv`` is missing or differs from their rows in errors_seeds.csv."""
    stale = []
    for seed, rows in gathered.groupby("seed", sort=True):
        path = run_folder / f"seed{int(seed)}" / "errors.csv"
        own = pd.read_csv(path) if path.is_file() else None
        if own is None or len(own) != len(rows) or not np.array_equal(own["g"].to_numpy(), rows["g"].to_numpy()):
            stale.append(int(seed))
    return stale


def _is_stale(run_folder: Path) -> bool:
    path = run_folder / ERRORS_SEEDS
    if not path.is_file():
        return False
    stale = stale_seeds(run_folder, read_errors(path, with_seed=True))
    if stale:
        print(f"warning: {path} disagrees with seed folder(s) {stale}; run left out as stale")
    return bool(stale)


def collect_errors(output_dir: Path | str, study: Study | None = None, encoding: str = "linear") -> pd.DataFrame:
    """All results under output_dir, one row per seed, task and joint: case, model, loss, kind, seed,
    speed, incline, split, joint, g. Models from their ``errors_seeds.csv``; baselines from their
    ``errors.csv`` with seed NaN (deterministic)."""
    study = study or study_for(output_dir)
    frames = []
    for run in find_runs(output_dir, encoding).itertuples():
        if run.kind == "model":
            path = Path(run.path) / ERRORS_SEEDS
            if path.is_file():
                gathered = read_errors(path, with_seed=True)
                frames.append(gathered.assign(case=run.case, model=run.model, loss=run.loss, kind=run.kind))
        else:
            path = Path(run.path) / "errors.csv"
            if path.is_file():
                frames.append(read_errors(path).assign(case=run.case, model=run.model, loss=run.loss,
                                                       kind=run.kind, seed=np.nan))
    if not frames:
        return pd.DataFrame(columns=COLLECTED_COLUMNS)
    return _sorted(pd.concat(frames, ignore_index=True)[COLLECTED_COLUMNS], study)


# ---------------------------------------------------------------- how each run was made (like with like)

MADE_FIELDS = ("profile", "training", "code", "targets")  # what two learned runs must share to be compared


def _made(params: dict) -> dict:
    """The fields of MADE_FIELDS from one seed's (or baseline's) params.yaml; absent ones are None."""
    training = params.get("training")
    if isinstance(training, dict):
        training = {k: v for k, v in training.items() if k not in PARALLELISM_SETTINGS}
    return {"profile": params.get("profile"), "training": training, "code": params.get("gaitlib_source"),
            "targets": params.get("targets_sha256")}


def run_settings(output_dir: Path | str, encoding: str = "linear") -> dict[tuple, dict]:
    """{(case, model, loss): how the run was made} from its seeds' params.yaml (a baseline's own): the profile,
    the training settings (without parallelism), the code digest of its stage and the targets' sha256. A run
    whose seeds disagree gets the field ``mixed`` naming what differs between them."""
    found: dict[tuple, dict] = {}
    for run in find_runs(output_dir, encoding).itertuples():
        key = (run.case, run.model, run.loss if encoding == "linear" else f"{run.loss}-{encoding}")
        if run.kind == "baseline":
            if encoding != "linear":
                continue
            params = read_params(run.path)
            found[key] = {**dict.fromkeys(MADE_FIELDS), "targets": (params or {}).get("targets_sha256"),
                          "kind": "baseline"}
            continue
        gathered = Path(run.path) / ERRORS_SEEDS
        if not gathered.is_file():
            continue
        seeds = sorted(set(pd.read_csv(gathered, usecols=["seed"])["seed"]))
        made = [_made(read_params(Path(run.path) / f"seed{int(s)}") or {}) for s in seeds]
        if not made:
            continue
        mixed = [f for f in MADE_FIELDS if any(m[f] != made[0][f] for m in made[1:])]
        found[key] = {**made[0], "kind": "model", "mixed": ", ".join(mixed)}
    return found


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
                if (folder / "timing.yaml").is_file():  # the wall time, kept apart from params.yaml
                    record.update(yaml.safe_load((folder / "timing.yaml").read_text()) or {})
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


def made_differently(settings: dict[tuple, dict], keys: list[tuple]) -> str:
    """The fields in which the runs ``keys`` were made differently ('' when alike, or when a run's record is
    unknown); learned runs are held to every field, a baseline only to the targets."""
    records = [settings[k] for k in keys if k in settings]
    fields = [r["mixed"] for r in records if r.get("mixed")]
    learned = [r for r in records if r.get("kind") == "model"]
    for field in MADE_FIELDS:
        among = learned if field != "targets" else records
        values = {repr(r[field]) for r in among if r.get(field) is not None}
        if len(values) > 1:
            fields.append(field)
    return ", ".join(dict.fromkeys(f for part in fields for f in part.split(", ")))


def expected_runs(study: Study | None = None) -> pd.DataFrame:
    """What the full study runs: every model with the proposed loss, DNN with every loss, every baseline; each case."""
    study = study or load_study()
    rows = []
    for case in list_cases(study):
        rows += [(case, model, loss, "model") for _, model, loss in study_runs(study, [case])]
        rows += [(case, name, "", "baseline") for name in BASELINES]
    return pd.DataFrame(rows, columns=RUN_COLUMNS[:-1])


def run_label(case: int, model: str, loss: str, kind: str) -> str:
    """A run's folder relative to output_dir, e.g. runs/case1/dnn-proposed."""
    folder = baseline_dir("", case, model) if kind == "baseline" else run_dir("", case, model, loss)
    return folder.as_posix()


def missing_runs(errors: pd.DataFrame, study: Study | None = None) -> list[str]:
    """Expected run folders with no results in ``errors`` (``collect_errors``'), as paths relative to output_dir."""
    have = set(zip(errors["case"], errors["model"], errors["loss"]))
    return [run_label(*row) for row in expected_runs(study).itertuples(index=False)
            if (row.case, row.model, row.loss) not in have]


def _paper_rows(errors: pd.DataFrame, case: int | None = None) -> pd.DataFrame:
    """The rows T3-T7 show: models with the proposed loss, and the baselines."""
    rows = errors[(errors["kind"] == "baseline") | (errors["loss"] == PROPOSED)]
    return rows if case is None else rows[rows["case"] == case]


def _over_seeds(rows: pd.DataFrame, by: list[str], value: str) -> pd.DataFrame:
    """Mean, SD (ddof=1; NaN for one seed) and count over seeds of ``value`` per ``by``."""
    grouped = rows.groupby(by, sort=False, dropna=False)[value]
    stats = grouped.agg(["mean", "std", "size"]).reset_index()
    return stats.rename(columns={"mean": value, "std": f"{value}_sd", "size": "n_seeds"})


def g_table(errors: pd.DataFrame, case: int, study: Study | None = None) -> pd.DataFrame:
    """T3/T4 tidy: per-task g, mean over seeds with its SD, for every model (proposed loss) and
    baseline and joint, in one case."""
    study = study or load_study()
    rows = _paper_rows(errors, case)
    by = ["case", "speed", "incline", "split", "model", "kind", "joint"]
    if rows.empty:
        return pd.DataFrame(columns=[*by, "g", "g_sd", "n_seeds"])
    return _sorted(_over_seeds(rows, by, "g"), study)


def g_table_wide(tidy: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T3/T4 as the paper prints them: index (speed, incline, split), columns (model, joint); g is the
    mean over seeds."""
    study = study or load_study()
    if tidy.empty:
        return pd.DataFrame(index=pd.MultiIndex.from_tuples([], names=["speed", "incline", "split"]),
                            columns=pd.MultiIndex.from_tuples([], names=["model", "joint"]))
    wide = tidy.pivot_table(index=["speed", "incline", "split"], columns=["model", "joint"], values="g",
                            aggfunc="first")
    models = [m for m in model_order(study) if m in set(tidy["model"])]
    models += sorted(set(tidy["model"]) - set(models))
    joints = [j for j in study.joints if j in set(tidy["joint"])]
    return wide.reindex(columns=pd.MultiIndex.from_product([models, joints], names=["model", "joint"]))


def flat_columns(wide: pd.DataFrame) -> pd.DataFrame:
    """A wide table with 'model/joint' column names and its index as columns, for CSV and Markdown."""
    flat = wide.copy()
    flat.columns = [f"{model}/{joint}" for model, joint in flat.columns]
    return flat.reset_index()


def _per_seed_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean and max of g over train and over test tasks per run, seed and joint."""
    keys = [*KEYS, "seed", "joint"]
    stats = rows.groupby([*keys, "split"], sort=False, dropna=False)["g"].agg(["mean", "max"]).unstack("split")
    stats.columns = [f"{stat}_{split}" for stat, split in stats.columns]
    return stats.reindex(columns=STAT_COLUMNS).reset_index()


def _interval_columns(values: pd.Series) -> pd.Series:
    interval = seed_mean(values.dropna().to_numpy())
    return pd.Series({"ci_low": interval.ci_low, "ci_high": interval.ci_high, "n_seeds": interval.n_seeds})


def _summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per run and joint: the seed means of mean/max g over train and test tasks, the seed SD of
    mean_test, and the 95 % CI over seeds of mean_test (the column the claims use)."""
    keys = [*KEYS, "joint"]
    per_seed = _per_seed_summary(rows)
    grouped = per_seed.groupby(keys, sort=False, dropna=False)
    means = grouped[STAT_COLUMNS].mean()
    means["sd_test"] = grouped["mean_test"].std()
    intervals = grouped["mean_test"].apply(_interval_columns).unstack()
    out = means.join(intervals).reset_index()
    out["n_seeds"] = out["n_seeds"].astype(int)
    return out


def summary_table(errors: pd.DataFrame, case: int, study: Study | None = None) -> pd.DataFrame:
    """T5/T6: mean and max of g over train and over test tasks (means over seeds), with the seed SD and
    95 % CI of mean_test, per model (proposed loss) / baseline and joint."""
    study = study or load_study()
    rows = _paper_rows(errors, case)
    if rows.empty:
        return pd.DataFrame(columns=["case", "model", "kind", "joint", *STAT_COLUMNS, "sd_test", *CI_COLUMNS])
    return _sorted(_summary(rows), study).drop(columns="loss")


def level_walking_table(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T7: g at 1.0 m/s, 0 deg per model (proposed loss) / baseline and joint (mean over seeds), one
    g (and split) column per case."""
    study = study or load_study()
    rows = _paper_rows(errors)
    at_task = [task_key(s, i) == task_key(*LEVEL_TASK) for s, i in zip(rows["speed"], rows["incline"])]
    rows = rows[np.asarray(at_task, dtype=bool)]
    if rows.empty:
        return pd.DataFrame(columns=["model", "kind", "joint"])
    rows = _over_seeds(rows, ["case", "model", "kind", "joint", "split"], "g")
    wide = rows.pivot_table(index=["model", "kind", "joint"], columns="case", values=["g", "split"],
                            aggfunc="first")
    wide.columns = [f"{value}_case{case}" for value, case in wide.columns]
    cases = sorted(set(rows["case"]))
    wide = wide.reindex(columns=[f"{v}_case{c}" for c in cases for v in ("split", "g")]).reset_index()
    return _sorted(wide, study)


def loss_ablation_table(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T8: DNN with each loss (proposed, mae, mse): mean and max of g over train and test tasks (means over
    seeds), with the 95 % CI of mean_test, per case and joint."""
    study = study or load_study()
    rows = errors[(errors["kind"] == "model") & (errors["model"] == "dnn")]
    if rows.empty:
        return pd.DataFrame(columns=["case", "model", "loss", "joint", *STAT_COLUMNS, "sd_test", *CI_COLUMNS])
    return _sorted(_summary(rows), study).drop(columns="kind")


# ---------------------------------------------------------------- E over seeds, and comparisons

def seed_errors(errors: pd.DataFrame, tasks: list | None = None) -> pd.DataFrame:
    """E per run and seed (docs/study.md section 12): the mean over test tasks of g, averaged over the joints.
    ``tasks`` restricts the test tasks (claim 5 uses the tasks both cases test)."""
    rows = errors[errors["split"] == "test"]
    if tasks is not None:
        wanted = {task_key(*t) for t in tasks}
        keep = [task_key(s, i) in wanted for s, i in zip(rows["speed"], rows["incline"])]
        rows = rows[np.asarray(keep, dtype=bool)]
    if rows.empty:
        return pd.DataFrame(columns=[*KEYS, "seed", "E"])
    per_joint = rows.groupby([*KEYS, "seed", "joint"], sort=False, dropna=False)["g"].mean()
    return per_joint.groupby([*KEYS, "seed"], sort=False, dropna=False).mean().rename("E").reset_index()


def E_by_run(errors: pd.DataFrame, tasks: list | None = None) -> dict[tuple, pd.Series]:
    """{(case, model, loss): E per seed, indexed by seed}; a baseline's Series has one value."""
    per_seed = seed_errors(errors, tasks)
    return {key: group.set_index("seed")["E"].sort_index()
            for key, group in per_seed.groupby(["case", "model", "loss"], sort=False)}


def error_table(errors: pd.DataFrame, study: Study | None = None, failed: dict[tuple, list[int]] | None = None,
                suffix: str = "") -> pd.DataFrame:
    """Per run: E (the mean over seeds), the seed SD and the 95 % bootstrap CI of the mean, n_seeds, and how
    many of those seeds failed (``failed``: ``failed_by_run``'s; ``suffix``: its loss suffix, '-periodic')."""
    study = study or load_study()
    failed = failed or {}
    per_seed = seed_errors(errors)
    rows = []
    for key, group in per_seed.groupby(KEYS, sort=False, dropna=False):
        interval = seed_mean(group["E"].to_numpy())
        bad = set(failed.get((key[0], key[1], f"{key[2]}{suffix}"), [])) & set(group["seed"].dropna().astype(int))
        rows.append((*key, interval.value, seed_sd(group["E"].to_numpy()), interval.ci_low, interval.ci_high,
                     interval.n_seeds, len(bad)))
    return _sorted(pd.DataFrame(rows, columns=E_COLUMNS), study)


def run_name(model: str, loss: str) -> str:
    """'lstm-proposed' for a learned run, 'basis' for a baseline (loss '')."""
    return f"{model}-{loss}" if loss else model


def paired(a: pd.Series, b: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """The two runs' E on the seeds they share; a baseline (one deterministic run) pairs with every seed."""
    if a.index.isna().all() or b.index.isna().all():
        return a.to_numpy(), b.to_numpy()
    common = a.index.intersection(b.index)
    return a.loc[common].to_numpy(), b.loc[common].to_numpy()


def compare(a: pd.Series | np.ndarray, b: pd.Series) -> tuple[Interval, float]:
    """Reduction of A vs B with its paired CI, and the probability of improvement."""
    if isinstance(a, np.ndarray):  # (models, seeds) already aligned with b
        return mean_reduction(a, b.to_numpy()), probability_of_improvement(a.mean(axis=0), b.to_numpy())
    x, y = paired(a, b)
    return reduction(x, y), probability_of_improvement(x, y)


def shared_test_tasks(study: Study, cases: tuple[int, int] = (1, 2)) -> list:
    """The test tasks both cases share (claim 5): 11 for Case 1 and Case 2 on the Embry grid, 5 on 3 x 5."""
    from gaitlib.common.config import load_case

    train = [set(load_case(c, study)) for c in cases]
    return [t for t in study.tasks if all(t not in tr for tr in train)]


def learned_matrix(E: dict, case: int, models: list[str]) -> tuple[np.ndarray, list[str]] | None:
    """(models, seeds) E of the learned models (proposed loss) on their common seeds, for the mean over models."""
    series = [E[(case, m, PROPOSED)] for m in models if (case, m, PROPOSED) in E]
    if not series:
        return None
    common = series[0].index
    for s in series[1:]:
        common = common.intersection(s.index)
    if not len(common):
        return None
    return np.vstack([s.loc[common].to_numpy() for s in series]), list(common)


@dataclass(frozen=True)
class Comparison:
    """One comparison A vs B (docs/study.md 12), made on all seeds and again on the seed indices that failed in none
    of its runs (docs/study.md 16)."""

    interval: Interval                  # r = 1 - E_A / E_B on all seeds, with its paired 95 % CI
    p_improvement: float                # P(E_A < E_B) over all seed pairs
    differs: str = ""                   # the fields in which the runs were made differently: then no verdict
    failed: tuple[str, ...] = ()        # the failed seeds the all-seed comparison uses ('case1 dnn-mae seed 3')
    kept: Interval | None = None        # r without them (None: no failed seed, the same as ``interval``)
    kept_p_improvement: float = np.nan

    @property
    def n_failed(self) -> int:
        return len(self.failed)

    @property
    def without_failed(self) -> tuple[Interval, float]:
        """r and P(E_A < E_B) on the seeds that did not fail."""
        return (self.interval, self.p_improvement) if self.kept is None else (self.kept, self.kept_p_improvement)

    def verdicts(self, low: float = 0.0, high: float = np.inf, open_low: bool = True) -> tuple[str, str, str]:
        """(the verdict, on all seeds, without the failed seeds) of 'r in [low, high]' (docs/study.md 12 and 16)."""
        if self.differs:
            made = f"{NOT_COMPARABLE} ({self.differs})"
            return made, made, made
        on_all = verdict_in_range(self.interval, low, high, open_low)
        kept = self.without_failed[0]
        # No seed left without the failed ones: the run exists, its result is undecided, not missing.
        without = "inconclusive" if kept.n_seeds == 0 < self.interval.n_seeds else verdict_in_range(
            kept, low, high, open_low)
        return paired_verdict(on_all, without), on_all, without


Compared = dict[tuple, Comparison]


def _without(series: pd.Series, seeds: set[int]) -> pd.Series:
    """A run's E per seed less ``seeds``; a baseline (one deterministic run, no seed) as it is."""
    return series[~series.index.isin(list(seeds))] if len(seeds) else series


def _mean_of_runs(series: list[pd.Series]) -> pd.Series:
    """The mean E over several runs per seed, on the seeds they all have."""
    common = series[0].index
    for other in series[1:]:
        common = common.intersection(other.index)
    return pd.Series(np.vstack([s.loc[common].to_numpy() for s in series]).mean(axis=0), index=common)


def _seeds_used(a: pd.Series, b: pd.Series) -> set[int]:
    """The seed indices a paired comparison of A and B uses (``paired``'s)."""
    if a.index.isna().all():
        return {int(s) for s in b.index}
    if b.index.isna().all():
        return {int(s) for s in a.index}
    return {int(s) for s in a.index.intersection(b.index)}


def compare_pairs(errors: pd.DataFrame, study: Study | None = None, settings: dict[tuple, dict] | None = None,
                  periodic: pd.DataFrame | None = None, failed: dict[tuple, list[int]] | None = None
                  ) -> Compared:
    """The one list of comparisons the study makes, each computed once: {(case, a, b): ``Comparison``}, in the
    order of comparisons.csv. The claims read their pairs from it: every learned model against the DNN
    (claim 1) and LSTM+GRU against the others (claim 2); every learned model and their mean against each
    baseline (claim 3); the DNN's losses (claim 4); Case 2 vs Case 1 on their shared test tasks (claim 5);
    and, with ``periodic`` (``collect_errors(..., encoding='periodic')``), each learned model's periodic phase
    encoding against its linear one, paired on their common seeds (docs/study.md 14). Each names the fields in
    which its runs were made differently (``settings``: ``run_settings``): such a pair is ``not comparable``
    and gets no verdict. Each is made on all seeds and again without every seed index that failed in any of
    its runs (``failed``: ``failed_by_run``), the failed seeds it uses named (docs/study.md 16)."""
    study = study or load_study()
    settings, failed = settings or {}, failed or {}
    E = E_by_run(errors)
    compared: Compared = {}

    def put(key: tuple, runs: list[tuple], a: pd.Series | list[pd.Series], b: pd.Series) -> None:
        a = _mean_of_runs(a) if isinstance(a, list) else a
        used = _seeds_used(a, b)
        named = [(f"case{case_} {run_name(model, loss)} seed {seed}", seed) for case_, model, loss in runs
                 for seed in failed.get((case_, model, loss), []) if seed in used]
        interval, p = compare(a, b)
        bad = {seed for _, seed in named}
        kept = compare(_without(a, bad), _without(b, bad)) if bad else (None, np.nan)
        compared[key] = Comparison(interval, p, made_differently(settings, runs), tuple(n for n, _ in named), *kept)

    models = list(study.model_names)
    cases = sorted({key[0] for key in E})
    for case in cases:
        have = [m for m in models if (case, m, PROPOSED) in E]
        pairs = [(m, "dnn") for m in have if m != "dnn"]                            # against the DNN (claim 1)
        pairs += [("lstm_gru", m) for m in have if m not in ("lstm_gru", "dnn")]    # claim 2
        for a, b in pairs:
            if (case, b, PROPOSED) in E and (case, a, PROPOSED) in E:
                put((case, run_name(a, PROPOSED), run_name(b, PROPOSED)), [(case, a, PROPOSED), (case, b, PROPOSED)],
                    E[(case, a, PROPOSED)], E[(case, b, PROPOSED)])
        for baseline in BASELINES:                                                  # claim 3, and each model
            if (case, baseline, "") not in E:
                continue
            for m in have:
                put((case, run_name(m, PROPOSED), baseline), [(case, m, PROPOSED), (case, baseline, "")],
                    E[(case, m, PROPOSED)], E[(case, baseline, "")])
            if learned_matrix(E, case, have) is not None:
                put((case, LEARNED_MEAN, baseline), [*((case, m, PROPOSED) for m in have), (case, baseline, "")],
                    [E[(case, m, PROPOSED)] for m in have], E[(case, baseline, "")])
        for a, b in ((PROPOSED, "mae"), (PROPOSED, "mse"), ("mae", "mse")):         # claim 4
            if (case, "dnn", a) in E and (case, "dnn", b) in E:
                put((case, run_name("dnn", a), run_name("dnn", b)), [(case, "dnn", a), (case, "dnn", b)],
                    E[(case, "dnn", a)], E[(case, "dnn", b)])
    E_periodic = E_by_run(periodic) if periodic is not None and len(periodic) else {}
    for case in cases:                                                              # the periodic ablation
        for m in models:
            if (case, m, PROPOSED) in E and (case, m, PROPOSED) in E_periodic:
                put((case, f"{run_name(m, PROPOSED)}-periodic", run_name(m, PROPOSED)),
                    [(case, m, f"{PROPOSED}-periodic"), (case, m, PROPOSED)],
                    E_periodic[(case, m, PROPOSED)], E[(case, m, PROPOSED)])
    shared = E_by_run(errors, shared_test_tasks(study)) if {1, 2} <= set(cases) else {}
    for m in models:                                                                # claim 5
        if (2, m, PROPOSED) in shared and (1, m, PROPOSED) in shared:
            put((SHARED_CASES, f"case2 {run_name(m, PROPOSED)}", f"case1 {run_name(m, PROPOSED)}"),
                [(2, m, PROPOSED), (1, m, PROPOSED)], shared[(2, m, PROPOSED)], shared[(1, m, PROPOSED)])
    return compared


def comparisons_table(compared: Compared) -> pd.DataFrame:
    """tables/comparisons.csv: per comparison, the reduction r = 1 - E_A / E_B, its paired 95 % CI,
    P(E_A < E_B), n_seeds, ``comparable`` ('yes', or 'not comparable (<fields>)': runs made differently), the
    failed seeds it uses (``n_failed``, ``failed_seeds``) and the same statistics without them, and the verdict
    on r > 0 (A below B) on all seeds, without the failed seeds, and the one that stands (docs/study.md 16)."""
    rows = []
    for (case, a, b), c in compared.items():
        kept, kept_p = c.without_failed
        verdict, on_all, without = c.verdicts()
        rows.append((case, a, b, c.interval.value, c.interval.ci_low, c.interval.ci_high, c.p_improvement,
                     c.interval.n_seeds, f"{NOT_COMPARABLE} ({c.differs})" if c.differs else "yes", c.n_failed,
                     ", ".join(c.failed), kept.value, kept.ci_low, kept.ci_high, kept_p, kept.n_seeds, on_all, without,
                     verdict))
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)


def is_synthetic(output_dir: Path | str) -> DataSource:
    """Whether the targets are the synthetic stand-in (truthy), with the data set's name for labels; without
    data/source.json, synthetic rather than pass as real."""
    return data_source(output_dir)


def caption(title: str, synthetic: bool, note: str = "") -> str:
    return synthetic_label(title, synthetic) + (f". {note}" if note else "")


def styled_g_table(wide: pd.DataFrame, text: str) -> "pd.io.formats.style.Styler":
    """T3/T4 as a Styler: test-task rows in bold, as the paper marks them."""
    def bold_test(row: pd.Series) -> list[str]:
        return ["font-weight: bold" if row.name[2] == "test" else ""] * len(row)

    return (wide.style.apply(bold_test, axis=1).format(precision=2, na_rep="-")
            .set_caption(text + " (bold: test tasks)")
            .set_table_styles([{"selector": "td, th", "props": "padding: 2px 6px; border: 1px solid #ccc;"},
                               {"selector": "", "props": "border-collapse: collapse;"}]))


# ---------------------------------------------------------------- beyond the paper: T9 and LOSO

CONTINUITY_KEYS = ["model", "encoding", "case"]
DATA_MEAN = "data (mean curve)"
T9_COLUMNS = [*CONTINUITY_KEYS, "E", "ci_low", "ci_high", "n_seeds", "joint", "wrap_mean_deg", "wrap_max_deg",
              "slope_mean_deg_per_cycle", "slope_max_deg_per_cycle"]


def collect_continuity(output_dir: Path | str) -> pd.DataFrame:
    """Every continuity.csv present (docs/study.md 14): learned runs per seed (both encodings), baselines, and
    the data's own mean curves (model DATA_MEAN, case 0); columns model, encoding, case, seed, then the file's."""
    output_dir = Path(output_dir)
    frames = []
    for encoding in ENCODINGS:
        runs = find_runs(output_dir, encoding)
        for run in runs.itertuples():
            if run.kind == "baseline" and encoding == "periodic":
                continue
            if run.kind == "baseline":
                path = Path(run.path) / "continuity.csv"
                if path.is_file():
                    frames.append(pd.read_csv(path).assign(model=run.model, encoding="-", case=run.case, seed=np.nan))
                continue
            if run.loss != PROPOSED or not (Path(run.path) / ERRORS_SEEDS).is_file():
                continue
            for seed in sorted(set(pd.read_csv(Path(run.path) / ERRORS_SEEDS, usecols=["seed"])["seed"])):
                path = Path(run.path) / f"seed{int(seed)}" / "continuity.csv"
                if path.is_file():
                    frames.append(pd.read_csv(path).assign(model=run.model, encoding=encoding, case=run.case,
                                                           seed=int(seed)))
    data = output_dir / "data" / "continuity.csv"
    if data.is_file():
        frames.append(pd.read_csv(data).assign(model=DATA_MEAN, encoding="-", case=0, seed=np.nan))
    if not frames:
        return pd.DataFrame(columns=[*CONTINUITY_KEYS, "seed", "speed", "incline", "split", "joint",
                                     "wrap_jump_deg", "slope_jump_deg_per_cycle"])
    return pd.concat(frames, ignore_index=True)


def _ci_from_enough_seeds(interval: Interval) -> Interval:
    """The interval without its bounds when it rests on fewer than MIN_SEEDS seeds: 'n seeds: no CI'."""
    if interval.n_seeds >= MIN_SEEDS:
        return interval
    return Interval(interval.value, np.nan, np.nan, interval.n_seeds)


def continuity_table(output_dir: Path | str, study: Study | None = None,
                     errors: dict[str, pd.DataFrame] | None = None) -> pd.DataFrame:
    """T9: per model, phase encoding and case: E (section 12, with its CI over seeds) and, per joint,
    the mean and largest wrap jump and slope jump over all tasks (and seeds) (docs/study.md 14). ``errors``:
    ``collect_errors``' frame per encoding, when the caller has them."""
    study = study or study_for(output_dir)
    jumps = collect_continuity(output_dir)
    if jumps.empty:
        return pd.DataFrame(columns=T9_COLUMNS)
    errors = errors or {encoding: collect_errors(output_dir, study, encoding) for encoding in ENCODINGS}
    E = {}
    for encoding in ENCODINGS:
        for key, series in E_by_run(errors[encoding]).items():
            case, model, loss = key
            if loss in (PROPOSED, ""):
                E[(model, "-" if loss == "" else encoding, case)] = series
    stats = jumps.groupby([*CONTINUITY_KEYS, "joint"], sort=False).agg(
        wrap_mean_deg=("wrap_jump_deg", "mean"), wrap_max_deg=("wrap_jump_deg", "max"),
        slope_mean_deg_per_cycle=("slope_jump_deg_per_cycle", "mean"),
        slope_max_deg_per_cycle=("slope_jump_deg_per_cycle", "max")).reset_index()
    intervals = {key: _ci_from_enough_seeds(seed_mean(series.to_numpy())) for key, series in E.items()}
    for column, attribute in (("E", "value"), ("ci_low", "ci_low"), ("ci_high", "ci_high"), ("n_seeds", "n_seeds")):
        stats[column] = [getattr(intervals[k], attribute) if k in intervals else np.nan
                         for k in zip(stats["model"], stats["encoding"], stats["case"])]
    order = [*model_order(study), DATA_MEAN]
    stats = stats.assign(rank=_rank(stats["model"], order), joint_rank=_rank(stats["joint"], list(study.joints)))
    return stats.sort_values(["case", "rank", "encoding", "joint_rank"]).drop(columns=["rank", "joint_rank"])[
        T9_COLUMNS].reset_index(drop=True)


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
    made = [_made(r) for r in records]
    differs = [f for f in ("profile", "training", "code") if any(m[f] != made[0][f] for m in made[1:])]
    if differs:
        return f"not comparable ({', '.join(differs)})"
    profile, training = made[0]["profile"], made[0]["training"] or {}
    if profile is None:
        return "-"
    try:
        from gaitlib.common.config import load_profile

        main = load_profile(str(profile), load_study())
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
    their RMSE (over tasks and seeds) with a 95 % bootstrap CI over subjects, the floor's RMSE, and the
    ratio of the two means with a paired-bootstrap CI over subjects (docs/study.md 13)."""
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
    table = table.assign(rank=_rank(table["model"], model_order(study)),
                         joint_rank=_rank(table["joint"], [*study.joints, "all"]))
    return table.sort_values(["setting", "rank", "joint_rank"]).drop(columns=["rank", "joint_rank"]).reset_index(
        drop=True)
