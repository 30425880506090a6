"""The batch runner end to end on a reduced grid: outputs, resumption, and a failing job."""

import subprocess
import sys

import pandas as pd

from conftest import KERNEL, REPO


def batch(output_dir, *args):
    command = [sys.executable, "-m", "gaitlib.batch", "--profile", "smoke", "--cases", "1",
               "--output-dir", str(output_dir), "--kernel", KERNEL, "--seed", "3", *args]
    return subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=900)


def test_batch_runs_resumes_and_reports_failures(tmp_path):
    out = tmp_path / "outputs"
    first = batch(out, "--models", "dnn", "nosuchmodel", "--jobs", "2")
    assert first.returncode == 1, first.stdout + first.stderr
    assert "FAILED train case1 nosuchmodel-proposed" in first.stdout
    assert "unknown model 'nosuchmodel'" in (out / "logs" / "train_case1_nosuchmodel-proposed.log").read_text() + \
        (out / "logs" / "train_case1_nosuchmodel-proposed.ipynb").read_text()
    assert "6 ok, 1 failed of 7 jobs" in first.stdout
    # Every other job's outputs are complete, with its executed notebook beside them.
    for loss in ("proposed", "mae", "mse"):
        folder = out / "runs" / "case1" / f"dnn-{loss}"
        assert len(pd.read_csv(folder / "errors.csv")) == 81 and (folder / "02_train.ipynb").is_file()
    for name in ("basis", "fsm", "interp"):
        assert len(pd.read_csv(out / "baselines" / "case1" / name / "errors.csv")) == 81
    assert (out / "data" / "01_preprocess.ipynb").is_file()
    for table in ("T3_g_case1.csv", "T3_g_case1.html", "T5_summary_case1.csv", "T5_summary_case1.md",
                  "T7_level_walking.csv", "T8_loss_ablation.csv", "claims.csv"):
        assert (out / "tables" / table).is_file(), table
    assert (out / "figures" / "F2_mean_se.png").is_file() and (out / "figures" / "F3_predictions_case1.png").is_file()
    index = (out / "reports" / "index.html").read_text()
    assert "data:image/png;base64" in index and "runs-case1-dnn-proposed.html" in index
    assert "SYNTHETIC" in index
    assert not list(out.rglob(".*.tmp-*"))  # no scratch folders left behind

    # A rerun skips what is complete; only the failing job runs (and fails) again.
    before = (out / "runs" / "case1" / "dnn-proposed" / "errors.csv").stat().st_mtime_ns
    second = batch(out, "--models", "dnn", "nosuchmodel")
    assert "6 skipped, 1 failed of 7 jobs" in second.stdout, second.stdout
    assert (out / "runs" / "case1" / "dnn-proposed" / "errors.csv").stat().st_mtime_ns == before
    assert second.returncode == 1
