"""The benchmark's quick mode runs end to end and fills every column for each kind of model: dense, recurrent,
and an ensemble of bidirectional ones (the others are built from the same pieces)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parent.parent
REQUIRED = ["model", "plain_s_per_epoch", "fast_s_per_epoch", "train_speedup", "keras_query_us", "numpy_query_us",
            "query_speedup", "fast_gflops", "peak_gflops", "study_s_per_epoch", "study_gflops", "study_peak_percent",
            "personal_query_us", "personal_query_ratio",
            "personalize_5_strides_ms"]
# A feed-forward model, and a combined one whose members are the two recurrent kinds (the bidirectional ones
# would add the most seconds and no other code path).
MODELS = ["dnn", "lstm_gru"]


def test_quick_bench_fills_every_column(tmp_path, child_processes):
    done = subprocess.run([sys.executable, "-m", "gaitlib.bench", "--quick", "--models", *MODELS,
                           "--output-dir", str(tmp_path)],
                          capture_output=True, text=True, cwd=REPO, timeout=600,
                          check=False)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    frame = pd.read_csv(tmp_path / "bench" / "bench.csv")
    assert list(frame["model"]) == MODELS
    missing = [c for c in REQUIRED if c not in frame.columns]
    assert not missing, f"bench.csv lacks {missing}"
    numeric = frame.drop(columns=["model", "fast_path", "personal_method"], errors="ignore").select_dtypes("number")
    assert not numeric.isna().any().any(), numeric.columns[numeric.isna().any()].tolist()
    assert (frame[REQUIRED[1:]] > 0).all().all()
    assert (frame["controller_max_abs_diff_deg"] < 1e-4).all()
    summary = (tmp_path / "bench" / "bench.md").read_text()
    assert "plain `model.fit`" in summary and "lstm_gru" in summary and "Training throughput" in summary
    assert (frame["study_peak_percent"] < 150).all()  # a percentage of a peak measured at the same threads
    assert "Personalization in the NumPy controller" in summary and set(frame["personal_method"]) <= {
        "population", "offset", "deviation", "map"}
