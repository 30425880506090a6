"""Figures of the study (matplotlib / seaborn). Each returns its Figure; nothing is shown or saved here."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

# No backend is forced here: in a notebook the inline backend must stay; scripts and
# tests without a display get Agg from matplotlib's own fallback (or MPLBACKEND).
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from gaitlib.common.config import Study, task_key
from gaitlib.common.runs import ERRORS_SEEDS, PROPOSED, run_dir, seed_dir, study_for, write_figure
from gaitlib.data.preprocess import Targets, load_targets
from gaitlib.evaluation.failures import RULES
from gaitlib.evaluation.labels import LABELS, label, synthetic_label
from gaitlib.evaluation.paper_tables import LEVEL_TASK
from gaitlib.evaluation.row_order import BASELINES, model_order
from gaitlib.evaluation.runs_found import ENCODINGS, find_runs

if TYPE_CHECKING:  # built by the evaluation stage and handed in, never imported at run time
    from gaitlib.evaluation.study_tables import StudyTables

UNITS = {"hip": "hip flexion (deg)", "knee": "knee flexion (deg)", "ankle": "ankle dorsiflexion (deg)"}
FIGURE_IDS = {1: "F3", 2: "F4"}  # prediction figures per case, as the paper numbers them
CASE_COLOURS = {1: "tab:blue", 2: "tab:orange"}
__all__ = ["LABELS", "label", "synthetic_label"]


def mean_se_figure(targets: Targets, task: tuple[float, float] = (1.0, 0.0)) -> plt.Figure:
    """F2: inter-subject mean +/- SE at one task, one panel per joint."""
    row = targets.index(task)
    fig, axes = plt.subplots(1, len(targets.joints), figsize=(4 * len(targets.joints), 3.4), sharex=True)
    phase = targets.phase * 100
    for j, (ax, joint) in enumerate(zip(np.atleast_1d(axes), targets.joints)):
        mean, se = targets.mean[row, :, j], targets.se[row, :, j]
        ax.fill_between(phase, mean - se, mean + se, color="tab:red", alpha=0.35, label="mean +/- SE")
        ax.plot(phase, mean, color="tab:blue", label="inter-subject mean")
        ax.set(title=joint, xlabel="gait phase (% of stride)", ylabel=UNITS.get(joint, f"{joint} (deg)"))
    np.atleast_1d(axes)[0].legend(loc="best", fontsize="small")
    fig.suptitle(synthetic_label(f"F2: mean trajectory +/- SE at {task[0]:g} m/s, {task[1]:g} deg",
                                 targets.synthetic))
    fig.tight_layout()
    return fig


def task_overview_figure(targets: Targets) -> plt.Figure:
    """All tasks' mean trajectories, one panel per joint and speed, coloured by incline."""
    frame = targets.to_frame()
    frame["phase (%)"] = frame["phase"] * 100
    grid = sns.relplot(data=frame, x="phase (%)", y="mean", hue="incline", row="joint", col="speed",
                       kind="line", palette="coolwarm", height=2.4, aspect=1.5,
                       facet_kws={"sharey": "row"})
    grid.set_axis_labels("gait phase (% of stride)", "angle (deg)")
    grid.legend.set_title("incline (deg)")
    title = f"All {len(targets.tasks)} tasks: inter-subject mean trajectories"
    grid.figure.suptitle(synthetic_label(title, targets.synthetic))
    grid.figure.tight_layout()
    return grid.figure


def learning_curves_figure(history: pd.DataFrame, title: str) -> plt.Figure:
    """Loss per epoch (log scale) for every loss column of a training history."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for column in [c for c in history.columns if c != "epoch"]:
        ax.plot(history["epoch"], history[column], label=column)
    ax.set(yscale="log", xlabel="epoch", ylabel="loss (log scale)", title=title)
    ax.legend()
    fig.tight_layout()
    return fig


def g_heatmap_figure(errors: pd.DataFrame, title: str, split: str | None = None) -> plt.Figure:
    """Per-task g (eq. 13) over the speed x incline grid, one panel per joint; test tasks boxed if split='test'."""
    joints = list(dict.fromkeys(errors["joint"]))
    fig, axes = plt.subplots(1, len(joints), figsize=(4.6 * len(joints), 2.6))
    for ax, joint in zip(np.atleast_1d(axes), joints):
        rows = errors[errors["joint"] == joint]
        if split:
            rows = rows.assign(g=rows["g"].where(rows["split"] == split))
        grid = rows.pivot_table(index="speed", columns="incline", values="g", dropna=False)
        sns.heatmap(grid, ax=ax, annot=True, fmt=".1f", cmap="viridis", cbar_kws={"label": "g (max |error| / SE)"},
                    annot_kws={"fontsize": 7})
        splits = rows.pivot_table(index="speed", columns="incline", values="split", aggfunc="first")
        for (i, speed) in enumerate(grid.index):
            for (k, incline) in enumerate(grid.columns):
                if splits.loc[speed, incline] == "test":
                    ax.add_patch(plt.Rectangle((k, i), 1, 1, fill=False, edgecolor="white", lw=1.5))
        ax.set(title=joint, xlabel="incline (deg)", ylabel="speed (m/s)")
    fig.suptitle(f"{title} (white boxes: test tasks)")
    fig.tight_layout()
    return fig


def _at_task(frame: pd.DataFrame, task: tuple[float, float]) -> pd.DataFrame:
    speed, incline = task_key(*task)
    # isclose, not ==: a CSV round trip may leave 1.0000000001.
    return frame[np.isclose(frame["speed"], speed) & np.isclose(frame["incline"], incline)]


def predictions_figure(targets: Targets, predictions: dict[str, pd.DataFrame], title: str,
                       task: tuple[float, float] = (1.0, 0.0), baselines: tuple[str, ...] = ()) -> plt.Figure:
    """F3/F4: each model's predictions.csv at one task against the data mean +/- SE, one panel per joint."""
    row = targets.index(task)
    phase = targets.phase * 100
    fig, axes = plt.subplots(1, len(targets.joints), figsize=(5 * len(targets.joints), 4), sharex=True)
    colours = sns.color_palette("tab10", n_colors=max(len(predictions), 1))
    for j, (ax, joint) in enumerate(zip(np.atleast_1d(axes), targets.joints)):
        mean, se = targets.mean[row, :, j], targets.se[row, :, j]
        ax.fill_between(phase, mean - se, mean + se, color="0.75", label="data mean +/- SE")
        ax.plot(phase, mean, color="black", lw=2, label="data mean")
        for colour, (name, frame) in zip(colours, predictions.items()):
            rows = _at_task(frame, task)
            rows = rows[rows["joint"] == joint].sort_values("phase")
            ax.plot(rows["phase"] * 100, rows["pred"], color=colour, lw=1.2, label=label(name),
                    ls="--" if name in baselines else "-")
        ax.set(title=joint, xlabel="gait phase (% of stride)", ylabel=UNITS.get(joint, f"{joint} (deg)"))
    handles, names = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 6), fontsize="small",
               bbox_to_anchor=(0.5, -0.02))
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def wireframe_figure(surfaces: dict[str, pd.DataFrame], joints: tuple[str, ...], title: str,
                     count: int = 30) -> plt.Figure:
    """F5/F6: each model's surface.csv (phase x incline at 1.0 m/s) as wireframes, a row per model, a column per
    joint."""
    fig = plt.figure(figsize=(4.6 * len(joints), 3.8 * len(surfaces)))
    for r, (name, surface) in enumerate(surfaces.items()):
        for j, joint in enumerate(joints):
            ax = fig.add_subplot(len(surfaces), len(joints), r * len(joints) + j + 1, projection="3d")
            grid = surface[surface["joint"] == joint].pivot_table(index="incline", columns="phase", values="pred")
            phase, incline = np.meshgrid(grid.columns.to_numpy() * 100, grid.index.to_numpy())
            # rcount/ccount thin the 150 x 150 mesh to a readable wireframe; the data are not resampled.
            ax.plot_wireframe(phase, incline, grid.to_numpy(), rcount=count, ccount=count, lw=0.5,
                              color=sns.color_palette("tab10")[j % 10])
            ax.set(title=f"{label(name)}: {joint}", xlabel="gait phase (%)", ylabel="incline (deg)",
                   zlabel=UNITS.get(joint, f"{joint} (deg)"))
            ax.view_init(elev=25, azim=-60)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.5 / fig.get_figheight()))  # leave the suptitle its own band
    return fig


def error_figure(E_table: pd.DataFrame, per_seed: pd.DataFrame, title: str,
                 models: list[str] | None = None) -> plt.Figure:
    """The headline: E per learned model (proposed loss) with its 95 % CI over seeds, Case 1 and Case 2 side
    by side, the baselines as reference lines; beside it, each seed's E as a strip plot."""
    learned = E_table[(E_table["kind"] == "model") & (E_table["loss"] == PROPOSED)]
    models = models or [m for m in dict.fromkeys(learned["model"])]
    cases = sorted(set(E_table["case"]))
    fig, (ax, strip_ax) = plt.subplots(1, 2, figsize=(13, 4.6), sharey=True,
                                       gridspec_kw={"width_ratios": [1.15, 1]})
    x = np.arange(len(models))
    width = 0.8 / max(len(cases), 1)
    for k, case in enumerate(cases):
        colour = CASE_COLOURS.get(case, f"C{k}")
        rows = learned[learned["case"] == case].set_index("model").reindex(models)
        offset = (k - (len(cases) - 1) / 2) * width
        low = (rows["E"] - rows["ci_low"]).to_numpy()
        high = (rows["ci_high"] - rows["E"]).to_numpy()
        ax.errorbar(x + offset, rows["E"], yerr=np.vstack([low, high]), fmt="o", color=colour, capsize=4,
                    label=f"Case {case} (mean, 95 % CI)")
        for baseline, style in zip(BASELINES, ("--", ":", "-.")):
            value = E_table[(E_table["case"] == case) & (E_table["model"] == baseline)]["E"]
            if len(value):
                for axis in (ax, strip_ax):
                    axis.axhline(float(value.iloc[0]), color=colour, ls=style, lw=1, alpha=0.8,
                                 label=f"{label(baseline)}, Case {case}" if axis is ax else None)
    ax.set_xticks(x, [label(m) for m in models], rotation=30, ha="right")
    ax.set(ylabel="E: mean test-task g (max |error| / SE)", title="E per model, 95 % CI over seeds")
    handles, names = ax.get_legend_handles_labels()
    seeds = per_seed[(per_seed["kind"] == "model") & (per_seed["loss"] == PROPOSED)]
    seeds = seeds.assign(model_label=seeds["model"].map(label), case_label="Case " + seeds["case"].astype(str))
    if len(seeds):
        sns.stripplot(data=seeds, x="model_label", y="E", hue="case_label", order=[label(m) for m in models],
                      hue_order=[f"Case {c}" for c in cases], dodge=True, jitter=0.15, ax=strip_ax,
                      palette=[CASE_COLOURS.get(c, f"C{k}") for k, c in enumerate(cases)])
        strip_ax.legend(fontsize="x-small", title=None)
    strip_ax.set(xlabel="", title="E of each seed")
    strip_ax.tick_params(axis="x", labelrotation=30)
    for tick in strip_ax.get_xticklabels():
        tick.set_horizontalalignment("right")
    ax.set_ylim(bottom=0)
    # Below the panels, so that no legend hides a point.
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 4), fontsize="small", frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05 + 0.035 * ((len(names) + 3) // 4), 1, 1))
    return fig


def training_figure(final: pd.DataFrame, title: str) -> plt.Figure:
    """Each trained run's kept training loss (``best_loss``) per seed (log scale), one panel per case, failed
    seeds (docs/study.md 16) as red crosses labelled with the rule they broke, and beside each run's seeds its
    no-skill loss and noise floor: whether training worked, at a glance."""
    names = [label(model) + ("" if loss == PROPOSED else f" ({loss})") + (" periodic" if enc != "linear" else "")
             for model, loss, enc in zip(final["model"], final["loss"], final["encoding"])]
    final = final.assign(run=names, failed=final["failed"].astype(bool),
                         best_loss=pd.to_numeric(final["best_loss"], errors="coerce"))
    cases = sorted(set(final["case"]))
    fig, axes = plt.subplots(1, max(len(cases), 1), figsize=(6.5 * max(len(cases), 1), 4.2), squeeze=False,
                             sharey=True)
    for ax, case in zip(axes[0], cases):
        mine = final[final["case"] == case]
        order = list(dict.fromkeys(mine["run"]))
        position = {name: k for k, name in enumerate(order)}
        finite = mine["best_loss"][np.isfinite(mine["best_loss"])]
        top = 2 * float(finite.max()) if len(finite) else 1.0  # where a non-finite loss is drawn: above the rest
        shown = mine.assign(y=mine["best_loss"].where(np.isfinite(mine["best_loss"]), top).clip(lower=1e-12))
        for failed, style in ((False, dict(marker="o", color="C0", label="seed")),
                              (True, dict(marker="x", color="red", s=70, label="failed seed (rule)"))):
            rows = shown[shown["failed"] == failed]
            if len(rows):
                ax.scatter([position[r] for r in rows["run"]], rows["y"], alpha=0.8, **style)
            for r in rows.itertuples() if failed else ():  # each failed seed named with its rule and numbers
                ax.annotate(f"seed {r.seed}, {r.failed_rule}: {r.best_loss:.3g} (floor {r.noise_floor:.3g}, "
                            f"median {r.siblings_median:.3g})", (position[r.run], r.y), xytext=(5, 3),
                            textcoords="offset points", color="red", fontsize="x-small")
        per_run = mine.groupby("run", sort=False)[["no_skill_loss", "noise_floor"]].median()
        for column, style in (("no_skill_loss", dict(color="0.4", label="no-skill loss")),
                              ("noise_floor", dict(color="C2", label="noise floor"))):
            values = pd.to_numeric(per_run[column], errors="coerce").dropna()
            if len(values):  # a short line beside the run's seeds; none where the run did not record it
                ax.scatter([position[r] + 0.25 for r in values.index], values, marker="_", s=200, **style)
        ax.set_xticks(range(len(order)), order, rotation=40, ha="right", fontsize="small")
        ax.set(yscale="log", title=f"Case {case}", ylabel="kept training loss (one point per seed)")
        ax.legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def write_training_figure(output_dir: Path | str, built: StudyTables) -> Path | None:
    """figures/training_final_loss.png: every trained seed's kept loss, failed seeds marked with their rule."""
    if built.final_losses.empty:
        return None
    rules = "; ".join(f"{rule}: {why}" for rule, why in RULES.items())
    title = synthetic_label(f"Training: each seed's kept training loss; red crosses: failed, with the rule broken\n"
                            f"(STUDY.md 16: {rules})", built.synthetic)
    fig = training_figure(built.final_losses, title)
    path = write_figure(fig, Path(output_dir) / "figures" / "training_final_loss.png")
    plt.close(fig)
    return path


def loso_figure(table: pd.DataFrame, title: str) -> plt.Figure:
    """RMSE against the held-out subject per model with its 95 % CI over subjects, one panel per
    setting, joints side by side; each joint's floor (the N-1 subjects' own mean) as a line."""
    settings = list(dict.fromkeys(table["setting"]))
    fig, axes = plt.subplots(1, len(settings), figsize=(6.5 * len(settings), 4.4), sharey=True, squeeze=False)
    rows = table[table["joint"] != "all"]
    joints = list(dict.fromkeys(rows["joint"]))
    for ax, setting in zip(axes[0], settings):
        mine = rows[rows["setting"] == setting]
        models = list(dict.fromkeys(mine["model"]))
        x = np.arange(len(models))
        for k, joint in enumerate(joints):
            colour = f"C{k}"
            part = mine[mine["joint"] == joint].set_index("model").reindex(models)
            offset = (k - (len(joints) - 1) / 2) * 0.22
            err = np.vstack([part["rmse_deg"] - part["ci_low"], part["ci_high"] - part["rmse_deg"]])
            ax.errorbar(x + offset, part["rmse_deg"], yerr=np.nan_to_num(err), fmt="o", color=colour, capsize=3,
                        label=f"{joint} (mean, 95 % CI over subjects)")
            ax.axhline(float(part["floor_rmse_deg"].mean()), color=colour, ls="--", lw=1,
                       label=f"{joint}: floor (N-1 mean)")
        ax.set_xticks(x, [label(m) for m in models], rotation=30, ha="right")
        ax.set(title=setting, ylabel="RMSE vs the held-out subject (deg)")
        ax.set_ylim(bottom=0)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize="small", frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    return fig


def walk_figure(walks: dict[str, pd.DataFrame], joints: tuple[str, ...], title: str,
                zoom_s: tuple[float, float] = (9.8, 10.2)) -> plt.Figure:
    """F7: hip, knee and ankle against time on a continuous walk, one line per model, stride
    boundaries marked; the right column zooms in on the heel strike at the walk's middle."""
    fig, axes = plt.subplots(len(joints), 2, figsize=(13, 2.6 * len(joints)), sharex="col",
                             gridspec_kw={"width_ratios": [3, 1]}, squeeze=False)
    first = next(iter(walks.values()))
    boundaries = first["time_s"][first["stride"].diff().fillna(0) != 0].to_numpy()
    for row, joint in enumerate(joints):
        for name, walk in walks.items():
            for ax in axes[row]:
                ax.plot(walk["time_s"], walk[joint], lw=1, label=name)
        for ax in axes[row]:
            for t in boundaries:
                ax.axvline(t, color="0.8", lw=0.6, zorder=0)
        axes[row][0].set_ylabel(UNITS.get(joint, joint))
        zoom = (first["time_s"] >= zoom_s[0]) & (first["time_s"] <= zoom_s[1])
        values = np.concatenate([w.loc[zoom, joint].to_numpy() for w in walks.values()])
        pad = max(0.5, 0.1 * np.ptp(values))
        axes[row][1].set_xlim(*zoom_s)
        axes[row][1].set_ylim(values.min() - pad, values.max() + pad)
    axes[0][0].legend(fontsize="small", loc="upper right")
    axes[0][1].set_title("zoom: heel strike at the middle", fontsize="small")
    axes[-1][0].set_xlabel("time (s); grey lines: stride boundaries (phase 1 -> 0)")
    axes[-1][1].set_xlabel("time (s)")
    speed, incline = first["speed_mps"], first["incline_deg"]
    fig.suptitle(f"{title}\nspeed {speed.min():.1f} -> {speed.max():.1f} m/s and incline {incline.min():g} -> "
                 f"{incline.max():g} deg and back, {first['stride'].max() + 1} strides at one stride per second")
    fig.tight_layout()
    return fig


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


def personal_figure(t10: pd.DataFrame, title: str) -> plt.Figure:
    """F8: RMSE against k per method, one panel per population model, with 95 % CIs over subjects; the
    population model's level and the LOSO floor as lines (docs/study.md 15); over all scored tasks."""
    if "tasks" in t10:
        t10 = t10[t10["tasks"] == "all"]
    models = list(dict.fromkeys(t10["model"]))
    columns = min(3, len(models))
    rows = int(np.ceil(len(models) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.4 * rows), sharey=True, squeeze=False)
    ks = [k for k in ("1", "2", "5", "all") if k in set(t10["k"].astype(str))]
    for ax, model in zip(axes.ravel(), models):
        mine = t10[t10["model"] == model]
        for n, method in enumerate(m for m in dict.fromkeys(mine["method"]) if m != "population"):
            part = mine[mine["method"] == method].set_index("k").reindex(ks)
            err = np.vstack([part["rmse_deg"] - part["ci_low"], part["ci_high"] - part["rmse_deg"]])
            ax.errorbar(np.arange(len(ks)) + 0.06 * (n - 1.5), part["rmse_deg"], yerr=np.nan_to_num(err),
                        marker="o", capsize=2, label=method, color=f"C{n + 1}")
        population = mine[mine["method"] == "population"]["rmse_deg"]
        if len(population):
            ax.axhline(float(population.mean()), color="C0", lw=1.2, label="population")
        ax.axhline(float(mine["floor_rmse_deg"].iloc[0]), color="0.4", ls="--", lw=1, label="LOSO floor")
        ax.set_xticks(range(len(ks)), ks)
        ax.set(title=label(model), xlabel="calibration strides k", ylabel="RMSE vs the person (deg)")
        ax.set_ylim(0, 1.12 * float(np.nanmax([mine["rmse_deg"].max(), mine["ci_high"].max()])))
    for ax in axes.ravel()[len(models):]:
        ax.set_visible(False)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=6, fontsize="small", frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    return fig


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
        title = synthetic_label("F8: personalisation from k strides at the calibration task\nRMSE against the "
                                "held-out person (mean over subjects, 95 % CI over subjects)", synthetic)
        fig = personal_figure(personal, title)
        written.append(write_figure(fig, output_dir / "figures" / "F8_personalization.png"))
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
