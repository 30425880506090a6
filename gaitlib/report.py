"""HTML reports: every executed notebook rendered without its code, and one self-contained index page.

``build_reports(output_dir)`` is what the batch runner calls last (after
notebooks/04_report.ipynb): it rewrites the tables and the claims check (cheap, and so
the page always agrees with the runs), draws the figures only if figures/ has none of
F3-F6 yet, renders the notebooks into reports/ and writes reports/index.html. Images are
embedded as base64 data URIs, so reports/ can be mailed or opened offline on its own.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import nbformat
import pandas as pd
from nbconvert import HTMLExporter

from . import claims, plots, tables
from .config import Study, load_study
from .runs import write_atomic

NOTEBOOK_FOLDERS = ("data", "runs", "baselines", "tables")
KEY_FIGURES = ("F2", "F3", "F4", "F5", "F6")
STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
.banner { background: #b00020; color: white; font-weight: bold; padding: 0.6em 1em; font-size: 1.2em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.5em 0; }
caption { caption-side: top; font-weight: bold; text-align: left; padding: 0.3em 0; }
"""


def _exporter() -> HTMLExporter:
    # exclude_input hides the code; embed_images inlines images that markdown cells reference by path.
    return HTMLExporter(exclude_input=True, exclude_input_prompt=True, exclude_output_prompt=True,
                        embed_images=True)


def render_notebook_html(ipynb: Path | str, html_path: Path | str, exporter: HTMLExporter | None = None) -> Path:
    """One notebook to HTML with its code hidden and its images embedded, written atomically."""
    ipynb = Path(ipynb)
    notebook = nbformat.read(ipynb, as_version=4)
    body, _ = (exporter or _exporter()).from_notebook_node(notebook, resources={"metadata": {
        "name": ipynb.stem, "path": str(ipynb.parent)}})
    return write_atomic(html_path, lambda tmp: Path(tmp).write_text(body, encoding="utf-8"))


def is_executed(ipynb: Path | str) -> bool:
    """Whether a notebook has been run: some code cell has an execution count or outputs."""
    notebook = nbformat.read(Path(ipynb), as_version=4)
    return any(cell.get("execution_count") is not None or cell.get("outputs")
               for cell in notebook.cells if cell.cell_type == "code")


def find_notebooks(output_dir: Path | str) -> list[Path]:
    """Notebooks under data/, runs/, baselines/, tables/, relative to output_dir; hidden/temporary folders skipped."""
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


def _frame_html(frame: pd.DataFrame, title: str) -> str:
    if frame.empty:
        return f"<h3>{html.escape(title)}</h3><p><em>No runs found for this table.</em></p>"
    return f"<h3>{html.escape(title)}</h3>" + frame.to_html(index=False, float_format="{:.2f}".format,
                                                            na_rep="-", border=0)


def _figures(folder: Path, prefix: str) -> list[Path]:
    return sorted(folder.glob(f"{prefix}_*.png")) if folder.is_dir() else []


def _index_html(output_dir: Path, study: Study, rendered: dict[Path, str], failed: dict[Path, str],
                skipped: list[Path]) -> str:
    synthetic = tables.is_synthetic(output_dir)
    title = plots.synthetic_label("Gait-model study: report", synthetic)
    errors = tables.collect_errors(output_dir, study)
    missing = tables.missing_runs(output_dir, study)
    figures = output_dir / "figures"
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{STYLE}</style></head><body>"]
    if synthetic:
        parts.append("<div class='banner'>SYNTHETIC DATA: every number and figure below comes from the synthetic "
                     "stand-in, not from the Embry et al. recordings.</div>")
    parts.append(f"<h1>{html.escape(title)}</h1>")
    parts.append(f"<p>Output folder: <code>{html.escape(str(output_dir))}</code>. "
                 f"{len(errors.groupby(['case', 'model', 'loss'])) if len(errors) else 0} run(s) found.</p>")
    parts.append("<h2>Notebooks</h2><ul>")
    parts += [f"<li><a href='{html.escape(name)}'>{html.escape(str(nb))}</a></li>" for nb, name in rendered.items()]
    parts += [f"<li>{html.escape(str(nb))}: not rendered ({html.escape(why)})</li>" for nb, why in failed.items()]
    parts += [f"<li>{html.escape(str(nb))}: not executed, skipped</li>" for nb in skipped]
    if not (rendered or failed or skipped):
        parts.append("<li>No notebooks found.</li>")
    parts.append("</ul>")
    if missing:
        parts.append(f"<h2>Missing runs</h2><p>{len(missing)} expected run(s) have no errors.csv; "
                     "the tables and claims below use what exists.</p><ul>")
        parts += [f"<li><code>{html.escape(m)}</code></li>" for m in missing]
        parts.append("</ul>")
    parts.append(f"<h2>Claims check</h2><p>Statistic: {html.escape(claims.STATISTIC)}. The rules are documented in gaitlib/claims.py.</p>")
    parts.append(_frame_html(claims.check_claims(errors, study).drop(columns="statistic"),
                             "Claims (STUDY.md section 10)"))
    parts.append("<h2>Summary statistics</h2>")
    for case in sorted(set(tables.expected_runs(study)["case"]) | set(errors["case"])):
        g_id, summary_id = tables.TABLE_IDS.get(case, ("Tg", "Tsummary"))
        parts.append(_frame_html(tables.summary_table(errors, case, study),
                                 f"{summary_id}: summary statistic, Case {case}"))
        tidy = tables.g_table(errors, case, study)
        if len(tidy):
            styled = tables.styled_g_table(tables.g_table_wide(tidy, study), f"{g_id}: g per task, Case {case}")
            parts.append(f"<details><summary>{g_id}: g per task, Case {case}</summary>{styled.to_html()}</details>")
    parts.append(_frame_html(tables.level_walking_table(errors, study), "T7: g at 1.0 m/s, 0 deg"))
    parts.append(_frame_html(tables.loss_ablation_table(errors, study), "T8: impact of the loss function (DNN)"))
    parts.append("<h2>Figures</h2>")
    shown = [path for prefix in KEY_FIGURES for path in _figures(figures, prefix)]
    parts += [_image(path, path.stem) for path in shown]
    if not shown:
        parts.append("<p><em>No figures found.</em></p>")
    heatmaps = _figures(figures, "heatmap")
    if heatmaps:
        parts.append("<details><summary>Heat maps of test-task g per model</summary>")
        parts += [_image(path, path.stem) for path in heatmaps]
        parts.append("</details>")
    parts.append("</body></html>")
    return "\n".join(parts)


def build_reports(output_dir: Path | str, study: Study | None = None) -> Path:
    """Render every executed notebook into reports/, write reports/index.html; return its path."""
    study = study or load_study()
    output_dir = Path(output_dir)
    folder = output_dir / "reports"
    tables.write_tables(output_dir, study)
    claims.write_claims(output_dir, study)
    if not any(_figures(output_dir / "figures", prefix) for prefix in KEY_FIGURES[1:]):
        plots.write_figures(output_dir, study)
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
    page = _index_html(output_dir, study, rendered, failed, skipped)
    return write_atomic(folder / "index.html", lambda tmp: Path(tmp).write_text(page, encoding="utf-8"))
