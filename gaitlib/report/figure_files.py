"""The report's figures as files: which runs each figure shows, its caption, and the PNGs under
``<output_dir>/figures/`` (the figures themselves are drawn by ``figures`` and ``report_figures``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import pandas as pd

from gaitlib.common.config import Study
from gaitlib.common.runs import ERRORS_SEEDS, PROPOSED, run_dir, seed_dir, study_for, write_figure
from gaitlib.data.preprocess import load_targets
from gaitlib.evaluation.failures import RULES
from gaitlib.evaluation.labels import label, synthetic_label
from gaitlib.evaluation.paper_tables import LEVEL_TASK
from gaitlib.evaluation.row_order import BASELINES, model_order
from gaitlib.evaluation.runs_found import ENCODINGS, find_runs

from .figures import g_heatmap_figure, loso_figure, mean_se_figure, predictions_figure
from .report_figures import error_figure, personal_figure, training_figure, walk_figure, wireframe_figure

if TYPE_CHECKING:  # built by the evaluation stage and handed in, never imported at run time
    from gaitlib.evaluation.study_tables import StudyTables


FIGURE_IDS = {1: "F3", 2: "F4"}  # prediction figures per case, as the paper numbers them


def write_training_figure(output_dir: Path | str, built: StudyTables) -> Path | None:
    """figures/training_final_loss.png: every trained seed's kept loss, failed seeds marked with their rule."""
    if built.final_losses.empty:
        return None
    rules = "; ".join(f"{rule}: {why}" for rule, why in RULES.items())
    title = synthetic_label(f"Training: each seed's kept training loss; red crosses: failed, with the rule broken\n"
                            f"(docs/study.md 16: {rules})", built.synthetic)
    fig = training_figure(built.final_losses, title)
    path = write_figure(fig, Path(output_dir) / "figures" / "training_final_loss.png")
    plt.close(fig)
    return path


def _read_each(runs: pd.DataFrame, filename: str, output_dir: Path) -> dict[str, pd.DataFrame]:
    """{model or baseline: its CSV} for the runs that have the file; a learned model's from its first seed."""
    found = {}
    for row in runs.itertuples():
        path = Path(row.path) / filename
        if row.kind == "model":
            seed = shown_seed(Path(row.path))
            path = seed_dir(output_dir, row.case, row.model, row.loss, seed) / filename if seed else None
        if path is not None and path.is_file():
            found[row.model] = pd.read_csv(path)
    return found


def shown_seed(run_folder: Path) -> int | None:
    """The seed whose predictions a figure shows: the first in the run's errors_seeds.csv."""
    path = run_folder / ERRORS_SEEDS
    if not path.is_file():
        return None
    seeds = pd.read_csv(path, usecols=["seed"])["seed"]
    return int(seeds.iloc[0]) if len(seeds) else None


def write_error_figure(output_dir: Path | str, built: StudyTables, study: Study | None = None) -> Path | None:
    """figures/E_per_model.png, the report's headline figure; None when no learned run exists."""
    study = study or study_for(output_dir)
    E_table = built.E
    if not (E_table["kind"] == "model").any():
        return None
    profiles = list(built.profiles())
    mixed = (f"\nruns made with {len(profiles)} profiles ({', '.join(profiles)}): not comparable across them"
             if len(profiles) > 1 else "")
    title = synthetic_label("E per model, Case 1 and Case 2 (learned: mean and 95 % CI over seeds; lines: "
                            "baselines)", built.synthetic) + mixed
    models = [m for m in study.model_names if m in set(E_table["model"])]
    fig = error_figure(E_table, built.E_per_seed, title, models)
    path = write_figure(fig, Path(output_dir) / "figures" / "E_per_model.png")
    plt.close(fig)
    return path


def best_learned_run(output_dir: Path | str, E_table: pd.DataFrame, encoding: str,
                     case: int = 1) -> tuple[str, Path] | None:
    """(model, its first seed's folder) of the learned model (proposed loss) with the lowest E in ``case``;
    ``E_table``: ``e_statistic.error_table`` of the runs with that phase encoding."""
    learned = E_table[(E_table["kind"] == "model") & (E_table["loss"] == PROPOSED) & (E_table["case"] == case)]
    if learned.empty:
        return None
    model = str(learned.loc[learned["E"].idxmin(), "model"])
    folder = run_dir(output_dir, case, model, PROPOSED, encoding)
    seed = shown_seed(folder)
    return (model, folder / f"seed{seed}") if seed is not None else None


def write_beyond_figures(output_dir: Path | str, built: StudyTables, study: Study | None = None) -> list[Path]:
    """F7 (the continuous walk through the NumPy controller of the best linear and the best periodic
    model of Case 1, first seed) and figures/loso.png, each when its runs exist (docs/study.md 13-14)."""
    from gaitlib.deploy import controller
    from gaitlib.deploy.walking import continuous_walk, walk_inputs

    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    synthetic = built.synthetic
    written = []
    walks = {}
    for encoding in ENCODINGS:
        best = best_learned_run(output_dir, built.E_by_encoding[encoding], encoding)
        if best is not None and (best[1] / "controller.npz").is_file():
            name = f"{label(best[0])}, {encoding} phase ({best[1].name})"
            walks[name] = continuous_walk(controller.load(best[1] / "controller.npz"), walk_inputs(
                speed_mps=(min(study.speeds), max(study.speeds)),  # the walk stays on the data's grid
                incline_deg=(min(study.inclines), max(study.inclines))))
    if walks:
        title = synthetic_label("F7: a continuous walk through the NumPy controller, best linear and best "
                                "periodic model by E in Case 1", synthetic)
        fig = walk_figure(walks, study.joints, title)
        written.append(write_figure(fig, output_dir / "figures" / "F7_continuous_walk.png"))
        plt.close(fig)
    table = built.loso
    if len(table):
        budget = built.loso_budget
        title = synthetic_label("Leave one subject out: RMSE against the held-out subject (mean over subjects, "
                                "95 % CI over subjects); dashed: the floor", synthetic) + (
            f"\n{budget}" if budget else "")
        fig = loso_figure(table, title)
        written.append(write_figure(fig, output_dir / "figures" / "loso.png"))
        plt.close(fig)
    personal = getattr(built, "personal", pd.DataFrame())
    if len(personal):
        title = synthetic_label("F8: personalization from k strides at the calibration task\nRMSE against the "
                                "held-out person (mean over subjects, 95 % CI over subjects)", synthetic)
        fig = personal_figure(personal, title)
        written.append(write_figure(fig, output_dir / "figures" / "F8_personalization.png"))
        plt.close(fig)
    trace = getattr(built, "estimation_trace", pd.DataFrame())
    if len(trace):
        from .estimation_figure import estimation_figure

        title = synthetic_label("F9: online estimation over one walk: estimated (solid) and true (dashed) phase, "
                                "speed and incline", synthetic)
        fig = estimation_figure(trace, title)
        written.append(write_figure(fig, output_dir / "figures" / "F9_estimation.png"))
        plt.close(fig)
    return written


def write_figures(output_dir: Path | str, built: StudyTables, study: Study | None = None,
                  heatmaps: bool = True) -> list[Path]:
    """The headline E figure, F2 (only if absent), F3/F4, F5/F6, F7 and LOSO and (unless heatmaps=False: they are
    the slow part) test-g heat maps per model and baseline, as PNGs in <output_dir>/figures/. Learned models are
    drawn from the first seed of their errors_seeds.csv; the heat maps show g averaged over seeds. ``built``: the
    report's tables (``gaitlib.evaluation.study_tables.build_tables``)."""
    study = study or study_for(output_dir)
    output_dir = Path(output_dir)
    folder = output_dir / "figures"
    synthetic = built.synthetic
    written: list[Path] = []

    def save(fig: plt.Figure, name: str) -> None:
        written.append(write_figure(fig, folder / name))
        plt.close(fig)

    errors = built.errors
    for path in (write_error_figure(output_dir, built, study), write_training_figure(output_dir, built)):
        if path is not None:
            written.append(path)
    targets = load_targets(output_dir, study) if (output_dir / "data" / "targets.csv").is_file() else None
    level = targets is not None and LEVEL_TASK in targets.tasks  # F2-F4's task, where the grid has it
    if level and not (folder / "F2_mean_se.png").is_file():
        # F2 belongs to the preprocessing notebook; drawn here only so the report is never without it.
        save(mean_se_figure(targets), "F2_mean_se.png")
    runs = find_runs(output_dir)
    paper = runs[(runs["kind"] == "baseline") | (runs["loss"] == PROPOSED)]
    order = model_order(study)
    paper = paper.assign(rank=paper["model"].map(lambda m: order.index(m) if m in order else len(order)))
    combined = set(study.ensembles)
    for case, rows in paper.sort_values(["case", "rank"]).groupby("case"):
        where = f"Case {case}, {LEVEL_TASK[0]:.1f} m/s"
        predictions = _read_each(rows, "predictions.csv", output_dir)
        if level and predictions:
            fid = FIGURE_IDS.get(case, "F3")
            title = synthetic_label(f"{fid}: predictions vs data mean +/- SE, {where}, "
                                    f"{LEVEL_TASK[1]:g} deg (learned models: first seed)", synthetic)
            save(predictions_figure(targets, predictions, title, LEVEL_TASK, BASELINES),
                 f"{fid}_predictions_case{case}.png")
        surfaces = _read_each(rows[rows["kind"] == "model"], "surface.csv", output_dir)
        for fid, names, what in (("F5", [m for m in surfaces if m not in combined], "single models"),
                                 ("F6", [m for m in surfaces if m in combined], "combined models")):
            if names:
                title = synthetic_label(f"{fid}: predicted surfaces over phase x incline, {what}, {where} "
                                        "(first seed)", synthetic)
                save(wireframe_figure({m: surfaces[m] for m in names}, study.joints, title),
                     f"{fid}_wireframes_case{case}.png")
        for row in rows.itertuples() if heatmaps else []:
            mine = errors[(errors["case"] == case) & (errors["model"] == row.model) & (errors["loss"] == row.loss)]
            if len(mine):
                mine = mine.groupby(["speed", "incline", "split", "joint"], as_index=False, sort=False)["g"].mean()
                title = synthetic_label(f"Test-task g of {label(row.model)}, Case {case} (mean over seeds)",
                                        synthetic)
                save(g_heatmap_figure(mine, title, split="test"), f"heatmap_test_g_case{case}_{row.model}.png")
    written += write_beyond_figures(output_dir, built, study)
    return written
