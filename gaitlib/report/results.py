"""The results summary written by the code, never typed: tables/results.md, and the README's results block."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, load_study
from gaitlib.common.doc_blocks import replace_between
from gaitlib.common.machine import cpu_description
from gaitlib.common.runs import PROPOSED, study_for, write_atomic
from gaitlib.evaluation import claims
from gaitlib.evaluation.continuity_tables import DATA_MEAN
from gaitlib.evaluation.convergence import convergence_summary
from gaitlib.evaluation.failures import RULE_TEXT
from gaitlib.evaluation.labels import label
from gaitlib.evaluation.study_tables import StudyTables, build_tables, failed_text, run_failures_text


def results_markdown(output_dir: Path | str, study: Study | None = None, built: StudyTables | None = None) -> str:
    """A short Markdown summary of the measured results, written by the code (never typed): E per model
    and case with its 95 % CI over seeds, and the claims' verdicts. ``built``: the report's tables, when the
    caller has built them."""
    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    built = build_tables(output_dir, study) if built is None else built
    errors, E_table, synthetic = built.errors, built.E, built.synthetic
    record = json.loads((output_dir / "batch.json").read_text()) if (output_dir / "batch.json").is_file() else {}
    seeds = sorted({int(s) for s in errors["seed"].dropna()}) if len(errors) else []
    lines = [f"# Results{' on SYNTHETIC DATA' if synthetic else ''}", ""]
    profiles = built.profiles()
    if len(profiles) > 1:  # never one profile line for runs made with several
        made = "; ".join(f"profile `{name}`: {len(runs)} run(s)" for name, runs in profiles.items())
        profile_line = f"runs made with {len(profiles)} profiles ({made}); comparisons across them are not comparable"
    else:
        profile_line = f"profile `{next(iter(profiles), None) or record.get('profile')}`" if (
            profiles or "profile" in record) else None
    settings = [profile_line, f"{len(seeds)} seeds {seeds}" if seeds else None,
                f"computed on {cpu_description()} (another CPU kind gives other bits: docs/reproducibility.md)"]
    lines += ["Written by `gaitlib.report.results.write_results_summary` from the runs under the output folder: "
              + "; ".join(s for s in settings if s) + ".", ""]
    lines += ["E = mean over test tasks of g (eq. 13), averaged over hip, knee and ankle; learned models: the mean "
              "over seeds with its 95 % Student's t CI over seeds (training randomness on fixed data, not the "
              "sampling of subjects); baselines: one deterministic run.", ""]
    cases = sorted(set(E_table["case"]))
    header = "| run | " + " | ".join(f"Case {c}" for c in cases) + " |"
    lines += [header, "|" + "---|" * (len(cases) + 1)]
    for (model, loss), rows in E_table.groupby(["model", "loss"], sort=False):
        cells = []
        for case in cases:
            row = rows[rows["case"] == case]
            if not len(row):
                cells.append("-")
                continue
            r = row.iloc[0]
            if np.isfinite(r.ci_low):
                cells.append(f"{r.E:.2f} [{r.ci_low:.2f}, {r.ci_high:.2f}]")
            else:
                cells.append(f"{r.E:.2f}" + (f" ({r.n_seeds} seed)" if r.kind == "model" else ""))
        lines.append(f"| {label(model)}{'' if loss in ('', PROPOSED) else f' ({loss})'} | "
                     + " | ".join(cells) + " |")
    lines += ["", f"Failed seeds ({RULE_TEXT}; every comparison and claim is judged on the seeds that did not fail, "
              f"and again on all seeds, which the verdict carries where it differs): {failed_text(built)}."]
    lines += ["", f"Failures per run (a result of its own): {run_failures_text(built)}."]
    lines += ["", f"Training (docs/study.md 16; per seed: `tables/convergence.csv`): "
              f"{convergence_summary(built.final_losses)}."]
    lines += ["", "Claims (docs/study.md sections 10 and 12; rule: " + claims.RULE + "):", ""]
    lines += ["| # | claim | direction | size | verdict | failed seeds in its runs |", "|---|---|---|---|---|---|"]
    for row in built.claims.itertuples():  # the verdict on the seeds that trained; the all-seed one where it differs
        direction, size, verdict = (claims.shown_claim_verdict(row, name) for name in claims.VERDICTS)
        lines.append(f"| {row.id} | {row.claim} | {direction} | {size} | **{verdict}** | {row.failures} |")
    lines += ["", "Every check's r and CI: `tables/claims.md`; all comparisons: `tables/comparisons.csv`.", ""]
    lines += timing_section(record) + [SUMMARY_END, ""]
    lines += (_loso_markdown(built.loso, built.loso_budget)
              + _personal_markdown(built) + _estimation_markdown(built) + _continuity_markdown(built.continuity))
    return "\n".join(lines)


def _part_of(job: str) -> str:
    if job.startswith("loso "):
        return "loso"
    if job.startswith("personal "):
        return "personal"
    if job.startswith("estimation "):
        return "estimation"
    if job.startswith("train ") and job.endswith("-periodic"):
        return "continuity"
    return "report" if job == "report" else "main"


PARTS = ("main", "continuity", "loso", "personal", "estimation", "report")
TIMING_BEGIN, TIMING_END = "<!-- timing:begin -->", "<!-- timing:end -->"


def _parts_markdown(record: dict) -> list[str]:
    """The last batch's wall time and, per part of the study, its jobs' wall and CPU time (jobs run side by side,
    so the batch's wall time is less than the sum), from batch.json."""
    seconds = record.get("job_seconds") or {}
    if not seconds or "seconds" not in record:
        return ["No batch has recorded its times yet (`batch.json`)."]
    cpu = record.get("job_cpu_seconds") or {}
    parts: dict[str, list[str]] = {}
    for job in seconds:
        parts.setdefault(_part_of(job), []).append(job)
    lines = [f"The last batch ran {len(seconds)} job(s) in {record['seconds'] / 60:.1f} min of wall time, "
             f"{record.get('jobs')} at a time (finished {record.get('finished', '?')}; jobs already up to date were "
             "skipped). Per part, the sum over its jobs:", "", "| part | jobs | wall (min) | CPU (min) |",
             "|---|---|---|---|"]
    for part in PARTS:
        if part in parts:
            mine = parts[part]
            used = [cpu[j] for j in mine if j in cpu]
            lines.append(f"| {part} | {len(mine)} | {sum(seconds[j] for j in mine) / 60:.1f} | "
                         + (f"{sum(used) / 60:.1f} |" if len(used) == len(mine) else "- |"))
    total_cpu = [cpu[j] for j in seconds if j in cpu]
    if len(total_cpu) == len(seconds):
        lines.append(f"| all | {len(seconds)} | {sum(seconds.values()) / 60:.1f} | {sum(total_cpu) / 60:.1f} |")
    return lines


def timing_section(record: dict) -> list[str]:
    """``_parts_markdown`` between markers: the report runs inside a batch, before that batch's batch.json exists,
    so `make study` refreshes the section afterwards (``refresh_timing``)."""
    return [TIMING_BEGIN, *_parts_markdown(record), TIMING_END, ""]


def refresh_timing(results: Path | str, batch_record: Path | str) -> Path:
    """Rewrite the timing section of a results summary from a batch.json (after the batch that wrote it)."""
    results, batch_record = Path(results), Path(batch_record)
    try:
        record = json.loads(batch_record.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{batch_record}: not a readable batch record ({err})") from None
    page = results.read_text()
    section = "\n".join(timing_section(record)[:-1])
    if TIMING_BEGIN in page and TIMING_END in page:
        head, rest = page.split(TIMING_BEGIN, 1)
        page = head + section + rest.split(TIMING_END, 1)[1]
    else:
        page = page.rstrip("\n") + "\n\n" + section + "\n"
    return write_atomic(results, lambda tmp: Path(tmp).write_text(page))


def _loso_markdown(table: pd.DataFrame, budget: str) -> list[str]:
    if table.empty:
        return []
    rows = table[table["joint"] == "all"]
    lines = ["Leave one subject out (docs/study.md 13): RMSE against the held-out subject (deg, mean over joints, "
             "tasks and subjects, 95 % CI over subjects) and its ratio to the floor (the other subjects' own mean "
             f"curve; {rows['n_subjects'].max()} subjects, {rows['n_seeds'].max()} seed(s) per fold)"
             + (f". {budget}." if budget else "") + ":", "",
             "| model | " + " | ".join(f"{s}: RMSE | ratio to floor" for s in dict.fromkeys(rows["setting"])) + " |",
             "|---|" + "---|---|" * rows["setting"].nunique()]
    for model, mine in rows.groupby("model", sort=False):
        cells = []
        for setting in dict.fromkeys(rows["setting"]):
            r = mine[mine["setting"] == setting]
            if not len(r):
                cells += ["-", "-"]
                continue
            r = r.iloc[0]
            cells += [f"{r.rmse_deg:.2f} [{r.ci_low:.2f}, {r.ci_high:.2f}]",
                      f"{r.ratio:.2f} [{r.ratio_ci_low:.2f}, {r.ratio_ci_high:.2f}]"]
        lines.append(f"| {label(model)} | " + " | ".join(cells) + " |")
    floors = rows.groupby("setting", sort=False)["floor_rmse_deg"].first()
    lines += ["", "Floor RMSE: " + "; ".join(f"{s} {v:.2f} deg" for s, v in floors.items()) + "."]
    failed = rows[rows.get("failed_folds", pd.Series("", index=rows.index)).fillna("").astype(str) != ""]
    named = [f"{label(r.model)} ({r.setting}): {r.failed_folds}" for r in failed.itertuples()]
    lines += [f"Failed folds (docs/study.md 16's rule over the folds): {'; '.join(named) if named else 'none'}.", ""]
    return lines


def _personal_markdown(built) -> list[str]:
    """T10 in short (docs/study.md 15): per population model, the recommended method's RMSE and ratio to the
    population model at each k, and the summary line."""
    from gaitlib.evaluation.personal_tables import summary_line

    t10 = getattr(built, "personal", pd.DataFrame())
    if t10.empty:
        return []
    by_scope = {scope: t10[t10["tasks"] == scope] for scope in ("all", "trained", "not trained")}
    t10 = by_scope["all"]
    rec = t10[t10["method"] == "recommended"]
    ks = [k for k in ("1", "2", "5", "all") if k in set(rec["k"].astype(str))]
    lines = [summary_line(t10, getattr(built, 'study', None) or load_study()), "",
             "| model | " + " | ".join(f"k = {k}: RMSE, ratio (chosen)" for k in ks)
             + " | k = 5 ratio: trained / other tasks | population RMSE | floor |",
             "|---|" + "---|" * (len(ks) + 3)]
    for model, mine in rec.groupby("model", sort=False):
        cells = []
        for k in ks:
            r = mine[mine["k"].astype(str) == k]
            cells.append("-" if r.empty else f"{r.iloc[0].rmse_deg:.2f}, {r.iloc[0].ratio:.2f} "
                                             f"[{r.iloc[0].ratio_ci_low:.2f}, {r.iloc[0].ratio_ci_high:.2f}] "
                                             f"({r.iloc[0].chosen})")
        population = t10[(t10["model"] == model) & (t10["method"] == "population")]["rmse_deg"].mean()
        split = [_ratio_at(by_scope[scope], model, "5") for scope in ("trained", "not trained")]
        lines.append(f"| {label(model)} | " + " | ".join(cells) + f" | {split[0]} / {split[1]}"
                     + f" | {population:.2f} | {mine['floor_rmse_deg'].iloc[0]:.2f} |")
    return lines + ["", "Trained tasks: those the population model trained on (Case 1's training tasks); other "
                    "tasks: the rest. Every method, k and scope of tasks: `tables/T10_personalization.csv`.", ""]


def _estimation_markdown(built) -> list[str]:
    """T11 in short (docs/estimation.md): per part, model and measurement set, the RMSEs with their CIs over
    subjects and kidnap recovery within 3 strides; the ranking against the curve error."""
    from gaitlib.evaluation.estimation_tables import summary_line

    t11 = getattr(built, "estimation", pd.DataFrame())
    if t11.empty:
        return []
    ranking = getattr(built, "estimation_ranking", pd.DataFrame())
    study = getattr(built, "study", None) or load_study()
    lines = ["## Online estimation (T11)", "", summary_line(t11, ranking, study),
             "", "| part | model | set | subjects | phase RMSE % [95 % CI] | speed RMSE m/s | incline RMSE deg "
             "| phase / basis [95 % CI] | kidnap within 3 strides |", "|---|---|---|---|---|---|---|---|---|"]
    for row in t11.itertuples():
        kidnap = getattr(row, "kidnap_3", float("nan"))
        lines.append(f"| {row.part} | {row.model} | {row.set} | {row.n_subjects} | {row.phase_rmse_pct:.1f} "
                     f"[{row.phase_rmse_pct_ci_low:.1f}, {row.phase_rmse_pct_ci_high:.1f}] | {row.speed_rmse_mps:.2f} "
                     f"| {row.incline_rmse_deg:.1f} | {row.phase_ratio:.2f} [{row.phase_ratio_ci_low:.2f}, "
                     f"{row.phase_ratio_ci_high:.2f}] | {100 * kidnap:.0f} % |")
    return lines + ["", "Every interval and k, and the ranking: `tables/T11_estimation.csv`, "
                        "`tables/T11_ranking.csv`.", ""]


def _ratio_at(t10: pd.DataFrame, model: str, k: str) -> str:
    """The recommended method's ratio to the population model for ``model`` at ``k`` strides ('-' if absent)."""
    row = t10[(t10["model"] == model) & (t10["method"] == "recommended") & (t10["k"].astype(str) == k)]
    return "-" if row.empty else f"{row.iloc[0].ratio:.2f}"


def _continuity_markdown(t9: pd.DataFrame) -> list[str]:
    if t9.empty:
        return []
    data = t9[t9["model"] == DATA_MEAN]
    runs = t9[t9["model"] != DATA_MEAN]
    lines = ["The stride boundary (docs/study.md 14): the largest wrap jump |q(1) - q(0)| over tasks, seeds and joints "
             "(deg), and the mean over joints of the mean slope jump (deg per cycle), with E; Case 1 and Case 2. "
             "The data's own mean curves: wrap jump at most "
             f"{data['wrap_max_deg'].max():.3f} deg, mean slope jump {data['slope_mean_deg_per_cycle'].mean():.1f} "
             "deg per cycle.", "", "| model | encoding | case | E | seeds | largest wrap jump (deg) | "
             "mean slope jump (deg/cycle) |", "|---|---|---|---|---|---|---|"]
    summary = runs.groupby(["case", "model", "encoding"], sort=False).agg(
        E=("E", "first"), n=("n_seeds", "first"), wrap=("wrap_max_deg", "max"),
        slope=("slope_mean_deg_per_cycle", "mean")).reset_index()
    for r in summary.itertuples():
        lines.append(f"| {label(r.model)} | {r.encoding} | {r.case} | {r.E:.2f} | {r.n:.0f} | {r.wrap:.3f} | "
                     f"{r.slope:.1f} |")
    return lines + [""]


def write_results_summary(output_dir: Path | str, study: Study | None = None,
                          built: StudyTables | None = None) -> Path:
    """tables/results.md (see ``results_markdown``); `make study` copies it to docs/results_<profile>.md."""
    text = results_markdown(output_dir, study, built)
    return write_atomic(Path(output_dir) / "tables" / "results.md", lambda tmp: Path(tmp).write_text(text))


RESULTS_BEGIN, RESULTS_END = "<!-- results:begin -->", "<!-- results:end -->"
SUMMARY_END = "<!-- summary:end -->"  # the README carries the summary up to here; the full page is in docs/


def _relative(target: Path | str, page: Path | str) -> str:
    """``target``'s path as a link from ``page``'s folder."""
    import os

    return Path(os.path.relpath(Path(target).resolve(), Path(page).resolve().parent)).as_posix()


STUDY_TIME_BEGIN, STUDY_TIME_END = "<!-- study-time:begin -->", "<!-- study-time:end -->"


def study_time_text(record: dict) -> str | None:
    """How long the study took, from a batch.json in which every job ran (a whole study, not a partial rerun),
    with the first estimate the batch printed; None for any other record."""
    status = record.get("status") or {}
    if "seconds" not in record or not status or any(value != "ok" for value in status.values()):
        return None
    where = f"On {record['cpus']} cores the" if record.get("cpus") else "The"  # older records: no CPU count
    text = (f"{where} last whole {record.get('profile', '')} study took {record['seconds'] / 60:.1f} min in "
            f"the batch ({len(status)} jobs, {record.get('jobs')} at a time, finished {record.get('finished', '?')}; "
            "`seconds` in `outputs/batch.json`)")
    if record.get("expected_seconds"):
        error = record["expected_seconds"] / record["seconds"] - 1.0
        text += f", against the {record['expected_seconds'] / 60:.1f} min it printed when it started ({error:+.0%})"
    return text + "."


def include_results(readme: Path | str, results: Path | str, batch_record: Path | str | None = None) -> Path:
    """Put a results summary (``write_results_summary``'s file) between the README's results markers, so the
    README shows the numbers the code wrote, never typed ones; with ``batch_record`` (a whole study's), its time
    between the study-time markers too. `make study` calls it."""
    readme, text = Path(readme), Path(results).read_text()
    page = readme.read_text()
    record = json.loads(Path(batch_record).read_text()) if batch_record and Path(batch_record).is_file() else {}
    took = study_time_text(record)
    if took and STUDY_TIME_BEGIN in page and STUDY_TIME_END in page:
        page = replace_between(page, STUDY_TIME_BEGIN, STUDY_TIME_END, took)
    if RESULTS_BEGIN not in page or RESULTS_END not in page:
        raise ValueError(f"{readme}: no {RESULTS_BEGIN} ... {RESULTS_END} markers to put the results between")
    body = "\n".join(line for line in text.splitlines() if not line.startswith("# "))  # the README has the heading
    if SUMMARY_END in body:  # E, failed seeds, claims and times; the parts beyond the paper stay in the full page
        body = body.split(SUMMARY_END, 1)[0].rstrip() + (
            f"\n\nLeave one subject out, personalization and the stride boundary: [{Path(results).name}]"
            f"({_relative(results, readme)}).")
    page = replace_between(page, RESULTS_BEGIN, RESULTS_END, f"\n{body.strip()}\n")
    return write_atomic(readme, lambda tmp: Path(tmp).write_text(page))
