"""The batch runner end to end on a reduced grid: seeds, outputs, resumption, stamps, the lock, a failing job."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from conftest import KERNEL, REPO, copy_outputs, failed_logs, run_batch, write_notebook


def command(output_dir, *args):
    return [sys.executable, "-m", "gaitlib.batch", "--profile", "smoke", "--cases", "1",
            "--output-dir", str(output_dir), "--kernel", KERNEL, *args]


batch = run_batch


def check_seed_run(folder, targets):
    """Each g equals max |mean - pred| / se recomputed from that seed's predictions.csv."""
    predictions = pd.read_csv(folder / "predictions.csv")
    errors = pd.read_csv(folder / "errors.csv")
    merged = targets.merge(predictions, on=["speed", "incline", "phase", "joint"])
    assert len(merged) == len(targets) == 27 * 150 * 3
    merged["ratio"] = (merged["mean"] - merged["pred"]).abs() / merged["se"]
    recomputed = merged.groupby(["speed", "incline", "joint"])["ratio"].max().sort_index()
    got = errors.set_index(["speed", "incline", "joint"])["g"].sort_index()
    np.testing.assert_allclose(got, recomputed, rtol=1e-9)
    for name in ("model.keras", "controller.npz", "params.yaml", "history.csv", "checksums.json"):
        assert (folder / name).is_file(), name


def test_batch_writes_seeds_tables_and_claims_and_reports_failures(smoke_batch):
    out, first = smoke_batch
    assert first.returncode == 1, first.stdout + first.stderr
    assert "seeds: main [1, 2], periodic [1, 2], loso [1];" in first.stdout  # every part's, named
    assert "FAILED train case1 nosuchmodel-proposed" in first.stdout
    log = out / "logs" / "train_case1_nosuchmodel-proposed"
    assert "unknown model 'nosuchmodel'" in log.with_suffix(".log").read_text() + log.with_suffix(".ipynb").read_text()
    assert "12 ok, 2 failed of 14 jobs" in first.stdout, failed_logs(out, first)
    ran = [line for line in first.stdout.splitlines() if line.strip().startswith(("ok  ", "FAILED "))]
    assert not [line for line in ran if "periodic" in line or " loso " in line or " personal " in line]  # --only main
    targets = pd.read_csv(out / "data" / "targets.csv")
    for run in ("dnn-proposed", "dnn-mae", "dnn-mse", "gru-proposed"):
        folder = out / "runs" / "case1" / run
        assert (folder / "02_train.ipynb").is_file()
        gathered = pd.read_csv(folder / "errors_seeds.csv")
        assert sorted(set(gathered["seed"])) == [1, 2] and len(gathered) == 2 * 81
        for seed in (1, 2):
            check_seed_run(folder / f"seed{seed}", targets)
            mine = gathered[gathered["seed"] == seed].drop(columns="seed").reset_index(drop=True)
            pd.testing.assert_frame_equal(mine, pd.read_csv(folder / f"seed{seed}" / "errors.csv"))
    # Seeds are paired and differ: seed 1 and seed 2 give different models.
    dnn = pd.read_csv(out / "runs" / "case1" / "dnn-proposed" / "errors_seeds.csv")
    assert not np.allclose(dnn[dnn["seed"] == 1]["g"], dnn[dnn["seed"] == 2]["g"])
    for name in ("basis", "fsm", "interp"):
        assert len(pd.read_csv(out / "baselines" / "case1" / name / "errors.csv")) == 81
    comparisons = pd.read_csv(out / "tables" / "comparisons.csv")
    assert list(comparisons.columns) == ["case", "a", "b", "reduction", "ci_low", "ci_high", "p_improvement",
                                         "n_seeds", "comparable", "n_failed", "failed_seeds",
                                         "reduction_without_failed", "ci_low_without_failed",
                                         "ci_high_without_failed", "p_improvement_without_failed",
                                         "n_seeds_without_failed", "direction_all", "direction_without_failed",
                                         "direction"]
    assert (comparisons["comparable"] == "yes").all()  # one batch, one profile: every pair made alike
    row = comparisons[(comparisons["a"] == "gru-proposed") & (comparisons["b"] == "dnn-proposed")].iloc[0]
    assert row.n_seeds == 2 and row.ci_low <= row.reduction <= row.ci_high
    claims = pd.read_csv(out / "tables" / "claims.csv", keep_default_na=False).set_index("id")
    from gaitlib.evaluation.statistics import base_verdict

    assert {base_verdict(v) for v in claims["verdict"]} <= {"holds", "does not hold", "inconclusive", "not run"}
    assert (claims.drop(index=4)["verdict"] == "not run").all()  # most models were not run
    assert claims.loc[4, "verdict"] != "not run"  # the loss ablation ran, on 2 seeds (MIN_SEEDS: they may decide)
    summary = pd.read_csv(out / "tables" / "T5_summary_case1.csv")
    assert (summary.loc[summary["kind"] == "model", "n_seeds"] == 2).all()
    index = (out / "reports" / "index.html").read_text()
    assert "data:image/png;base64" in index and "runs-case1-dnn-proposed.html" in index and "SYNTHETIC" in index
    record = json.loads((out / "batch.json").read_text())
    assert record["profile"] == "smoke" and record["seeds"] == [1, 2]
    assert not list(out.rglob(".*.tmp-*")) and not list((out / ".batch").glob("running-*"))
    assert (out / ".batch" / "lock").read_text() == ""  # released


def test_rerun_skips_what_is_done_and_reruns_what_was_changed(smoke_batch, tmp_path):
    shared_before = _tree_digest(smoke_batch[0])
    out = copy_outputs(smoke_batch[0], tmp_path / "outputs")  # the shared batch stays as it was
    seed_errors = out / "runs" / "case1" / "dnn-mae" / "seed2" / "errors.csv"
    model = out / "runs" / "case1" / "dnn-proposed" / "seed1" / "model.keras"
    before, model_time = seed_errors.read_text(), model.stat().st_mtime_ns
    second = batch(out, "--models", "dnn", "gru", "nosuchmodel", "--cases", "1", "2")
    assert "12 skipped, 2 failed of 14 jobs" in second.stdout, second.stdout
    assert model.stat().st_mtime_ns == model_time and second.returncode == 1
    # An output edited by hand: that job reruns (only the changed seed retrains, to the same numbers).
    seed_errors.write_text(before.replace("test", "train", 1))
    third = batch(out, "--models", "dnn", "gru", "nosuchmodel", "--cases", "1", "2")
    assert "ok  train case1 dnn-mae" in third.stdout and "outputs changed since the job finished" in third.stdout
    # The retrained seed gives back the very numbers, so nothing downstream (the report) reruns.
    assert "1 ok, 11 skipped, 2 failed of 14 jobs" in third.stdout, third.stdout + third.stderr
    assert seed_errors.read_text() == before
    executed = (out / "runs" / "case1" / "dnn-mae" / "02_train.ipynb").read_text()
    assert "seeds [1, 2] (1 reused)" in executed
    # Adding a seed trains only the new one (the GRU: one training job, where the DNN has three losses).
    gru = out / "runs" / "case1" / "gru-proposed" / "seed1" / "model.keras"
    gru_time = gru.stat().st_mtime_ns
    fourth = batch(out, "--models", "gru", "--seeds", "1", "2", "3")
    assert fourth.returncode == 0, fourth.stdout + fourth.stderr
    executed = (out / "runs" / "case1" / "gru-proposed" / "02_train.ipynb").read_text()
    assert "seeds [1, 2, 3] (2 reused)" in executed and gru.stat().st_mtime_ns == gru_time
    # ... on the copy: the shared batch's every file is as it was, and it has no seed 3
    assert _tree_digest(smoke_batch[0]) == shared_before
    assert not (smoke_batch[0] / "runs" / "case1" / "gru-proposed" / "seed3").exists()


def _tree_digest(folder) -> dict[str, tuple[int, int]]:
    """{path: (size, mtime)} of every file under ``folder``: what a rerun or an extension would change."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_numbers_do_not_depend_on_jobs(smoke_batch, tmp_path):
    """A notebook run by hand, alone and with TensorFlow's default thread environment, gives the very same
    errors as the batch's --jobs 2 (the cluster test compares two workers with it too)."""
    out, _ = smoke_batch
    reference = {seed: (out / "runs" / "case1" / "gru-proposed" / seed / "errors.csv").read_bytes()
                 for seed in ("seed1", "seed2")}
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS") and "OP_THREADS" not in k}
    by_hand = tmp_path / "hand"
    (by_hand / "data").mkdir(parents=True)
    for name in ("targets.csv", "source.json"):
        (by_hand / "data" / name).write_bytes((out / "data" / name).read_bytes())
    subprocess.run([sys.executable, "-m", "papermill", str(REPO / "notebooks" / "02_train.ipynb"),
                    str(by_hand / "02.ipynb"), "-k", KERNEL, "--cwd", str(REPO), "-p", "output_dir", str(by_hand),
                    "-p", "model", "gru", "-p", "profile", "smoke"], check=True, env=env, capture_output=True,
                   timeout=600)
    assert {seed: (by_hand / "runs" / "case1" / "gru-proposed" / seed / "errors.csv").read_bytes()
            for seed in reference} == reference


def wait_for(predicate, seconds=120):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.2)
    return False


def test_one_batch_per_output_folder(tmp_path, child_processes):
    out = tmp_path / "outputs"
    lock = out / ".batch" / "lock"
    first = subprocess.Popen(command(out, "--models", "dnn"), cwd=REPO, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        assert wait_for(lambda: lock.is_file() and lock.read_text().strip())
        holder = json.loads(lock.read_text())
        assert holder["pid"] == first.pid
        second = batch(out, "--models", "dnn")
        assert second.returncode == 3
        assert f"PID {first.pid}, started {holder['started']}" in second.stderr
        assert first.poll() is None  # the first batch goes on
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # the batch and its papermill children, as a crash would
        first.wait(timeout=60)
    # The lock a killed batch left is taken over, and the batch says whose it was.
    third = subprocess.Popen(command(out, "--models", "dnn"), cwd=REPO, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        line = ""
        end = time.monotonic() + 120
        while "took over the lock" not in line and time.monotonic() < end and third.poll() is None:
            line = third.stdout.readline()
        assert f"took over the lock left by PID {first.pid}" in line
    finally:
        os.killpg(third.pid, signal.SIGKILL)
        third.wait(timeout=60)


def test_stamps_see_code_data_and_outputs(tmp_path, monkeypatch):
    """A job reruns when the gaitlib source, the data file's content or its outputs changed after it ran."""
    from gaitlib.common.config import load_study
    from gaitlib.study import stamps
    from gaitlib.study.job_plan import Job

    data = tmp_path / "InclineExperiment.mat"
    data.write_bytes(b"first content")
    output = tmp_path / "out" / "targets.csv"
    output.parent.mkdir()
    output.write_text("a,b\n1,2\n")
    executed = tmp_path / "out" / "01.ipynb"
    executed.write_text("{}")
    job = Job("preprocess", "01_preprocess.ipynb", {"data_path": str(data)}, executed, [output],
              data_file=str(data))
    run = stamps.Stamps(tmp_path / "out", load_study())
    assert run.why(job) == "no record of a finished run"
    run.record(job)
    assert run.why(job) == ""
    output.write_text("a,b\n1,3\n")                                  # an output rewritten by hand
    assert run.why(job) == "outputs changed since the job finished: targets.csv"  # the files named
    run.record(job)
    data.write_bytes(b"other content")                              # new content at the same path
    assert run.why(job) == "data file changed"
    run.record(job)
    monkeypatch.setattr(stamps, "source_digest", lambda roots=None: "a fix in gaitlib")
    assert run.why(job) == "gaitlib source changed"
    cache = json.loads((tmp_path / "out" / ".batch" / "data_hashes.json").read_text())
    assert len(cache) == 1 and next(iter(cache.values())) == stamps.data_identity(data)["sha256"]


def test_seeds_have_one_grammar_and_name_their_part(study):
    from gaitlib.common.config import ParamsError, load_profile
    from gaitlib.common.profile import parse_seeds
    from gaitlib.study.training import chosen_seeds

    # the command line's words, a notebook's int or list: one grammar
    assert parse_seeds(["7", "9"]) == parse_seeds("7,9") == parse_seeds([7, 9]) == [7, 9]
    assert parse_seeds(["7"]) == parse_seeds("7,") == parse_seeds(7) == [7]
    with pytest.raises(ParamsError, match=r"^--seeds='x' \(from the command line\): expected one integer"):
        parse_seeds(["x"], "--seeds")
    assert chosen_seeds(None, None, (1, 2, 3)) == [1, 2, 3] and chosen_seeds(4, None, (1,)) == [4]
    assert chosen_seeds(4, [5, 6], (1,)) == [5, 6]  # seeds wins over seed
    smoke = load_profile("smoke", study)
    assert (smoke.main.seeds, smoke.periodic.seeds, smoke.loso.seeds) == ((1, 2), (1, 2), (1,))
    changed = smoke.with_seeds(main=["3"], loso=None)
    assert (changed.main.seeds, changed.periodic.seeds, changed.loso.seeds) == ((3,), (1, 2), (1,))
    with pytest.raises(ParamsError, match=r"^--loso-seeds=\[0, 1\]"):
        smoke.with_seeds(loso=["0", "1"])
    with pytest.raises(ParamsError, match=r"^--periodic-seeds=\[2, 2\].*repeated"):
        smoke.with_seeds(periodic="2,2")


def test_batch_help_names_the_part_each_seed_option_changes():
    help_text = subprocess.run([sys.executable, "-m", "gaitlib.batch", "--help"], capture_output=True, text=True,
                               check=True).stdout
    flat = " ".join(help_text.split())
    assert "--seeds SEEDS" in help_text or "--seeds SEEDS [SEEDS ...]" in flat
    for option, part in (("--seeds", "main runs"), ("--periodic-seeds", "periodic ablation"),
                         ("--loso-seeds", "leave-one-subject-out folds")):
        assert f"training seeds of the {part}" in flat and option in flat
    assert flat.count("it changes only this part") == 3


def test_a_kernel_that_did_not_start_is_started_again_and_a_failed_cell_is_not(tmp_path, monkeypatch, child_processes):
    """papermill's kernels started side by side can race for a port (papermill issue 511): such a run executed
    no cell, so the batch runs it again; a job that failed in a cell fails at once."""
    import sys

    from gaitlib.study import batch, runner
    from gaitlib.study.job_plan import Job

    # A kernel whose first start dies before it answers, as a kernel that lost the port race does.
    script = tmp_path / "flaky_kernel.py"
    script.write_text(f"import os, sys\nmarker = {str(tmp_path / 'started')!r}\n"
                      "if not os.path.exists(marker):\n    open(marker, 'w').close()\n    sys.exit(1)\n"
                      "os.execv(sys.executable, [sys.executable, '-m', 'ipykernel_launcher', '-f', sys.argv[1]])\n")
    spec = tmp_path / "jupyter" / "kernels" / "flaky"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({"argv": [sys.executable, str(script), "{connection_file}"],
                                                  "display_name": "flaky", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    done = tmp_path / "out" / "done.txt"
    ok = write_notebook(tmp_path / "ok.ipynb", "target = ''", "open(target, 'w').write('done')")
    bad = write_notebook(tmp_path / "bad.ipynb", "target = ''", "raise ValueError('a bad parameter')")
    run = runner.Runner(tmp_path / "out", "flaky", 1, force=False)
    job = run.run_job(Job("flaky ok", str(ok), {"target": str(done)}, tmp_path / "out" / "ok.ipynb", [done]))
    assert job.status == "ok" and job.attempts == 2 and done.read_text() == "done"
    assert "the kernel ran no cell (it did not start; papermill exit code 1): attempt 2 of 3" in job.log.read_text()
    failed = run.run_job(Job("flaky bad", str(bad), {"target": str(done)}, tmp_path / "out" / "bad.ipynb",
                             [tmp_path / "never.txt"]))
    assert failed.status == "failed" and failed.attempts == 1
    assert "a bad parameter" in failed.log.read_text() + failed.executed.read_text()
    assert not runner.ran_no_cell(failed.executed) and runner.ran_no_cell(tmp_path / "missing.ipynb")
    from gaitlib.common.config import ParamsError

    with pytest.raises(ParamsError, match="--kernel nosuchkernel: no Jupyter kernel of that name"):
        batch.check_kernel("nosuchkernel")
