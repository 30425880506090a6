"""Every table of one report, built once: ``build_tables`` reads the runs under an output folder and computes the
paper's T3-T8, E with its CIs, the comparisons and the claims, T9 and the LOSO table; ``write_tables`` writes
them to tables/ (CSV and Markdown). The figures, the results summary and the HTML index read the same object.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from gaitlib.common.config import Study
from gaitlib.common.runs import study_for, write_atomic, write_csv

from . import claims as claims_check
from . import estimation_tables, personal_tables
from .comparisons import compare_pairs, comparisons_table
from .continuity_tables import continuity_table
from .convergence import convergence_summary, failed_by_run, failed_seed_text, run_final_losses
from .e_statistic import E_by_run, error_table, seed_errors
from .failures import RULES
from .loso_tables import loso_budget_note, loso_table
from .paper_tables import (
    SEEDS_NOTE,
    TABLE_IDS,
    caption,
    flat_columns,
    g_table,
    g_table_wide,
    level_walking_table,
    loss_ablation_table,
    styled_g_table,
    summary_table,
)
from .runs_found import ENCODINGS, collect_errors, expected_runs, is_synthetic, missing_runs, run_settings

PICKLE = "study_tables.pkl"  # tables/: what the report notebook built, for the batch's HTML step of the same job


@dataclass
class StudyTables:
    """The report's tables, each computed once from the runs under one output folder."""

    synthetic: bool
    errors: pd.DataFrame                      # every run's g per seed, task and joint (linear encoding)
    errors_by_encoding: dict[str, pd.DataFrame]
    settings: dict[tuple, dict]               # how each run was made (runs_found.run_settings)
    failed: dict[tuple, list[int]]            # each learned run's failed seeds (docs/study.md 16)
    final_losses: pd.DataFrame                # per trained seed: its losses, failed or not and why (FINAL_LOSS_COLUMNS)
    missing: list[str]
    cases: list[int]
    g_tidy: dict[int, pd.DataFrame]           # T3/T4, tidy
    g_wide: dict[int, pd.DataFrame]           # T3/T4 as the paper prints them
    summary: dict[int, pd.DataFrame]          # T5/T6
    level_walking: pd.DataFrame               # T7
    loss_ablation: pd.DataFrame               # T8
    E: pd.DataFrame                           # E per run with its CI over seeds
    E_per_seed: pd.DataFrame
    comparisons: pd.DataFrame
    claims: pd.DataFrame
    claim_details: pd.DataFrame
    continuity: pd.DataFrame                  # T9
    loso: pd.DataFrame
    loso_budget: str                          # '' or the sentence a smaller LOSO budget adds wherever LOSO is shown
    E_by_encoding: dict[str, pd.DataFrame] = field(default_factory=dict)
    personal: pd.DataFrame = field(default_factory=pd.DataFrame)  # T10 (docs/study.md 15)
    study: Study | None = None                # the study on the data's task grid these tables were built on
    personal_joints: pd.DataFrame = field(default_factory=pd.DataFrame)  # per joint, for "no joint worse"
    estimation: pd.DataFrame = field(default_factory=pd.DataFrame)  # T11 (docs/estimation.md)
    estimation_ranking: pd.DataFrame = field(default_factory=pd.DataFrame)  # T11's ranking against E
    estimation_trace: pd.DataFrame = field(default_factory=pd.DataFrame)  # T11's figure: one walk

    def profiles(self) -> dict[str, list[str]]:
        """{profile: the learned runs made with it ('case1 dnn-proposed')}, from each run's own params.yaml."""
        found: dict[str, list[str]] = {}
        for (case, model, loss), made in self.settings.items():
            if made.get("kind") == "model":
                found.setdefault(str(made.get("profile") or "(unknown)"), []).append(f"case{case} {model}-{loss}")
        return {profile: sorted(runs) for profile, runs in sorted(found.items())}

    def save(self, output_dir: Path | str) -> Path:
        """tables/study_tables.pkl, so that the batch's HTML step reuses what the report notebook built."""
        return write_atomic(Path(output_dir) / "tables" / PICKLE,
                            lambda tmp: Path(tmp).write_bytes(pickle.dumps(self)))


def load_tables(output_dir: Path | str) -> StudyTables | None:
    """The tables the report notebook saved (``StudyTables.save``), or None when there are none."""
    path = Path(output_dir) / "tables" / PICKLE
    if not path.is_file():
        return None
    try:
        built = pickle.loads(path.read_bytes())
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError):
        return None
    return built if isinstance(built, StudyTables) else None


def failed_text(built: StudyTables) -> str:
    """The failed seeds named, run by run, each with the rule it broke and its numbers (an ensemble's: with its
    member's); 'none' when no seed failed by docs/study.md 16's rule."""
    final = built.final_losses
    named = []
    for (case, model, loss), seeds in sorted(built.failed.items()):
        if not seeds:
            continue
        base, _, encoding = loss.partition("-")
        mine = final[(final["case"] == case) & (final["model"] == model) & (final["loss"] == base)
                     & (final["encoding"] == (encoding or "linear")) & final["failed"].astype(bool)]
        seeds_text = ([failed_seed_text(row) for row in mine.itertuples()] if len(mine)
                      else [f"seed {', '.join(map(str, seeds))} (with its member's)"])
        named.append(f"case{case} {model}-{loss} {', '.join(seeds_text)}")
    return "; ".join(named) if named else "none"


def run_failures_text(built: StudyTables) -> str:
    """Each run's failed seeds as a result of its own (docs/study.md 16): 'case1 lstm-proposed: 1 of 5 seeds failed
    (seed 3)', for every run with a failed seed; 'no run had a failed seed' otherwise."""
    from .claims import failure_count

    counted = []
    for encoding, table in built.E_by_encoding.items():
        suffix = "" if encoding == "linear" else f"-{encoding}"
        for row in table[table["kind"] == "model"].itertuples():
            run = (row.case, row.model, f"{row.loss}{suffix}")
            if built.failed.get(run):
                counted.append(failure_count(run, int(row.n_seeds), built.failed[run]))
    return "; ".join(counted) if counted else "no run had a failed seed"


def build_tables(output_dir: Path | str, study: Study | None = None) -> StudyTables:
    """Read the runs under ``output_dir`` once and compute every table of the report."""
    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    errors_by_encoding = {encoding: collect_errors(output_dir, study, encoding) for encoding in ENCODINGS}
    errors = errors_by_encoding["linear"]
    settings = {**run_settings(output_dir), **run_settings(output_dir, "periodic")}
    cases = sorted(set(expected_runs(study)["case"]) | set(errors["case"]))
    g_tidy = {case: g_table(errors, case, study) for case in cases}
    final = run_final_losses(output_dir, study)
    failed = failed_by_run(final, study)
    compared = compare_pairs(errors, study, settings, errors_by_encoding["periodic"], failed)
    judged = claims_check.judge(E_by_run(errors), compared, study, failed)
    loso = loso_table(output_dir, study)
    E = error_table(errors, study, failed)
    estimation = estimation_tables.t11_table(output_dir, study)
    return StudyTables(
        estimation=estimation, estimation_ranking=estimation_tables.ranking_table(output_dir, study, E),
        estimation_trace=estimation_tables.trace_frame(output_dir, estimation, study),
        study=study, synthetic=is_synthetic(output_dir), errors=errors, errors_by_encoding=errors_by_encoding,
        settings=settings, failed=failed, final_losses=final,
        missing=missing_runs(errors, study), cases=cases, g_tidy=g_tidy,
        g_wide={case: g_table_wide(tidy, study) for case, tidy in g_tidy.items()},
        summary={case: summary_table(errors, case, study) for case in cases},
        level_walking=level_walking_table(errors, study), loss_ablation=loss_ablation_table(errors, study),
        E=E, E_per_seed=seed_errors(errors), comparisons=comparisons_table(compared),
        claims=claims_check.claim_table(judged), claim_details=claims_check.detail_table(judged),
        continuity=continuity_table(output_dir, study, errors_by_encoding),
        loso=loso, loso_budget=loso_budget_note(loso),
        personal=personal_tables.t10_table(output_dir, study), personal_joints=personal_tables.joint_means(output_dir,
                                                                                                          study),
        E_by_encoding={encoding: error_table(frame, study, failed, "" if encoding == "linear" else f"-{encoding}")
                       for encoding, frame in errors_by_encoding.items()})


def table_files(cases: list[int]) -> list[str]:
    """The files ``write_tables`` and the results summary write under tables/, for these cases: what the
    batch's report job must leave behind (a deleted or edited one reruns it)."""
    names = []
    for case in cases:
        g_id, summary_id = TABLE_IDS.get(case, ("Tg", "Tsummary"))
        names += [f"{g_id}_g_case{case}.{ext}" for ext in ("csv", "md", "html")] + [f"{g_id}_g_case{case}_tidy.csv"]
        names += [f"{summary_id}_summary_case{case}.{ext}" for ext in ("csv", "md")]
    for name in ("T7_level_walking", "T8_loss_ablation", "E_summary", "comparisons", "T9_continuity", "loso",
                 "convergence", "T10_personalization", "T11_estimation", "T11_ranking"):
        names += [f"{name}.csv", f"{name}.md"]
    return names + ["missing_runs.csv", "claims.csv", "claims_detail.csv", "claims.md", "results.md"]


def _write_markdown(frame: pd.DataFrame, path: Path, text: str) -> Path:
    body = frame.to_markdown(index=False, floatfmt=".2f") if len(frame) else "_No runs found for this table._"
    return write_atomic(path, lambda tmp: Path(tmp).write_text(f"**{text}**\n\n{body}\n"))


def _write_table(frame: pd.DataFrame, folder: Path, name: str, text: str) -> list[Path]:
    return [write_csv(frame, folder / f"{name}.csv"), _write_markdown(frame, folder / f"{name}.md", text)]


def write_tables(output_dir: Path | str, study: Study | None = None, built: StudyTables | None = None) -> list[Path]:
    """Write every table to tables/: T3-T8 (CSV + Markdown; T3/T4 also wide CSV, tidy CSV and styled HTML), E,
    the comparisons, T9, LOSO, missing_runs.csv, and the claims (claims.csv, claims.md, claims_detail.csv).
    ``built``: the report's tables, when the caller has built them; otherwise built here."""
    built = build_tables(output_dir, study) if built is None else built
    output_dir = Path(output_dir)
    folder = output_dir / "tables"
    synthetic = built.synthetic
    note = f"{len(built.missing)} expected run(s) missing, see missing_runs.csv" if built.missing else ""
    written = [write_csv(pd.DataFrame({"missing": built.missing}), folder / "missing_runs.csv")]
    for case in built.cases:
        g_id, summary_id = TABLE_IDS.get(case, ("Tg", "Tsummary"))
        text = caption(f"{g_id}: maximum error statistic g per task (mean over seeds), Case {case}", synthetic,
                       note)
        name = f"{g_id}_g_case{case}"
        written += _write_table(flat_columns(built.g_wide[case]), folder, name, text)
        written.append(write_csv(built.g_tidy[case], folder / f"{name}_tidy.csv"))
        html = styled_g_table(built.g_wide[case], text).to_html(doctype_html=True)
        written.append(write_atomic(folder / f"{name}.html", lambda tmp, page=html: Path(tmp).write_text(page)))
        text = caption(f"{summary_id}: summary statistic (mean, max of g over train / test tasks), Case {case}",
                       synthetic, note or SEEDS_NOTE)
        written += _write_table(built.summary[case], folder, f"{summary_id}_summary_case{case}", text)
    text = caption("T7: g at 1.0 m/s, 0 deg, Case 1 and Case 2", synthetic, note)
    written += _write_table(built.level_walking, folder, "T7_level_walking", text)
    text = caption("T8: impact of the loss function (DNN; mean, max of g over train / test tasks)", synthetic,
                   note or SEEDS_NOTE)
    written += _write_table(built.loss_ablation, folder, "T8_loss_ablation", text)
    text = caption("E per model, loss and case: mean over seeds of the mean test-task g (averaged over joints)",
                   synthetic, SEEDS_NOTE)
    written += _write_table(built.E, folder, "E_summary", text)
    text = caption("Comparisons: reduction r = 1 - E_A / E_B with Fieller's paired 95 % CI over seeds, "
                   "and P(E_A < E_B) over all seed pairs", synthetic, SEEDS_NOTE)
    written += _write_table(built.comparisons, folder, "comparisons", text)
    text = caption("T9: the stride boundary per model, phase encoding and case: E (mean over seeds, 95 % CI) and "
                   "the mean and largest wrap jump |q(1) - q(0)| (deg) and slope jump |q'(1) - q'(0)| (deg per "
                   "cycle) over all tasks and seeds, per joint; the data's own mean curves as a reference", synthetic)
    written += _write_table(built.continuity, folder, "T9_continuity", text)
    text = caption("Leave one subject out: RMSE against the held-out subject's own mean curve (deg, mean over "
                   "subjects with a Student's t 95 % CI over subjects), the floor (the other subjects' mean), and "
                   "their ratio with a paired CI over subjects", synthetic, built.loso_budget)
    written += _write_table(built.loso, folder, "loso", text)
    text = caption("Training (docs/study.md 16): every trained seed's kept (best) and final training loss, whether it "
                   f"failed and by which rule ({'; '.join(f'{r}: {why}' for r, why in RULES.items())}), the noise "
                   "floor, its siblings' median and its run's no-skill loss, and how its training ended", synthetic,
                   convergence_summary(built.final_losses))
    written += _write_table(built.final_losses, folder, "convergence", text)
    text = caption("T10: personalization from k strides at the calibration task (docs/study.md 15): RMSE against the "
                   "held-out subject's own mean curve at the other tasks (deg; mean over subjects, 95 % Student's t CI "
                   "over subjects), its ratio to the population model (paired CI over subjects), the share of "
                   "(subject, task, joint) cells worse than the population model, the LOSO floor at the same tasks, "
                   "and what `recommended` chose", synthetic,
                   personal_tables.summary_line(built.personal, study or built.study))
    written += _write_table(built.personal, folder, "T10_personalization", text)
    estimation = getattr(built, "estimation", pd.DataFrame())
    ranking = getattr(built, "estimation_ranking", pd.DataFrame())
    text = caption("T11: online estimation (docs/estimation.md), every model as the measurement model of the EKF: "
                   "phase (% of the gait cycle), speed (m/s) and incline (deg) RMSE, mean over subjects of each "
                   "subject's mean over seeds with Student's t 95 % CI over subjects; the phase RMSE's ratio to the "
                   "basis model (Fieller's paired CI over subjects); kidnap recovery within k strides (Wilson's 95 % "
                   "CI over trials); loso: held-out people of the LOSO folds, case<c>: the main runs' seeds at the "
                   "case's test tasks", synthetic,
                   estimation_tables.summary_line(estimation, ranking, study or built.study))
    written += _write_table(estimation, folder, "T11_estimation", text)
    text = caption("T11's ranking: Spearman's rho over models between the phase RMSE as an estimator and the curve "
                   "error (LOSO RMSE for the folds, E for the main runs), bootstrap 95 % CI over subjects", synthetic)
    written += _write_table(ranking, folder, "T11_ranking", text)
    written.append(write_csv(built.claims, folder / "claims.csv"))
    written.append(write_csv(built.claim_details, folder / "claims_detail.csv"))
    text = caption("Claims check (docs/study.md sections 10 and 12)", synthetic,
                   f"Statistic: {claims_check.STATISTIC}. Rule: {claims_check.RULE}")
    body = built.claims.drop(columns="statistic").to_markdown(index=False)  # the statistic is in the caption, once
    written.append(write_atomic(folder / "claims.md", lambda tmp: Path(tmp).write_text(f"**{text}**\n\n{body}\n")))
    return written
