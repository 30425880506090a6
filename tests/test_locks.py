"""One writer per output folder: every entry point that writes into it takes its lock; a job of a batch writes
under its batch's lock, and only while that batch holds it."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from gaitlib.common.runs import TOKEN_VARIABLE, BatchLock, BatchLocked, output_folder_lock

from conftest import REPO

HOLDER = textwrap.dedent("""
    import json, sys, time
    from gaitlib.common.runs import BatchLock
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
