"""The seed pool's analysis (docs/reproducibility.md): its vectorised verdicts are the study's rule, and the committed
pool is what the page says it is."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gaitlib.evaluation import statistics as st
from gaitlib.experiments import seed_pool_analysis as analysis

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.parametrize("bounds", [(0.0, np.inf), (0.25, 0.55)])
def test_the_vectorised_verdicts_are_the_studys_rule(bounds):
    rng = np.random.default_rng(1)
    low = rng.normal(0.2, 0.3, 400)
    high = low + rng.uniform(0.0, 0.5, 400)
    open_low = bounds == (0.0, np.inf)
    expected = [st.verdict_in_range(st.Interval((lo + hi) / 2, lo, hi, 5), *bounds, open_low=open_low)
                for lo, hi in zip(low, high)]
    assert list(analysis.verdicts(low, high, bounds, 5)) == expected
    assert set(analysis.verdicts(low, high, bounds, st.MIN_SEEDS - 1)) == {"inconclusive"}


def test_every_subset_or_enough_of_them():
    assert len(analysis.subsets(20)) == 15504 and len(analysis.subsets(12)) == 792
    drawn = analysis.subsets(30, 10)
    assert len(drawn) == analysis.MAX_SUBSETS and (np.diff(drawn, axis=1) > 0).all()  # sorted, no repeats


def test_the_committed_pool():
    seeds = pd.read_csv(DOCS / "seed_pool.csv")
    counts = seeds.groupby("model")["seed"].nunique().to_dict()
    assert counts["dnn"] == counts["lstm"] == counts["gru"] == 20 and counts["bigru"] >= 10
    curves = pd.read_csv(DOCS / "seed_pool_epochs.csv")
    assert (curves["epoch"] % 10 == 0).all() and set(curves["model"]) == set(counts)


def test_the_comparisons_are_made_on_the_seeds_that_trained_and_only_between_models_in_the_pool():
    """A made-up pool of known ratios: the GRU's E is 0.6 x the DNN's on every seed (r = 0.4: claim 1's direction and
    size hold), the LSTM's 0.9 x (r = 0.1: its direction holds, its size does not); no BiGRU. The DNN's seed 10
    failed (E 50): it, and the GRU's and LSTM's seeds 10 that it would pair with, are left out."""
    base = np.random.default_rng(3).uniform(1.5, 2.5, 9)
    rows = [{"model": model, "seed": seed, "E": E, "failed": False}
            for model, factor in (("dnn", 1.0), ("lstm", 0.9), ("gru", 0.6)) for seed, E in enumerate(base * factor, 1)]
    rows += [{"model": "dnn", "seed": 10, "E": 50.0, "failed": True},
             *({"model": model, "seed": 10, "E": 1.0, "failed": False} for model in ("lstm", "gru"))]
    table = analysis.comparison_table(pd.DataFrame(rows)).set_index(["a", "b", "check"])
    direction, size = "direction r > 0", "size r in [25 %, 55 %]"
    # claim 1's two checks for each of its comparisons; the BiGRU's comparisons are not made up
    assert sorted(table.index) == [("gru", "dnn", direction), ("gru", "dnn", size), ("lstm", "dnn", direction),
                                   ("lstm", "dnn", size)]
    assert (table["seeds"] == 9).all()
    assert table["r"].to_dict() == pytest.approx({("gru", "dnn", direction): 0.4, ("gru", "dnn", size): 0.4,
                                                  ("lstm", "dnn", direction): 0.1, ("lstm", "dnn", size): 0.1})
    assert table["full_verdict"].to_dict() == {("gru", "dnn", direction): "holds", ("gru", "dnn", size): "holds",
                                               ("lstm", "dnn", direction): "holds",
                                               ("lstm", "dnn", size): "does not hold"}


POOL_SCRIPT = """
import os, sys, time
from gaitlib.experiments.seed_pool import worker_pool
pool = worker_pool(1)
print(pool.submit(os.getpid).result(), flush=True)
time.sleep(120)
"""


def test_a_killed_pool_leaves_no_worker(tmp_path, child_processes):
    """SIGKILL of the pool's process (no cleanup runs) ends its workers too: none trains on unseen."""
    import os
    import signal
    import subprocess
    import sys
    import time

    parent = subprocess.Popen([sys.executable, "-c", POOL_SCRIPT], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())
        os.kill(worker, 0)  # alive while its parent is
        parent.kill()
        parent.wait(timeout=30)
        end = time.monotonic() + 20
        while time.monotonic() < end:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            os.kill(worker, signal.SIGKILL)
            raise AssertionError(f"worker {worker} outlived its killed pool by 20 s")
    finally:
        parent.kill()
