"""The figures each stage's notebook draws, which the report draws again: the data (F2, the task overview), one
run's learning curves and g per task, predictions against the data (F3/F4), LOSO. Each takes data and returns its
matplotlib Figure; nothing is shown, saved or read from an output folder here."""

from __future__ import annotations

# No backend is forced here: in a notebook the inline backend must stay; scripts and
# tests without a display get Agg from matplotlib's own fallback (or MPLBACKEND).
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from gaitlib.common.config import task_key
from gaitlib.data.preprocess import Targets
from gaitlib.evaluation.labels import label, synthetic_label

UNITS = {"hip": "hip flexion (deg)", "knee": "knee flexion (deg)", "ankle": "ankle dorsiflexion (deg)"}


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
