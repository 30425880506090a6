"""HTML reports: every executed notebook rendered without its code, and one self-contained index page.

``write_report_files`` (what notebooks/04_report.ipynb runs) builds every table once
(``StudyTables``) and writes tables/, the results summary and the figures from it.
``build_reports(output_dir, study, built)`` is what the batch runner calls last, with the tables
that notebook saved; called without them it builds and writes them first (the headline, training,
F7 and LOSO figures always, F3-F6 only if figures/ has none yet). It renders the notebooks into
reports/ and writes reports/index.html. The page opens with a summary (data source, settings,
the headline figure, the claims' verdicts); details follow. Small images are embedded as
base64 data URIs; the large ones (wireframes, heat maps) are copied to reports/figures/ and
linked, so index.html stays small and reports/ still works offline on its own.
"""

from __future__ import annotations

import base64
import copy
import html
import json
import shutil
from pathlib import Path

import nbformat
import pandas as pd
from nbconvert import HTMLExporter

from gaitlib.common.config import Study, load_study
from gaitlib.common.runs import GRID_FILE, read_source, study_for, write_atomic
from gaitlib.evaluation import claims
from gaitlib.evaluation.convergence import convergence_summary
from gaitlib.evaluation.failures import RULE_TEXT
from gaitlib.evaluation.labels import synthetic_label
from gaitlib.evaluation.loso_tables import rebuild_loso
from gaitlib.evaluation.paper_tables import TABLE_IDS, styled_g_table
from gaitlib.evaluation.study_tables import StudyTables, build_tables, failed_text, run_failures_text, write_tables

from . import figure_files
from .results import write_results_summary

NOTEBOOK_FOLDERS = ("data", "runs", "baselines", "loso", "personal", "estimation", "tables")
TEMPLATES = Path(__file__).resolve().parent / "templates"
KEY_FIGURES = ("F2", "F3", "F4", "F5", "F6")
EMBEDDED_FIGURES = ("F2", "F3", "F4")            # small: inside index.html
LINKED_FIGURES = ("F5", "F6", "heatmap")         # large: copied to reports/figures/ and linked
STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
.banner { background: #b00020; color: white; font-weight: bold; padding: 0.6em 1em; font-size: 1.2em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; height: auto; border: 1px solid #eee; margin: 0.5em 0; }
table.settings th { text-align: left; background: #f4f4f4; }
table.settings td { text-align: left; }
table { display: block; overflow-x: auto; max-width: 100%; }
details { margin: 0.5em 0; }
@media (max-width: 1300px) { body { margin: 1em; } table { font-size: 0.78em; } }
caption { caption-side: top; font-weight: bold; text-align: left; padding: 0.3em 0; }
"""


def _exporter() -> HTMLExporter:
    # exclude_input hides the code; embed_images inlines images that markdown cells reference by path.
    return HTMLExporter(exclude_input=True, exclude_input_prompt=True, exclude_output_prompt=True,
                        embed_images=True, extra_template_paths=[str(TEMPLATES)], template_file="offline.html.j2")


# TensorFlow's start-up and tracing chatter on stderr: harmless, and it buries the notebook's own output.
# Only these lines are dropped from the HTML; the executed notebook keeps everything.
TF_NOISE = ("WARNING: All log messages before absl::InitializeLog()", "I0000 ", "E0000 ", "W0000 ",
            "WARNING:tensorflow:")


def without_tf_noise(notebook: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """A copy of the notebook whose stderr streams lack TensorFlow's log lines (TF_NOISE)."""
    notebook = copy.deepcopy(notebook)
    for cell in notebook.cells:
        kept = []
        for output in cell.get("outputs", []):
            if output.get("output_type") == "stream" and output.get("name") == "stderr":
                lines = [line for line in output.get("text", "").splitlines(keepends=True)
                         if not line.startswith(TF_NOISE)]
                if not "".join(lines).strip():
                    continue
                output["text"] = "".join(lines)
            kept.append(output)
        if cell.cell_type == "code":
            cell["outputs"] = kept
    return notebook


def render_notebook_html(ipynb: Path | str, html_path: Path | str, exporter: HTMLExporter | None = None) -> Path:
    """One notebook to HTML with its code hidden, its images embedded and TensorFlow's log chatter left out,
    written atomically."""
    ipynb = Path(ipynb)
    notebook = without_tf_noise(nbformat.read(ipynb, as_version=4))
    body, _ = (exporter or _exporter()).from_notebook_node(notebook, resources={"metadata": {
        "name": ipynb.stem, "path": str(ipynb.parent)}})
    return write_atomic(html_path, lambda tmp: Path(tmp).write_text(body, encoding="utf-8"))


def is_executed(ipynb: Path | str) -> bool:
    """Whether a notebook has been run: some code cell has an execution count or outputs."""
    notebook = nbformat.read(Path(ipynb), as_version=4)
    return any(cell.get("execution_count") is not None or cell.get("outputs")
               for cell in notebook.cells if cell.cell_type == "code")


def find_notebooks(output_dir: Path | str) -> list[Path]:
    """Notebooks under data/, runs/, baselines/, loso/, tables/, relative to output_dir; hidden and temporary
    folders skipped."""
    output_dir = Path(output_dir)
    found = []
    for top in NOTEBOOK_FOLDERS:
        for path in sorted((output_dir / top).rglob("*.ipynb")):
            relative = path.relative_to(output_dir)
            # '.'-folders are Staging scratch space and .ipynb_checkpoints: not results.
            if not any(part.startswith(".") for part in relative.parts):
                found.append(relative)
    return found


def report_names(notebooks: list[Path]) -> dict[Path, str]:
    """HTML names from relative paths: the folders joined by '-' (runs-case1-dnn-proposed.html), plus the
    notebook's stem where a folder holds several notebooks."""
    per_folder = pd.Series([n.parent for n in notebooks]).value_counts().to_dict() if notebooks else {}
    names = {}
    for notebook in notebooks:
        parts = list(notebook.parent.parts)
        if per_folder[notebook.parent] > 1 or not parts:
            parts.append(notebook.stem)
        names[notebook] = "-".join(parts) + ".html"
    return names


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"></figure>'


def _linked_image(path: Path, folder: Path, alt: str) -> str:
    """A large figure copied beside the page and linked, so index.html stays small."""
    target = folder / "figures" / path.name
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(path, target)
    name = html.escape(f"figures/{path.name}")
    return f"<li><a href='{name}'>{html.escape(alt)}</a></li>"


def _frame_html(frame: pd.DataFrame, title: str, digits: int = 2) -> str:
    if frame.empty:
        return f"<h3>{html.escape(title)}</h3><p><em>No runs found for this table.</em></p>"
    return f"<h3>{html.escape(title)}</h3>" + frame.to_html(index=False, float_format=f"{{:.{digits}f}}".format,
                                                            na_rep="-", border=0)


def _figures(folder: Path, prefix: str) -> list[Path]:
    return sorted(folder.glob(f"{prefix}_*.png")) if folder.is_dir() else []


def _alt(path: Path) -> str:
    return ALT_TEXT.get(path.stem.split("_")[0], path.stem.replace("_", " "))


ALT_TEXT = {"E": "E per model with 95 % CIs over seeds, Case 1 and Case 2, baselines as lines; per-seed E beside it",
            "F2": "F2: data mean trajectory and SE at 1.0 m/s, 0 deg, hip, knee and ankle",
            "F3": "F3: every model's and baseline's prediction against the data at 1.0 m/s, 0 deg, Case 1",
            "F4": "F4: every model's and baseline's prediction against the data at 1.0 m/s, 0 deg, Case 2",
            "F5": "F5: predicted surfaces over phase and incline, single models",
            "F6": "F6: predicted surfaces over phase and incline, combined models",
            "F7": "F7: hip, knee and ankle over a 20-stride walk through the NumPy controller, best linear and best "
                  "periodic model, stride boundaries marked, with a zoom on one heel strike",
            "training": "Each trained seed's kept training loss per run and case, failed seeds as red crosses labelled "
                        "with the rule they broke, each run's no-skill loss and noise floor as marks beside its seeds",
            "loso": "Leave one subject out: RMSE against the held-out subject per model and joint with 95 % CIs "
                    "over subjects, the floor as dashed lines, both settings",
            "F8": "F8: RMSE against the number of calibration strides per personalization method, one panel per "
                  "population model, with the population level and the LOSO floor as lines",
            "F9": "F9: estimated against true phase, speed and incline over one walk, for the best learned model and "
                  "the basis model"}


def _settings_html(output_dir: Path, errors: pd.DataFrame, profiles: dict[str, list[str]]) -> str:
    """The run's settings: profile, seeds, data file, time taken (from batch.json and source.json)."""
    import json

    record = {}
    if (output_dir / "batch.json").is_file():
        record = json.loads((output_dir / "batch.json").read_text())
    try:
        source = read_source(output_dir)
    except FileNotFoundError:
        source = {}
    seeds = sorted({int(s) for s in errors["seed"].dropna()}) if len(errors) else []
    data = source.get("source") or record.get("data_path") or "?"
    git = source.get("git") or {}
    if len(profiles) > 1:  # runs made with several profiles: each with its runs, never one line for all
        profile_rows = [(f"profile {name}", f"{len(runs)} run(s): {', '.join(runs)}")
                        for name, runs in profiles.items()]
    else:
        profile_rows = [("profile", next(iter(profiles), None) or record.get("profile", "(not run by the batch)"))]
    kind = "synthetic stand-in" if source.get("synthetic", True) else "real recordings"
    data_format = source.get("format", "InclineExperiment.mat")
    rows = [("data", f"{source.get('dataset') or kind}: {data} ({kind}; {data_format})"),
            ("task grid", _grid_text(output_dir)),
            *profile_rows,
            ("seeds", f"{len(seeds)}: {seeds}" if seeds else "-"),
            ("time taken", f"{record['seconds'] / 60:.1f} min, {record.get('jobs')} job(s) at a time, "
                           f"finished {record.get('finished')}" if "seconds" in record else "-"),
            ("code", f"git {str(git.get('commit'))[:12]}{' (uncommitted changes)' if git.get('dirty') else ''}"
                     if git.get("commit") else "-"),
            ("what the CIs cover", "training randomness (seeds) on fixed data; not the sampling of subjects")]
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table class='settings'>{body}</table>"


def _basis_orders_html(output_dir: Path) -> str:
    frames = []
    for path in sorted(output_dir.glob("baselines/case*/basis/cv.csv")):
        cv = pd.read_csv(path)
        if "chosen" in cv.columns:
            frames.append(cv[cv["chosen"].astype(bool)].assign(case=path.parent.parent.name).drop(columns="chosen"))
    if not frames:
        return ""
    table = pd.concat(frames, ignore_index=True)
    table = table[["case", *[c for c in table.columns if c != "case"]]]
    return _frame_html(table, "Basis model: orders chosen by leave-one-task-out CV on each case's training tasks "
                              "(full table: baselines/case<k>/basis/cv.csv)", digits=3)


def _beyond_html(built: StudyTables, figures: Path) -> str:
    """New people (leave one subject out) and the stride boundary (T9, F7): docs/study.md 13-14."""
    parts = []
    loso = built.loso
    budget = built.loso_budget
    if len(loso):
        parts.append("<h3>New people: leave one subject out</h3><p>Each subject held out in turn; targets from the "
                     "others; scored against the held-out subject's own mean curve. Floor: the other subjects' "
                     "mean itself. CIs over subjects." + (f" <strong>{html.escape(budget)}.</strong>" if budget else "")
                     + "</p>")
        parts.append(_frame_html(loso[loso["joint"] == "all"], "Mean over joints (per joint: tables/loso.csv)"))
        if (figures / "loso.png").is_file():
            parts.append(_image(figures / "loso.png", _alt(figures / "loso.png")))
    personal = getattr(built, "personal", pd.DataFrame())
    if len(personal):
        from gaitlib.evaluation.personal_tables import summary_line

        parts.append("<h3>Personalization: a new person from a few strides</h3><p>Inside each leave-one-subject-out "
                     "fold, the fold's population models personalized from k strides of the held-out subject at the "
                     "calibration task, scored at the other tasks. CIs over subjects. "
                     f"{html.escape(summary_line(personal, built.study or load_study()))}</p>")
        parts.append(_frame_html(personal[personal["k"].astype(str).isin(["1", "5"])],
                                 "T10 at k = 1 and 5 (every k: tables/T10_personalization.csv)", digits=3))
        figure = figures / "F8_personalization.png"
        if figure.is_file():
            parts.append(_image(figure, _alt(figure)))
    t11 = getattr(built, "estimation", pd.DataFrame())
    if len(t11):
        from gaitlib.evaluation.estimation_tables import summary_line as estimation_line

        parts.append("<h3>Online estimation: every model as the measurement model of an EKF</h3><p>Phase, speed and "
                     "incline estimated online from the hip angle and its velocity (set hip) or all three joints "
                     "(set all) along continuous walks; the basis model is the anchor. CIs over subjects. "
                     f"{html.escape(estimation_line(t11, built.estimation_ranking, built.study or load_study()))}</p>")
        parts.append(_frame_html(t11, "T11 (tables/T11_estimation.csv)", digits=3))
        if len(built.estimation_ranking):
            parts.append(_frame_html(built.estimation_ranking, "T11's ranking against the curve error", digits=3))
        figure = figures / "F9_estimation.png"
        if figure.is_file():
            parts.append(_image(figure, _alt(figure)))
    t9 = built.continuity
    if len(t9):
        parts.append("<h3>Continuous walking: the stride boundary</h3>")
        summary = t9.groupby(["model", "encoding", "case"], sort=False).agg(
            E=("E", "first"), n_seeds=("n_seeds", "first"), wrap_max_deg=("wrap_max_deg", "max"),
            slope_max_deg_per_cycle=("slope_max_deg_per_cycle", "max")).reset_index()
        parts.append(_frame_html(summary, "T9 in short: E and the largest jumps over joints (per joint: "
                                          "tables/T9_continuity.csv)"))
        walk = figures / "F7_continuous_walk.png"
        if walk.is_file():
            parts.append(_image(walk, _alt(walk)))
    return "\n".join(parts)


def _grid_text(output_dir: Path) -> str:
    """The data's task grid and each case's split sizes (data/grid.json, docs/study.md 17)."""
    path = Path(output_dir) / "data" / GRID_FILE
    if not path.is_file():
        return "-"
    grid = json.loads(path.read_text())
    cases = ", ".join(f"{name}: {len(split['train'])} train / {len(split['test'])} test"
                      for name, split in grid.get("cases", {}).items())
    return (f"{grid['n_tasks']} tasks: speeds {grid['speeds_mps']} m/s x inclines {grid['inclines_deg']} deg; "
            f"{cases}")


def _index_html(output_dir: Path, study: Study, built: StudyTables, rendered: dict[Path, str],
                failed: dict[Path, str], skipped: list[Path], folder: Path) -> str:
    synthetic = built.synthetic
    title = synthetic_label("Gait-model study: report", synthetic)
    errors, missing = built.errors, built.missing
    figures = output_dir / "figures"
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>{html.escape(title)}</title>"
             f"<style>{STYLE}</style></head><body>"]
    if synthetic:
        parts.append("<div class='banner'>SYNTHETIC DATA: every number and figure below comes from the synthetic "
                     "stand-in, not from the Embry et al. recordings.</div>")
    parts.append(f"<h1>{html.escape(title)}</h1>")
    parts.append("<h2>Summary</h2>")
    parts.append(_settings_html(output_dir, errors, built.profiles()))
    headline = figures / "E_per_model.png"
    if headline.is_file():
        parts.append(_image(headline, _alt(headline)))
    parts.append(f"<p><strong>Failed seeds</strong> ({html.escape(RULE_TEXT)}; every comparison and claim is "
                 "judged on the seeds that did not fail, and again on all seeds): "
                 f"{html.escape(failed_text(built))}.</p>")
    parts.append(f"<p><strong>Failures per run</strong> (a result of its own): "
                 f"{html.escape(run_failures_text(built))}.</p>")
    parts.append(f"<p><strong>Training</strong> (docs/study.md 16; per seed: tables/convergence.csv): "
                 f"{html.escape(convergence_summary(built.final_losses))}.</p>")
    training = figures / "training_final_loss.png"
    if training.is_file():
        parts.append(_image(training, _alt(training)))
    parts.append(f"<h3>The paper's claims</h3><p>Statistic: {html.escape(claims.STATISTIC)}. "
                 f"Rule: {html.escape(claims.RULE)}. Ranges: gaitlib/evaluation/claims.py.</p>")
    verdicts = built.claims
    shown = verdicts.assign(**{name: [claims.shown_claim_verdict(row, name) for row in verdicts.itertuples()]
                               for name in claims.VERDICTS})  # on the seeds that trained; all seeds where it differs
    parts.append(_frame_html(shown[["id", "claim", "direction", "size", "verdict", "failures", "rule"]], "Verdicts"))
    parts.append(_frame_html(built.E, "E per model, loss and case (mean over seeds, seed SD, 95 % CI, n_seeds)"))
    if missing:
        parts.append(f"<h2>Missing runs</h2><p>{len(missing)} expected run(s) have no results; "
                     "the tables and claims use what exists.</p><ul>")
        parts += [f"<li><code>{html.escape(m)}</code></li>" for m in missing]
        parts.append("</ul>")
    parts.append("<h2>Details</h2>")
    parts.append("<details><summary>Every check behind the verdicts</summary>"
                 + _frame_html(verdicts[["id", "numbers", "missing"]], "Claims: each comparison's r and CI")
                 + "</details>")
    parts.append("<details><summary>Comparisons (tables/comparisons.csv)</summary>"
                 + _frame_html(built.comparisons, "Comparisons") + "</details>")
    parts.append("<h3>Summary statistics</h3>")
    for case in built.cases:
        g_id, summary_id = TABLE_IDS.get(case, ("Tg", "Tsummary"))
        parts.append(_frame_html(built.summary[case], f"{summary_id}: summary statistic, Case {case}"))
        if len(built.g_tidy[case]):
            styled = styled_g_table(built.g_wide[case], f"{g_id}: g per task, Case {case}")
            parts.append(f"<details><summary>{g_id}: g per task, Case {case}</summary>{styled.to_html()}</details>")
    parts.append(_frame_html(built.level_walking, "T7: g at 1.0 m/s, 0 deg"))
    parts.append(_frame_html(built.loss_ablation, "T8: impact of the loss function (DNN)"))
    parts.append(_basis_orders_html(output_dir))
    parts.append(_beyond_html(built, figures))
    parts.append("<h3>Figures</h3>")
    shown = [path for prefix in EMBEDDED_FIGURES for path in _figures(figures, prefix)]
    parts += [_image(path, _alt(path)) for path in shown]
    linked = [path for prefix in LINKED_FIGURES for path in _figures(figures, prefix)]
    if linked:
        parts.append("<p>Larger figures, as files beside this page:</p><ul>")
        parts += [_linked_image(path, folder, _alt(path)) for path in linked]
        parts.append("</ul>")
    if not (shown or linked):
        parts.append("<p><em>No figures found.</em></p>")
    parts.append("<h3>Notebooks</h3><ul>")
    parts += [f"<li><a href='{html.escape(name)}'>{html.escape(str(nb))}</a></li>" for nb, name in rendered.items()]
    parts += [f"<li>{html.escape(str(nb))}: not rendered ({html.escape(why)})</li>" for nb, why in failed.items()]
    parts += [f"<li>{html.escape(str(nb))}: not executed, skipped</li>" for nb in skipped]
    if not (rendered or failed or skipped):
        parts.append("<li>No notebooks found.</li>")
    parts.append("</ul></body></html>")
    return "\n".join(parts)


def write_report_files(output_dir: Path | str, study: Study | None = None, all_figures: bool = True) -> StudyTables:
    """Build the report's tables once and write what reads them: tables/ (with the claims), tables/results.md
    and the figures (``all_figures=False``: F3-F6 and the heat maps only if figures/ has none yet; the headline,
    F7 and LOSO figures always, being cheap). What notebooks/04_report.ipynb runs; returns the tables."""
    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    rebuild_loso(output_dir, study)  # from the folds: a combined file edited by hand never counts
    built = build_tables(output_dir, study)
    write_tables(output_dir, study, built)
    write_results_summary(output_dir, study, built)
    if all_figures or not any(_figures(output_dir / "figures", prefix) for prefix in KEY_FIGURES[1:]):
        figure_files.write_figures(output_dir, built, study)
    else:
        figure_files.write_error_figure(output_dir, built, study)
        figure_files.write_training_figure(output_dir, built)
        figure_files.write_beyond_figures(output_dir, built, study)
    return built


def build_reports(output_dir: Path | str, study: Study | None = None, built: StudyTables | None = None) -> Path:
    """Render every executed notebook into reports/, write reports/index.html; return its path. ``built``: the
    tables the report notebook just built and wrote (the batch passes them); without it, the tables, summary and
    figures are built and written here first (``write_report_files`` with ``all_figures=False``)."""
    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    folder = output_dir / "reports"
    if built is None:
        built = write_report_files(output_dir, study, all_figures=False)
    exporter = _exporter()
    rendered: dict[Path, str] = {}
    failed: dict[Path, str] = {}
    skipped: list[Path] = []
    notebooks = find_notebooks(output_dir)
    for notebook, name in report_names(notebooks).items():
        try:
            if not is_executed(output_dir / notebook):
                skipped.append(notebook)
                continue
            render_notebook_html(output_dir / notebook, folder / name, exporter)
            rendered[notebook] = name
        except Exception as err:  # one broken notebook must not cost the reader the rest of the report
            failed[notebook] = f"{type(err).__name__}: {err}"
    page = _index_html(output_dir, study, built, rendered, failed, skipped, folder)
    return write_atomic(folder / "index.html", lambda tmp: Path(tmp).write_text(page, encoding="utf-8"))
