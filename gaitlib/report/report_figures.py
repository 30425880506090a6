"""The figures only the report draws, over the whole study: E per model (the headline), each seed's training loss,
the predicted surfaces (F5/F6), the continuous walk (F7) and personalization (F8). Each takes data and returns its
matplotlib Figure; nothing is shown, saved or read from an output folder here."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from gaitlib.common.runs import PROPOSED
from gaitlib.evaluation.labels import label
from gaitlib.evaluation.row_order import BASELINES

from .figures import UNITS

CASE_COLOURS = {1: "tab:blue", 2: "tab:orange"}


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
