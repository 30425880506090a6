"""T11's figure (F9): one walk's estimated phase, speed and incline against the truth, for the best learned model
and the basis model (``gaitlib.evaluation.estimation_tables.trace_frame``)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import pandas as pd

PANELS = (("phase", "phase_est", "phase (cycles)"), ("speed_mps", "speed_est_mps", "speed (m/s)"),
          ("incline_deg", "incline_est_deg", "incline (deg)"))


def estimation_figure(trace: pd.DataFrame, title: str) -> plt.Figure:
    """Three panels over time: each model's estimate (solid) and the truth (dashed, black)."""
    fig, axes = plt.subplots(len(PANELS), 1, figsize=(9, 7), sharex=True)
    models = list(dict.fromkeys(trace["model"]))
    for ax, (truth, estimate, label) in zip(axes, PANELS):
        first = trace[trace["model"] == models[0]]
        ax.plot(first["time_s"], first[truth], "k--", lw=1.2, label="truth")
        for model in models:
            mine = trace[trace["model"] == model]
            ax.plot(mine["time_s"], mine[estimate], lw=1.0, label=f"{model} (seed {mine['seed'].iloc[0]:g})"
                    if pd.notna(mine["seed"].iloc[0]) else model)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(models) + 1)
    axes[-1].set_xlabel("time (s)")
    first = trace.iloc[0]
    fig.suptitle(f"{title}\n{first['subject']}, walk {first['trial']}", fontsize=10)
    fig.tight_layout()
    return fig
