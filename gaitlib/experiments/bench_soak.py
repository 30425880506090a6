"""The explorer's soak: many slider moves through its Python API (``Explorer.set_query`` then ``draw``, as the
notebook's sliders do), the process's memory before and after, and whether the redraws slow down: the median of
the last 100 redraws against the first 100's, in wall and in CPU time (the CPU time's ratio holds when other work
starts or stops beside the soak). A leak or a growing figure shows as memory or as those ratios."""

from __future__ import annotations

import gc
import time
from pathlib import Path

import numpy as np
import pandas as pd

MOVES = 1000
WINDOW = 100  # redraws at each end compared
GOLDEN = 0.6180339887498949  # each move goes somewhere new over the whole range, never a short repeating cycle


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def measure(output_dir: Path | str, moves: int = MOVES) -> pd.DataFrame:
    """One row: the run, ``moves`` slider moves (speed and incline over the trained range), the resident memory
    after the first redraw and after the last (MB, after a garbage collection), the redraws that answered (a PNG),
    and the median redraw of the last ``WINDOW`` over the first ``WINDOW``'s, wall and CPU seconds. Empty without a
    trained run."""
    from gaitlib.evaluation.run_models import find_run_models
    from gaitlib.explore import Explorer

    runs = [run for run in find_run_models(output_dir) if run.kind == "model"]
    if not runs:
        return pd.DataFrame()
    run = min(runs, key=lambda r: (r.case, r.model, r.loss))
    explorer = Explorer(output_dir, model=f"{run.model}-{run.loss}", case=run.case, encoding=run.encoding)
    (low_s, high_s), (low_i, high_i) = (explorer.controller.trained_ranges[k] for k in ("speed_mps", "incline_deg"))
    explorer.draw()  # the static background is rendered once, before memory is first read
    gc.collect()
    before = _rss_mb()
    start = len(explorer.redraw_seconds)
    answered, cpu_seconds = 0, []
    for k in range(1, moves + 1):
        speed = low_s + (high_s - low_s) * ((k * GOLDEN) % 1.0)
        incline = low_i + (high_i - low_i) * ((k * GOLDEN * GOLDEN) % 1.0)
        explorer.set_query(speed, incline)
        began = time.process_time()
        image, _ = explorer.draw()
        cpu_seconds.append(time.process_time() - began)
        answered += bool(image)
    gc.collect()
    after = _rss_mb()
    seconds = np.array(explorer.redraw_seconds[start:]) * 1e3
    window = min(WINDOW, len(seconds) // 2)
    cpu_ms = np.array(cpu_seconds) * 1e3
    return pd.DataFrame([{
        "run": run.label, "moves": moves, "answered": answered, "rss_before_mb": before, "rss_after_mb": after,
        "rss_growth_mb": after - before, "first_median_ms": float(np.median(seconds[:window])),
        "last_median_ms": float(np.median(seconds[-window:])),
        "last_to_first": float(np.median(seconds[-window:]) / np.median(seconds[:window])),
        "first_median_cpu_ms": float(np.median(cpu_ms[:window])),
        "last_median_cpu_ms": float(np.median(cpu_ms[-window:])),
        "last_to_first_cpu": float(np.median(cpu_ms[-window:]) / np.median(cpu_ms[:window]))}])


def section(frame: pd.DataFrame) -> list[str]:
    """The bench page's section on the soak."""
    if frame.empty:
        return ["## The explorer's soak", "", "No trained run: run the study first (`make study`).", ""]
    row = frame.iloc[0]
    return ["## The explorer's soak", "",
            f"{int(row.moves)} slider moves on {row.run} through `Explorer.set_query` and `draw`: "
            f"{int(row.answered)} redraws answered; resident memory {row.rss_before_mb:.1f} MB after the first "
            f"redraw, {row.rss_after_mb:.1f} MB after the last ({row.rss_growth_mb:+.1f} MB); the median of the "
            f"last {WINDOW} redraws {row.last_median_ms:.1f} ms against the first {WINDOW}'s "
            f"{row.first_median_ms:.1f} ms ({row.last_to_first:.2f}x); in CPU time {row.last_median_cpu_ms:.1f} ms "
            f"against {row.first_median_cpu_ms:.1f} ms ({row.last_to_first_cpu:.2f}x).", ""]
