"""Ctrl-C at the batch's edges: in its last second (as the report job ends, in ``main``'s cleanup, in its summary),
and in a Python session that calls ``gaitlib.batch.main`` twice (docs/cluster.md), whose Ctrl-C must work again
after the first batch was stopped."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap

import pytest

from .conftest import batch_command, differences, kernel_of, record, wait_for
from conftest import REPO

TRAIN = "train_case1_gru-proposed"

# The batch in this process, a SIGINT sent to itself at one moment of its last second: when the report job has
# ended (from the job's thread, as the batch's loop sees it), in main's cleanup (the lock's release), in the
# summary. The signal reaches the main thread wherever it is.
LAST_SECOND = textwrap.dedent("""
    import os, signal, sys

    from gaitlib.common.locks import BatchLock
    from gaitlib.study import batch, runner

    moment, argv = sys.argv[1], sys.argv[2:]
    sent = []

    def ctrl_c():
        if not sent:
            sent.append(moment)
            print(f"harness: SIGINT {moment}", flush=True)
            os.kill(os.getpid(), signal.SIGINT)

    def after(function, when):
        def wrapped(*args, **kwargs):
            result = function(*args, **kwargs)
            if when(result):
                ctrl_c()
            return result
        return wrapped

    def before(function):
        def wrapped(*args, **kwargs):
            ctrl_c()
            return function(*args, **kwargs)
        return wrapped

    if moment == "the report job ends":
        runner.Runner.run_job = after(runner.Runner.run_job, lambda job: job.name == "report")
    elif moment == "the lock's release":
        BatchLock.release = before(BatchLock.release)
    else:
        batch.summary = before(batch.summary)
    status = batch.main(argv)
    print(f"harness: main returned {status}", flush=True)
    sys.exit(status)
""")


@pytest.mark.parametrize("moment", ["the report job ends", "the lock's release", "the summary"])
def test_ctrl_c_in_the_batchs_last_second(moment, copy_of, reference, tmp_path, child_processes):
    out = copy_of()
    (out / ".batch" / "report.json").unlink()  # the report job runs again: the batch's last job
    done = subprocess.run([sys.executable, "-c", LAST_SECOND, moment, *batch_command(out)[3:]], cwd=REPO,
                          capture_output=True, text=True, timeout=900)
    text = done.stdout + done.stderr
    assert f"harness: SIGINT {moment}" in text, text[-3000:]
    assert done.returncode == 130, text[-3000:]
    assert "harness: main returned 130" in text and "Traceback" not in text, text[-3000:]
    assert "ok  report" in text, text[-3000:]
    if moment != "the summary":  # there the summary was already being written
        assert "STOPPED by SIGINT: 5 job(s) finished" in text, text[-3000:]
    assert json.loads((out / ".batch" / "report.json").read_text())  # recorded: the next batch skips it
    assert not (out / ".batch" / "lock").read_text().strip()  # released cleanly
    same = differences(reference, out)
    assert same == [], same
    record(f"SIGINT in the batch's last second: as {moment}" if moment.startswith("the report") else
           f"SIGINT in the batch's last second: during {moment}",
           "the finished jobs stay finished and recorded; the lock is released; exits 130",
           "`SIGINT: stopping the running jobs`, the summary, exit 130 (never a traceback)", True)


# A Python session that runs the batch twice (docs/cluster.md): the first stopped by a Ctrl-C from outside, then
# its own Ctrl-C must raise KeyboardInterrupt again, and the second batch must run to its end.
TWICE = textwrap.dedent("""
    import os, signal, sys, time

    import gaitlib.batch

    argv = sys.argv[1:]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    before = signal.getsignal(signal.SIGTERM)
    first = gaitlib.batch.main(argv)
    print(f"harness: first main returned {first}", flush=True)
    assert first == 130, first
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler, signal.getsignal(signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) == before, signal.getsignal(signal.SIGTERM)
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
        raise AssertionError("a SIGINT after the batch raised no KeyboardInterrupt")
    except KeyboardInterrupt:
        print("harness: KeyboardInterrupt", flush=True)
    second = gaitlib.batch.main(argv)
    print(f"harness: second main returned {second}", flush=True)
    assert second == 0, second
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
""")


def test_main_twice_in_one_python_process(copy_of, reference, tmp_path, child_processes):
    out = copy_of()
    shutil.rmtree(out / "runs" / "case1" / "gru-proposed" / "seed2")  # the training job retrains seed 2
    log = tmp_path / "session.log"
    with open(log, "w") as handle:
        session = subprocess.Popen([sys.executable, "-c", TWICE, *batch_command(out)[3:]], cwd=REPO, stdout=handle,
                                   stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: kernel_of(out, TRAIN), 600, "the first batch's training kernel", process=session)
        os.kill(session.pid, signal.SIGINT)  # Ctrl-C in the session, during the first batch
        session.wait(timeout=900)
    finally:
        if session.poll() is None:
            session.kill()
    text = log.read_text(errors="replace").replace("\r", "\n")
    assert session.returncode == 0, text[-4000:]
    assert "harness: first main returned 130" in text and "INTERRUPTED train case1 gru-proposed" in text
    assert "harness: KeyboardInterrupt" in text and "harness: second main returned 0" in text, text[-3000:]
    second = text.split("harness: KeyboardInterrupt", 1)[1]
    assert "ok  train case1 gru-proposed" in second, second[-3000:]  # the stopped job, run again
    # the report reruns only if the retrained seeds' files differ from those it read (they do not on one machine)
    assert "ok  report" in second or "skipped  report" in second, second[-3000:]
    same = differences(reference, out)
    assert same == [], same
    record("a Python session that runs `gaitlib.batch.main([...])` twice, the first stopped by SIGINT",
           "the first returns 130 and gives the session its own SIGINT and SIGTERM handlers back; the next "
           "Ctrl-C raises KeyboardInterrupt; the second finishes the stopped job",
           "`STOPPED by SIGINT: ...`, then a KeyboardInterrupt in the session, then the second batch's summary",
           True)
