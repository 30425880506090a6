"""Bench row: what the CPU pins cost (``common.cpu_pins.CPU_PINS``; docs/reproducibility.md, "Across CPUs").

Seconds per epoch of the fast path (a GRU at the quick profile's batch size on a Case 1-sized epoch) in fresh
processes with the pins and without them (``GAITLIB_CPU_PINS=off``: each library picks its kernels by CPU),
alternated, the median of each, and their ratio. On a CPU without AVX-512 both choose the same kernels and the
ratio is about 1; on one with AVX-512 it is the price of computing what an AVX2 CPU computes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

from gaitlib.common.cpu_pins import CPU_PINS, PINS_VARIABLE, with_cpu_pins

ROUNDS = 2
EPOCHS = 5

_TIMING = """
import json, time
import numpy as np
from gaitlib.models.training import configure_threads
configure_threads(1)
from gaitlib.models import build_model
from gaitlib.models.losses import pack_targets
from gaitlib.models.training import fit, set_seed
rng = np.random.default_rng(1)
x = rng.random((2100, 3)).astype("float32")
y = (20 * np.sin(6 * x)).astype("float32")
set_seed(1)
model = build_model("gru", [64, 64], n_inputs=3)
history = fit(model, x, pack_targets(y, np.ones_like(y)), loss="proposed", learning_rate=0.01, batch_size=64,
              epochs={epochs} + 1, verbose=False, seed=1)
print("SECONDS " + json.dumps(history.attrs["epoch_seconds"][1:]))
"""


def _cpu_flags() -> str:
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        return "unknown"
    return "AVX-512" if "avx512f" in flags.split() else "AVX2, no AVX-512" if "avx2" in flags.split() else "no AVX2"


def _epoch_seconds(pinned: bool) -> float:
    env = {k: v for k, v in os.environ.items() if k not in CPU_PINS}
    env = with_cpu_pins(env) if pinned else {**env, PINS_VARIABLE: "off"}
    env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    done = subprocess.run([sys.executable, "-c", _TIMING.format(epochs=EPOCHS)], env=env, capture_output=True,
                          text=True, timeout=900)
    lines = [line for line in done.stdout.splitlines() if line.startswith("SECONDS ")]
    if done.returncode or not lines:
        raise RuntimeError(f"the pins' timing process failed ({done.returncode}): {done.stderr[-500:]}")
    seconds = json.loads(lines[-1].removeprefix("SECONDS "))
    return float(pd.Series(seconds).median())


def measure(rounds: int = ROUNDS) -> pd.DataFrame:
    """One row: median seconds per epoch pinned and unpinned (alternated, fresh processes), and their ratio."""
    pinned, free = [], []
    for _ in range(rounds):
        pinned.append(_epoch_seconds(True))
        free.append(_epoch_seconds(False))
    pinned_s, free_s = float(pd.Series(pinned).median()), float(pd.Series(free).median())
    return pd.DataFrame([{"cpu": _cpu_flags(), "pinned_s_per_epoch": pinned_s, "unpinned_s_per_epoch": free_s,
                          "pinned_over_unpinned": pinned_s / free_s, "rounds": rounds, "epochs": EPOCHS}])


def section(frame: pd.DataFrame | None) -> list[str]:
    if frame is None or frame.empty:
        return []
    row = frame.iloc[0]
    return ["## The CPU pins", "",
            f"A GRU's epoch on the fast path (2,100 samples, batch 64), in fresh processes alternated {row.rounds} "
            f"times: {row.pinned_s_per_epoch:.3f} s pinned, {row.unpinned_s_per_epoch:.3f} s with the libraries' "
            f"own choice of kernels; ratio {row.pinned_over_unpinned:.2f} on this CPU ({row.cpu}).", ""]
