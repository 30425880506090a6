"""Figures of the study (matplotlib / seaborn). Each returns its Figure; nothing is shown or saved here."""

from __future__ import annotations

import matplotlib



import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from .preprocess import Targets

UNITS = {"hip": "hip flexion (deg)", "knee": "knee flexion (deg)", "ankle": "ankle dorsiflexion (deg)"}


def synthetic_label(title: str, synthetic: bool) -> str:
    """Prefix a title so nothing made from the stand-in passes for the real data."""
    return f"SYNTHETIC DATA: {title}" if synthetic else title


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
    grid.figure.suptitle(synthetic_label("All 27 tasks: inter-subject mean trajectories", targets.synthetic))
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
    """Per-task g (eq. 13) over the speed x incline grid, one panel per joint; train tasks hatched out if split='test'."""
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
