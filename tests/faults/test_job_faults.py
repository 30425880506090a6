"""Faults of one job: its kernel killed (as the out-of-memory killer does), the batch stopped by SIGINT (again and
again, as an impatient user presses Ctrl-C) or SIGTERM, and a hung kernel ended by the per-job time limit."""

from __future__ import annotations

import re
import shutil
import signal
import time
import uuid

import pytest

from .conftest import differences, kernel_of, record, run_batch, start_batch, text_of, token_processes, wait_for
from conftest import write_notebook

TRAIN = "train_case1_gru-proposed"


def _ran(text: str) -> set[str]:
    """The jobs a batch's output says it ran ('ok' lines)."""
    return {line.strip().split("  ", 1)[1].split(" in ")[0] for line in text.splitlines()
            if line.strip().startswith("ok  ")}


def test_sigkill_of_one_jobs_kernel(copy_of, reference, tmp_path):
    out = copy_of()
    shutil.rmtree(out / "runs" / "case1" / "gru-proposed" / "seed2")  # the training job retrains seed 2
    shutil.rmtree(out / "baselines" / "case1" / "fsm")  # and the baselines job runs beside it
    log = tmp_path / "batch.log"
    batch = start_batch(out, log)
    try:
        kernel = wait_for(lambda: kernel_of(out, TRAIN), 600, "the training job's kernel", process=batch)
        time.sleep(5)  # inside its work
        kernel.send_signal(signal.SIGKILL)
        batch.wait(timeout=1200)
    finally:
        if batch.poll() is None:
            batch.kill()
    text = text_of(log)
    assert batch.returncode == 1, text[-3000:]
    assert "FAILED train case1 gru-proposed: its kernel was killed by SIGKILL" in text, text[-3000:]
    assert "ok  baselines case1" in text and "ok  train case1" not in text
    again = run_batch(out)
    assert again.returncode == 0, again.stdout[-3000:]
    assert _ran(again.stdout) <= {"train case1 gru-proposed", "report"}, again.stdout[-2000:]
    assert "train case1 gru-proposed" in _ran(again.stdout)
    same = differences(reference, out)
    assert same == [], same
    record("SIGKILL of one job's kernel (the training's), the baselines running beside it",
           "the other jobs finish; the batch exits 1; the next batch reruns only that job (and the report, "
           "whose inputs it writes)",
           "`FAILED train case1 gru-proposed: its kernel was killed by SIGKILL (as the out-of-memory killer "
           "does); executed notebook ..., log ...`", True)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_stop_the_batch(signum, copy_of, reference, tmp_path):
    name = signal.Signals(signum).name
    out = copy_of()
    shutil.rmtree(out / "runs" / "case1" / "gru-proposed" / "seed2")
    log = tmp_path / "batch.log"
    batch = start_batch(out, log)
    try:
        wait_for(lambda: kernel_of(out, TRAIN), 600, "the training job's kernel", process=batch)
        time.sleep(3)
        batch.send_signal(signum)
        # Pressed again and again until the batch ends (an impatient user, or a supervisor repeating SIGTERM): each
        # one after the first is said and ignored, also while the batch says what stopped and returns.
        deadline = time.monotonic() + 120
        while batch.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
            if batch.poll() is None:
                batch.send_signal(signum)
        batch.wait(timeout=10)
    finally:
        if batch.poll() is None:
            batch.kill()
    text = text_of(log)
    assert batch.returncode == 128 + signum, text[-3000:]
    # preprocess, and the baselines and the LOSO fold unless they ran too (when code changed since the reference)
    assert re.search(rf"STOPPED by {name}: \d job\(s\) finished \(preprocess[,)]", text), text[-3000:]
    assert f"INTERRUPTED train case1 gru-proposed (stopped by {name})" in text
    assert "NOT RUN report (the batch was stopped)" in text
    wait_for(lambda: not token_processes(out), 30, "the stopped jobs' processes to end")
    assert not (out / "runs" / "case1" / "gru-proposed" / "seed2").exists()  # no half seed folder
    again = run_batch(out)
    assert again.returncode == 0, again.stdout[-3000:]
    same = differences(reference, out)
    assert same == [], same
    twice = " (sent again every 0.1 s until the batch ends: each repeat is said and ignored)"
    record(f"{name} of the batch{' (Ctrl-C)' if signum == signal.SIGINT else ''}, during a training{twice}",
           "ends its running jobs and their kernels, starts no other, exits "
           f"{128 + signum}; the next batch reruns what did not finish",
           f"`{name}: stopping the running jobs`, then `STOPPED by {name}: N job(s) finished (...)`, "
           f"`INTERRUPTED train case1 gru-proposed (stopped by {name})`, `NOT RUN report`", True)


def test_a_hung_kernel_is_ended_by_the_job_time_limit(tmp_path, monkeypatch, child_processes):
    """A kernel that never answers (it stops itself: SIGSTOP) is ended with its papermill process when the job
    passes its time limit; the job beside it finishes."""
    import threading

    import psutil

    from gaitlib.common.processes import processes_with
    from gaitlib.study import runner
    from gaitlib.study.job_plan import Job

    # The limit's allowance for a kernel start, shortened (the batch's is 180 s): the kernel must still start and
    # stop itself inside it, which the watch below sees, or the test fails.
    monkeypatch.setattr(runner, "START_TIMEOUT_S", 20)
    mark = uuid.uuid4().hex
    monkeypatch.setenv("GAITLIB_FAULT_MARK", mark)  # every process of these jobs carries it
    out = tmp_path / "out"
    done = out / "done.txt"
    hung = write_notebook(tmp_path / "hung.ipynb", "target = ''",
                          "import os, signal\nos.kill(os.getpid(), signal.SIGSTOP)")
    fine = write_notebook(tmp_path / "fine.ipynb", "target = ''",
                          "import time\ntime.sleep(2)\nopen(target, 'w').write('x')")
    # The hung job is expected to cost 1 s (its limit: 1 x 1 s + 20 s); the other one 20 s (40 s: time to finish).
    jobs = [Job("hung job", str(hung), {"target": ""}, out / "hung.ipynb", [out / "never.txt"], cost=1.0),
            Job("other job", str(fine), {"target": str(done)}, out / "fine.ipynb", [done], cost=20.0)]
    run = runner.Runner(out, "gaitlib", 2, force=False, time_limit=1.0)
    stopped, ran = [], threading.Event()  # when the watch saw the kernel stopped; whether the run is over

    def watch():  # the hung job's kernel seen stopped (SIGSTOP) while the batch runs: it did hang, it was not slow
        while not ran.is_set() and not stopped:
            for process in processes_with("GAITLIB_FAULT_MARK", mark):
                try:
                    if process.status() == psutil.STATUS_STOPPED:
                        stopped.append(time.monotonic())
                except psutil.Error:
                    pass
            time.sleep(0.1)

    watcher = threading.Thread(target=watch, daemon=True)
    start = time.monotonic()
    watcher.start()
    try:
        run.run(jobs)
    finally:
        ran.set()
        watcher.join(timeout=10)
    took = time.monotonic() - start
    assert jobs[0].status == "failed" and jobs[1].status == "ok", [(j.status, j.reason) for j in jobs]
    assert jobs[0].reason.startswith("ended after its time limit of 21 s (1 x its expected cost of 1 s"), jobs[0].reason
    assert stopped, "the hung job's kernel was never seen stopped: it did not start inside the allowance"
    assert 21 <= took < 21 + 90
    text = runner.summary(jobs)
    assert "FAILED hung job: ended after its time limit of 21 s" in text
    assert "ended after its time limit" in jobs[0].log.read_text()
    assert processes_with("GAITLIB_FAULT_MARK", mark) == []  # the stopped kernel too
    record("a hung job: its kernel stops itself (SIGSTOP) and never answers",
           "the per-job time limit (profile `job_time_limit`, default 10 x the job's expected cost, plus the "
           "kernel's start timeout) ends its papermill process and kernel; the job beside it finishes",
           "`FAILED hung job: ended after its time limit of 21 s (1 x its expected cost of 1 s, plus 20 s for its "
           "kernel to start; the profile's job_time_limit)`", "n/a (a made-up job)")


def test_the_time_limit_comes_from_the_profile(study):
    from gaitlib.common.config import ParamsError, load_profile
    from gaitlib.study.job_plan import Job
    from gaitlib.study.runner import START_TIMEOUT_S, time_limit

    smoke = load_profile("smoke", study)
    assert smoke.settings["job_time_limit"] == 10.0  # the default: generous
    assert "job_time_limit" not in smoke.main.training and "job_time_limit" not in smoke.record  # not a result
    job = Job("train", "02_train.ipynb", {}, None, [], cost=60.0)
    assert time_limit(job, smoke.settings["job_time_limit"]) == 600.0 + START_TIMEOUT_S
    assert time_limit(job, load_profile("smoke", study, {"job_time_limit": 2}).settings["job_time_limit"]) == 300.0
    with pytest.raises(ParamsError, match=r"job_time_limit=0 \(from notebook/batch parameter\): expected a finite"):
        load_profile("smoke", study, {"job_time_limit": 0})
    # A job expected to cost less than a second is given a second's worth: never a limit shorter than the factor.
    quick = Job("quick", "01_preprocess.ipynb", {}, None, [], cost=0.2)
    assert time_limit(quick, smoke.settings["job_time_limit"]) == 10.0 + START_TIMEOUT_S
