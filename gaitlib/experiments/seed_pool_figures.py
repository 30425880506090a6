"""The seed pool's figures (docs/images): each seed's E with 5-seed intervals, and E against epochs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.evaluation.statistics import t_interval

from .seed_pool_analysis import LABELS, SUBSET, _old_mean, _pool


def figures(seeds: pd.DataFrame, curves: pd.DataFrame, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    pool = _pool(seeds)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, E in enumerate(pool.values()):
        values = E.to_numpy()
        ax.scatter(np.full(len(values), i) + np.linspace(-0.08, 0.08, len(values)), values, s=14, color="0.3",
                   zorder=3, label="a seed's E" if i == 0 else None)
        ax.hlines(values.mean(), i - 0.15, i + 0.45, color="black", lw=1, label="mean of all seeds" if i == 0 else None)
        for j, start in enumerate(range(0, min(len(values), 20) - SUBSET + 1, SUBSET)):
            pick = values[start:start + SUBSET]
            for offset, (name, method, color) in enumerate((("old", _old_mean, "tab:red"),
                                                            ("new", t_interval, "tab:blue"))):
                low, high = (float(np.asarray(v).ravel()[0]) for v in method(pick[None, :]))
                xpos = i + 0.18 + 0.07 * j + 0.03 * offset
                ax.vlines(xpos, low, high, color=color, lw=2,
                          label=(f"5 seeds {'percentile bootstrap (old)' if name == 'old' else 'Student t (new)'}"
                                 if i == 0 and j == 0 else None))
    ax.set_xticks(range(len(pool)), [LABELS.get(m, m) for m in pool])
    ax.set_ylabel("E (Case 1, test tasks)")
    ax.set_title("The seed pool: each seed's E, and the 95 % intervals of seeds 1-5, 6-10, 11-15, 16-20")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    points = folder / "seed_pool_E.png"
    fig.savefig(points, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(pool), figsize=(3.2 * len(pool), 3.4), sharey=True)
    for ax, model in zip(np.atleast_1d(axes), pool):
        mine = curves[curves["model"] == model]
        bad = set(seeds.loc[(seeds["model"] == model) & seeds["failed"].astype(bool), "seed"])
        for seed, curve in mine.groupby("seed"):
            ax.plot(curve["epoch"], curve["E"], color="tab:red" if seed in bad else "0.75", lw=0.7,
                    ls="--" if seed in bad else "-")
        kept = mine[~mine["seed"].isin(bad)].groupby("epoch")["E"]
        enough = kept.count() >= max(1, kept.count().max() // 2)  # while half the seeds still train
        if len(mine):
            ax.plot(*zip(*sorted(kept.median()[enough].items())), color="black", lw=1.5,
                    label="median over the seeds that trained,\nwhile half of them run")
        stop = seeds.loc[seeds["model"] == model, "epochs"].median()
        ax.axvline(stop, color="tab:red", ls="--", lw=1, label=f"median stop ({stop:.0f})")
        ax.set_title(LABELS.get(model, model))
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("E on the test tasks (analysis only)")
    fig.tight_layout()
    epochs = folder / "seed_pool_epochs.png"
    fig.savefig(epochs, dpi=110)
    plt.close(fig)
    return [points, epochs]
