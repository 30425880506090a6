"""One writer per output folder: every entry point that writes into it takes its lock; a job of a batch writes
under its batch's lock, and only while that batch holds it."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from gaitlib.common.locks import TOKEN_VARIABLE, BatchLock, BatchLocked, output_folder_lock

from conftest import REPO

HOLDER = textwrap.dedent("""
    import json, sys, time
    from gaitlib.common.locks import BatchLock
    lock = BatchLock(sys.argv[1]).acquire()
    print(json.dumps({"token": lock.token}), flush=True)
    time.sleep(120)
""")


@pytest.fixture
def held(tmp_path):
    """An output folder whose lock another process (a batch, as far as the folder can tell) holds."""
    out = tmp_path / "outputs"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    token = json.loads(holder.stdout.readline())["token"]
    yield out, holder.pid, token
    holder.kill()
    holder.wait(timeout=30)


def _entry_points():
    from gaitlib.study.baseline_runs import run_baselines
    from gaitlib.study.generalization import run_loso
    from gaitlib.study.preprocessing import preprocess
    from gaitlib.study.training import train_run

    return {"train_run": lambda out: train_run(output_dir=out, model="dnn", profile="smoke", seeds=[1]),
            "run_loso": lambda out: run_loso("", out, model="dnn", profile="smoke"),
            "run_baselines": lambda out: run_baselines(out, 1, None),
            "preprocess": lambda out: preprocess("", out)}


@pytest.mark.parametrize("name", ["train_run", "run_loso", "run_baselines", "preprocess"])
def test_a_hand_run_during_a_batch_exits_at_once_naming_the_holder(held, name):
    out, pid, _ = held
    with pytest.raises(BatchLocked, match=f"in use by batch \\(PID {pid}, started"):
        _entry_points()[name](out)
    assert sorted(p.name for p in out.iterdir()) == [".batch"]  # nothing written but the lock the batch holds


def test_a_job_of_the_batch_writes_under_its_lock_and_no_other(held, monkeypatch):
    out, _, token = held
    monkeypatch.setenv(TOKEN_VARIABLE, token)
    with output_folder_lock(out, "train_run") as lock:
        assert lock is None  # the batch's lock: nothing taken, nothing released
    monkeypatch.setenv(TOKEN_VARIABLE, "a killed batch's token")
    with pytest.raises(BatchLocked, match="started by a batch that no longer holds this output folder"):
        with output_folder_lock(out, "train_run"):
            pass


def test_a_hand_run_holds_the_lock_against_a_batch(tmp_path):
    out = tmp_path / "outputs"
    with output_folder_lock(out, "train_run"):
        with output_folder_lock(out, "run_loso"):  # the same process may nest its entry points
            pass
        with pytest.raises(BatchLocked, match="in use by train_run"):
            BatchLock(out).acquire()
    BatchLock(out).acquire().release()  # released when the hand run ends


def test_a_killed_batchs_remote_job_is_cancelled_and_a_pending_one_never_starts(tmp_path):
    """What a new batch does when the batch it takes over from left jobs running on the cluster: it marks that
    batch cancelled, each running job's watcher kills its process, and the batch waits until none is alive."""
    import threading
    import time

    from gaitlib.study.cluster import CANCELLED, cancel_remote_jobs, remote_jobs, run_job

    state = tmp_path / "outputs" / ".batch"
    job = (["-c", "import time; time.sleep(120)"], {TOKEN_VARIABLE: "old"}, str(tmp_path / "log"),
           str(state / "running-1"), "train_case1_dnn-proposed", str(REPO))
    result = {}
    thread = threading.Thread(target=lambda: result.update(run_job(*job)))
    thread.start()
    end = time.monotonic() + 60
    while not remote_jobs(state, "old") and time.monotonic() < end:
        time.sleep(0.1)
    assert remote_jobs(state, "old") == ["train_case1_dnn-proposed on local"]
    assert remote_jobs(state, "another batch") == []
    started = time.monotonic()
    assert cancel_remote_jobs(state, "old", timeout_s=60) == ["train_case1_dnn-proposed on local"]
    thread.join(timeout=60)
    assert result["returncode"] == CANCELLED and time.monotonic() - started < 30
    assert remote_jobs(state, "old") == []
    pending = run_job(*job)  # a task of that batch the scheduler starts only now
    assert pending["returncode"] == CANCELLED and pending["seconds"] == 0.0
