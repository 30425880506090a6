"""The explorer's figures: the joint angles over phase at one (speed, incline), redrawn in place on every query,
and a continuous walk over time. Pure drawing: curves in, PNG bytes or a figure out."""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from gaitlib.evaluation.labels import label

from .sources import NearestTask

if TYPE_CHECKING:
    from .estimate import Estimate

PHASE = np.arange(150) / 149
BASELINE_STYLE = {"basis": dict(color="0.45", lw=0.9, ls="-"), "interp": dict(color="0.45", lw=0.9, ls=":")}
DPI = 80


@dataclass
class Curves:
    """What one redraw shows: the query, the model's curve, the data at the nearest grid task, the baselines."""

    speed_mps: float
    incline_deg: float
    model: np.ndarray                      # (150, J) degrees
    data: NearestTask
    baselines: dict[str, np.ndarray] = field(default_factory=dict)
    personal: np.ndarray | None = None     # (150, J): the personalized curve, when one is chosen

    def frame(self, joints: tuple[str, ...], model_name: str) -> pd.DataFrame:
        """The curves on screen as a table: phase, then per joint the model, personalized, data and baselines."""
        columns = {"phase": PHASE, "speed_mps": self.speed_mps, "incline_deg": self.incline_deg}
        drawn = {model_name: self.model, "personalized": self.personal, "data_mean": self.data.mean,
                 "data_se": self.data.se, **self.baselines}
        for name, values in drawn.items():
            if values is not None:
                columns |= {f"{joint}_{name}": values[:, j] for j, joint in enumerate(joints)}
        return pd.DataFrame(columns).assign(data_speed_mps=self.data.task[0], data_incline_deg=self.data.task[1])


def png(figure: Figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


class PhaseFigure:
    """Hip, knee and ankle over phase, and a map of the task plane: the live view of the explorer.

    The axes, ticks and legends are rendered once; a redraw restores that background and draws only what
    moves (the curves, the SE band, the marks and the title) onto it, matplotlib's blitting, so that it costs a
    small part of a full render."""

    def __init__(self, joints: tuple[str, ...], train_tasks, test_tasks, y_limits: dict[str, tuple[float, float]]):
        self.joints = joints
        self.figure = Figure(figsize=(13.5, 3.6), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        axes = self.figure.subplots(1, len(joints) + 1, width_ratios=[3] * len(joints) + [2])
        self.joint_axes, self.task_axes = axes[:-1], axes[-1]
        self.lines: dict[str, list] = {name: [] for name in ("model", "personal", "data", *BASELINE_STYLE)}
        self.bands: list = [None] * len(joints)
        for ax, joint in zip(self.joint_axes, joints):
            self.lines["data"].append(ax.plot(PHASE, np.zeros_like(PHASE), color="k", lw=1, label="data mean ± SE")[0])
            for name, style in BASELINE_STYLE.items():
                self.lines[name].append(ax.plot(PHASE, np.zeros_like(PHASE), label=label(name), **style)[0])
            self.lines["model"].append(ax.plot(PHASE, np.zeros_like(PHASE), color="C0", lw=2, label="model")[0])
            self.lines["personal"].append(ax.plot(PHASE, np.zeros_like(PHASE), color="C3", lw=1.8, ls="--",
                                                  label="personalized")[0])
            ax.set(xlim=(0, 1), ylim=y_limits[joint], xlabel="gait phase", ylabel=f"{joint} angle (deg)")
            ax.grid(alpha=0.3)
        train, test = np.asarray(train_tasks, float).reshape(-1, 2), np.asarray(test_tasks, float).reshape(-1, 2)
        self.task_axes.plot(train[:, 0], train[:, 1], "o", color="C0", label="trained task")
        if len(test):
            self.task_axes.plot(test[:, 0], test[:, 1], "o", mfc="none", color="C1", label="test task")
        self.nearest_mark = self.task_axes.plot([], [], "s", mfc="none", color="k", ms=11, label="data drawn")[0]
        self.query_mark = self.task_axes.plot([], [], "x", color="C3", ms=10, mew=2.5, label="query")[0]
        self.task_axes.set(xlabel="speed (m/s)", ylabel="incline (deg)", title="task plane")
        self.task_axes.legend(loc="upper left", fontsize=7, bbox_to_anchor=(1.0, 1.0))
        self.task_axes.grid(alpha=0.3)
        self.title = self.figure.suptitle(" ", fontsize=10)
        self.figure.subplots_adjust(left=0.05, right=0.9, bottom=0.15, top=0.87, wspace=0.38)
        for artist in self._moving():
            artist.set_animated(True)
        self._backgrounds: dict[bool, object] = {}  # the static render, with and without "personalized" listed

    def _moving(self) -> list:
        return [line for lines in self.lines.values() for line in lines] + [self.nearest_mark, self.query_mark,
                                                                              self.title]

    def update(self, curves: Curves, title: str) -> bytes:
        """Set every line to ``curves`` and render: the PNG of the new view."""
        for j, ax in enumerate(self.joint_axes):
            self.lines["model"][j].set_ydata(curves.model[:, j])
            self.lines["data"][j].set_ydata(curves.data.mean[:, j])
            for name in BASELINE_STYLE:
                values = curves.baselines.get(name)
                self.lines[name][j].set_visible(values is not None)
                if values is not None:
                    self.lines[name][j].set_ydata(values[:, j])
            self.lines["personal"][j].set_visible(curves.personal is not None)
            if curves.personal is not None:
                self.lines["personal"][j].set_ydata(curves.personal[:, j])
            if self.bands[j] is not None:
                self.bands[j].remove()
            mean, se = curves.data.mean[:, j], curves.data.se[:, j]
            self.bands[j] = ax.fill_between(PHASE, mean - se, mean + se, color="k", alpha=0.15, lw=0,
                                            animated=True)
        self.query_mark.set_data([curves.speed_mps], [curves.incline_deg])
        self.nearest_mark.set_data([curves.data.task[0]], [curves.data.task[1]])
        self.title.set_text(title)
        personal = curves.personal is not None
        if personal not in self._backgrounds:  # rendered once per legend: everything but the moving artists
            names = ["data", *BASELINE_STYLE, "model", *(["personal"] if personal else [])]
            shown = [self.lines[name][0] for name in names]
            self.joint_axes[0].legend(handles=shown, loc="upper left", fontsize=7, framealpha=0.8)
            self.canvas.draw()
            self._backgrounds[personal] = self.canvas.copy_from_bbox(self.figure.bbox)
        self.canvas.restore_region(self._backgrounds[personal])
        for artist in [*self.bands, *self._moving()]:
            if artist.get_visible():
                self.figure.draw_artist(artist)
        buffer = io.BytesIO()
        Image.fromarray(np.asarray(self.canvas.buffer_rgba())[..., :3]).save(buffer, format="png", compress_level=1)
        return buffer.getvalue()


def y_limits(mean: np.ndarray, se: np.ndarray, joints: tuple[str, ...], margin_deg: float = 8.0) -> dict:
    """Fixed axis limits per joint from the data at every task (T, 150, J), so a change of query moves the
    curves, not the axes."""
    low, high = np.nanmin(mean - se, axis=(0, 1)), np.nanmax(mean + se, axis=(0, 1))
    return {joint: (float(low[j] - margin_deg), float(high[j] + margin_deg)) for j, joint in enumerate(joints)}


def walk_figure(walk: pd.DataFrame, joints: tuple[str, ...], title: str,
                personal: pd.DataFrame | None = None, estimate: "Estimate | None" = None,
                walk_label: str = "model") -> Figure:
    """A continuous walk (``gaitlib.deploy.walking.continuous_walk``, or a recording in its columns): speed and
    incline over time, then each joint's angle (``walk_label``), with the stride boundaries (heel strikes) marked.
    With ``estimate`` (``explore.estimate.Estimate``): the angles the filter measured, then its phase, phase error,
    speed and incline against the truth, its RMSEs in the caption below."""
    rows = len(joints) + (4 if estimate is not None else 1)
    # the estimate's taller figure has fixed margins: the constrained layout's solver would double its render time
    figure = Figure(figsize=(13.5, 5.2 if estimate is None else 10.5), dpi=DPI,
                    layout="constrained" if estimate is None else None)
    axes = figure.subplots(rows, 1, sharex=True)
    if estimate is not None:
        figure.subplots_adjust(left=0.07, right=0.985, top=0.965, bottom=0.095, hspace=0.18)
    time_s = walk["time_s"].to_numpy()
    strikes = time_s[np.flatnonzero(np.diff(walk["stride"].to_numpy())) + 1]
    joint_axes = axes[1:] if estimate is None else axes[:len(joints)]
    if estimate is None:
        axes[0].plot(time_s, walk["speed_mps"], color="C2")
        axes[0].set_ylabel("speed (m/s)", color="C2")
        twin = axes[0].twinx()
        twin.plot(time_s, walk["incline_deg"], color="C4")
        twin.set_ylabel("incline (deg)", color="C4")
    for ax, joint in zip(joint_axes, joints):
        if estimate is not None and f"{joint}_deg" in estimate.measured:
            ax.plot(time_s, estimate.measured[f"{joint}_deg"], color="0.55", lw=0.6, label="measured (IMU noise)")
        ax.plot(time_s, walk[joint], color="C0", lw=1.2, label=walk_label)
        if personal is not None:
            ax.plot(time_s, personal[joint], color="C3", lw=1.0, ls="--", label="personalized")
        ax.set_ylabel(f"{joint} (deg)")
    joint_axes[0].legend(loc="upper right", fontsize=7)
    if estimate is not None:
        _estimate_rows(axes[len(joints):], time_s, estimate)
    for ax in axes:
        ax.vlines(strikes, 0, 1, transform=ax.get_xaxis_transform(), color="0.8", lw=0.6, zorder=0)
    axes[-1].set_xlabel("time (s); grey lines: heel strikes (phase wraps from 1 to 0)"
                        + ("" if estimate is None else f"\n{estimate.caption()}"))
    figure.suptitle(title, fontsize=10)
    return figure


def _estimate_rows(axes, time_s: np.ndarray, estimate: "Estimate") -> None:
    """Phase, its error (% of the cycle), speed and incline: the filter's estimate (blue) on the truth (black)."""
    truth, states = estimate.truth_states(), estimate.states
    phase_ax, error_ax, speed_ax, incline_ax = axes
    phase_ax.plot(time_s, truth[:, 0], color="k", lw=1.0, label="truth")
    phase_ax.plot(time_s, states[:, 0], color="C0", lw=1.0, ls="--", label="estimate")
    phase_ax.set(ylabel="phase (cycles)", ylim=(-0.05, 1.05))
    phase_ax.legend(loc="upper right", fontsize=7, ncols=2)
    error_ax.axhline(0.0, color="k", lw=0.6)
    scored = time_s[estimate.scored]
    if len(scored):  # what the RMSEs cover
        error_ax.axvspan(scored[0], scored[-1], color="C3", alpha=0.07, lw=0)
    error_ax.plot(time_s, 100.0 * estimate.phase_error, color="C3", lw=1.0)
    error_ax.set_ylabel("phase error\n(% of cycle)")
    for ax, k, name in ((speed_ax, 2, "speed (m/s)"), (incline_ax, 3, "incline (deg)")):
        ax.plot(time_s, truth[:, k], color="k", lw=1.0)
        ax.plot(time_s, states[:, k], color="C0", lw=1.0, ls="--")
        ax.set_ylabel(name)
