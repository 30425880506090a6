"""The paper's tables T3-T8 (STUDY.md section 7), computed from the errors.csv files the runs leave behind.

Every table is a tidy DataFrame (one row per observation); T3/T4 also come wide
(rows: tasks with their split; columns: model x joint), as the paper prints them.
Models appear with the proposed loss; the baselines (basis, fsm, interp) appear as
rows of T3-T7 with loss ''. Whatever runs are missing are simply absent, and
``missing_runs`` names them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .baselines import BASELINE_NAMES
from .config import Study, list_cases, load_study, task_key
from .metrics import ERROR_COLUMNS
from .plots import synthetic_label
from .runs import PROPOSED, baseline_dir, read_source, run_dir, study_runs, write_atomic, write_csv

BASELINES = BASELINE_NAMES
LEVEL_TASK = (1.0, 0.0)  # the paper's T7 and F3/F4 task: 1.0 m/s, 0 deg
STAT_COLUMNS = ["mean_train", "max_train", "mean_test", "max_test"]
RUN_COLUMNS = ["case", "model", "loss", "kind", "path"]
COLLECTED_COLUMNS = ["case", "model", "loss", "kind", *ERROR_COLUMNS]
# Paper numbering: (per-task g table, summary table) per case.
TABLE_IDS = {1: ("T3", "T5"), 2: ("T4", "T6")}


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


def find_runs(output_dir: Path | str) -> pd.DataFrame:
    """Every run and baseline folder present: case, model, loss, kind ('model'/'baseline'), path."""
    output_dir = Path(output_dir)
    rows = []
    for case, case_path in _case_dirs(output_dir / "runs"):
        for run in _visible_dirs(case_path):
            if "-" in run.name:
                model, loss = run.name.rsplit("-", 1)
                rows.append((case, model, loss, "model", run))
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
    by = [c for c in ["case", "model", "loss", "speed", "incline", "split", "joint"] if c in frame.columns]

    def key(column: pd.Series) -> pd.Series:
        return _rank(column, keys[column.name]) if column.name in keys else column

    return frame.sort_values(by, key=key, kind="stable").reset_index(drop=True)


def read_errors(path: Path | str) -> pd.DataFrame:
    """One errors.csv, checked for the contract's columns."""
    frame = pd.read_csv(path)
    missing = set(ERROR_COLUMNS) - set(frame.columns)
    if missing:
        raise ValueError(f"{path}: lacks columns {sorted(missing)} (expected {ERROR_COLUMNS})")
    return frame[ERROR_COLUMNS]


def collect_errors(output_dir: Path | str, study: Study | None = None) -> pd.DataFrame:
    """All errors.csv under output_dir: case, model, loss, kind, speed, incline, split, joint, g."""
    study = study or load_study()
    frames = []
    for run in find_runs(output_dir).itertuples():
        path = Path(run.path) / "errors.csv"
        if path.is_file():
            frames.append(read_errors(path).assign(case=run.case, model=run.model, loss=run.loss, kind=run.kind))
    if not frames:
        return pd.DataFrame(columns=COLLECTED_COLUMNS)
    return _sorted(pd.concat(frames, ignore_index=True)[COLLECTED_COLUMNS], study)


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


def missing_runs(output_dir: Path | str, study: Study | None = None) -> list[str]:
    """Expected run folders with no errors.csv, as paths relative to output_dir."""
    errors = collect_errors(output_dir, study)
    have = set(zip(errors["case"], errors["model"], errors["loss"]))
    return [run_label(*row) for row in expected_runs(study).itertuples(index=False)
            if (row.case, row.model, row.loss) not in have]


def _paper_rows(errors: pd.DataFrame, case: int | None = None) -> pd.DataFrame:
    """The rows T3-T7 show: models with the proposed loss, and the baselines."""
    rows = errors[(errors["kind"] == "baseline") | (errors["loss"] == PROPOSED)]
    return rows if case is None else rows[rows["case"] == case]


def g_table(errors: pd.DataFrame, case: int, study: Study | None = None) -> pd.DataFrame:
    """T3/T4 tidy: per-task g for every model (proposed loss) and baseline and joint, in one case."""
    study = study or load_study()
    columns = ["case", "speed", "incline", "split", "model", "kind", "joint", "g"]
    return _sorted(_paper_rows(errors, case)[columns], study)


def g_table_wide(tidy: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T3/T4 as the paper prints them: index (speed, incline, split), columns (model, joint)."""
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


def _summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Mean and max of g over train and over test tasks per run and joint (NaN where a split has no tasks)."""
    keys = ["case", "model", "loss", "kind", "joint"]
    stats = rows.groupby([*keys, "split"], sort=False)["g"].agg(["mean", "max"]).unstack("split")
    stats.columns = [f"{stat}_{split}" for stat, split in stats.columns]
    return stats.reindex(columns=STAT_COLUMNS).reset_index()


def summary_table(errors: pd.DataFrame, case: int, study: Study | None = None) -> pd.DataFrame:
    """T5/T6: mean and max of g over train and over test tasks, per model (proposed loss) / baseline and joint."""
    study = study or load_study()
    rows = _paper_rows(errors, case)
    if rows.empty:
        return pd.DataFrame(columns=["case", "model", "kind", "joint", *STAT_COLUMNS])
    return _sorted(_summary(rows), study).drop(columns="loss")


def level_walking_table(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T7: g at 1.0 m/s, 0 deg per model (proposed loss) / baseline and joint, one g (and split) column per case."""
    study = study or load_study()
    rows = _paper_rows(errors)
    at_task = [task_key(s, i) == task_key(*LEVEL_TASK) for s, i in zip(rows["speed"], rows["incline"])]
    rows = rows[np.asarray(at_task, dtype=bool)]
    if rows.empty:
        return pd.DataFrame(columns=["model", "kind", "joint"])
    wide = rows.pivot_table(index=["model", "kind", "joint"], columns="case", values=["g", "split"],
                            aggfunc="first")
    wide.columns = [f"{value}_case{case}" for value, case in wide.columns]
    cases = sorted(set(rows["case"]))
    wide = wide.reindex(columns=[f"{v}_case{c}" for c in cases for v in ("split", "g")]).reset_index()
    return _sorted(wide, study)


def loss_ablation_table(errors: pd.DataFrame, study: Study | None = None) -> pd.DataFrame:
    """T8: DNN with each loss (proposed, mae, mse): mean and max of g over train and test tasks, per case and joint."""
    study = study or load_study()
    rows = errors[(errors["kind"] == "model") & (errors["model"] == "dnn")]
    if rows.empty:
        return pd.DataFrame(columns=["case", "model", "loss", "joint", *STAT_COLUMNS])
    return _sorted(_summary(rows), study).drop(columns="kind")


def is_synthetic(output_dir: Path | str) -> bool:
    """Whether the targets are the synthetic stand-in; without data/source.json, assume so rather than pass as real."""
    try:
        return bool(read_source(output_dir).get("synthetic", True))
    except FileNotFoundError:
        return True


def caption(title: str, synthetic: bool, note: str = "") -> str:
    return synthetic_label(title, synthetic) + (f". {note}" if note else "")


def _write_markdown(frame: pd.DataFrame, path: Path, text: str) -> Path:
    body = frame.to_markdown(index=False, floatfmt=".2f") if len(frame) else "_No runs found for this table._"
    return write_atomic(path, lambda tmp: Path(tmp).write_text(f"**{text}**\n\n{body}\n"))


def styled_g_table(wide: pd.DataFrame, text: str) -> "pd.io.formats.style.Styler":
    """T3/T4 as a Styler: test-task rows in bold, as the paper marks them."""
    def bold_test(row: pd.Series) -> list[str]:
        return ["font-weight: bold" if row.name[2] == "test" else ""] * len(row)

    return (wide.style.apply(bold_test, axis=1).format(precision=2, na_rep="-")
            .set_caption(text + " (bold: test tasks)")
            .set_table_styles([{"selector": "td, th", "props": "padding: 2px 6px; border: 1px solid #ccc;"},
                               {"selector": "", "props": "border-collapse: collapse;"}]))


def _write_table(frame: pd.DataFrame, folder: Path, name: str, text: str) -> list[Path]:
    return [write_csv(frame, folder / f"{name}.csv"), _write_markdown(frame, folder / f"{name}.md", text)]


def write_tables(output_dir: Path | str, study: Study | None = None) -> list[Path]:
    """Write T3-T8 (CSV + Markdown; T3/T4 also wide CSV, tidy CSV and styled HTML) and missing_runs.csv to tables/."""
    study = study or load_study()
    output_dir = Path(output_dir)
    folder = output_dir / "tables"
    synthetic = is_synthetic(output_dir)
    errors = collect_errors(output_dir, study)
    missing = missing_runs(output_dir, study)
    note = f"{len(missing)} expected run(s) missing, see missing_runs.csv" if missing else ""
    written = [write_csv(pd.DataFrame({"missing": missing}), folder / "missing_runs.csv")]
    cases = sorted(set(expected_runs(study)["case"]) | set(errors["case"]))
    for case in cases:
        g_id, summary_id = TABLE_IDS.get(case, ("Tg", "Tsummary"))
        tidy = g_table(errors, case, study)
        wide = g_table_wide(tidy, study)
        text = caption(f"{g_id}: maximum error statistic g per task, Case {case}", synthetic, note)
        name = f"{g_id}_g_case{case}"
        written += _write_table(flat_columns(wide), folder, name, text)
        written.append(write_csv(tidy, folder / f"{name}_tidy.csv"))
        html = styled_g_table(wide, text).to_html(doctype_html=True)
        written.append(write_atomic(folder / f"{name}.html", lambda tmp: Path(tmp).write_text(html)))
        text = caption(f"{summary_id}: summary statistic (mean, max of g over train / test tasks), Case {case}",
                       synthetic, note)
        written += _write_table(summary_table(errors, case, study), folder, f"{summary_id}_summary_case{case}", text)
    text = caption("T7: g at 1.0 m/s, 0 deg, Case 1 and Case 2", synthetic, note)
    written += _write_table(level_walking_table(errors, study), folder, "T7_level_walking", text)
    text = caption("T8: impact of the loss function (DNN; mean, max of g over train / test tasks)", synthetic, note)
    written += _write_table(loss_ablation_table(errors, study), folder, "T8_loss_ablation", text)
    return written
