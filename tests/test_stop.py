"""One way to stop: SIGINT and SIGTERM only ask for a stop (``runner.StopSignals``), the runner ends every job it
started, one started while the stop was under way too, and the caller's handlers are back afterwards; each child
arms its own death with its parent (``processes.die_with``), never in a ``preexec_fn``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from conftest import REPO


def _job(tmp_path, name="sleeper"):
    from gaitlib.study.job_plan import Job

    job = Job(name, "none.ipynb", {}, tmp_path / "out" / f"{name}.ipynb", [tmp_path / "never.txt"], cost=1.0)
    job.log = tmp_path / f"{name}.log"
    return job


@pytest.fixture
def runner_here(tmp_path):
    from gaitlib.study.runner import Runner

    return Runner(tmp_path / "out", "gaitlib", 2, force=False)


def test_the_handler_only_notes_the_signal(capfd, monkeypatch):
    """No print (it could land inside the main thread's own write to stdout and raise there), no raise: the
    handler notes the first signal's name, says so on fd 2, and says a repeat is ignored."""
    from gaitlib.study.runner import StopSignals

    class Reentrant:  # what a print inside the handler meets when the signal lands in the main thread's write
        def write(self, text):
            raise RuntimeError("reentrant call inside <_io.BufferedWriter name='<stdout>'>")

        def flush(self):
            raise RuntimeError("reentrant call inside <_io.BufferedWriter name='<stdout>'>")

    signals = StopSignals()
    monkeypatch.setattr(sys, "stdout", Reentrant())
    monkeypatch.setattr(sys, "stderr", Reentrant())
    assert signals.handle(signal.SIGINT, None) is None
    assert signals.handle(signal.SIGTERM, None) is None  # a repeat: said and ignored
    monkeypatch.undo()
    assert signals.name == "SIGINT" and signals.status(0) == 130
    said = capfd.readouterr()
    assert said.out == ""
    assert said.err == "\nSIGINT: stopping the running jobs\nSIGTERM: already stopping the running jobs\n"
    assert StopSignals().status(1) == 1 and StopSignals().status(0) == 0
    late = StopSignals()
    late.handle(signal.SIGTERM, None)
    assert late.status(0) == 143


def test_the_callers_handlers_are_back_after_a_stop():
    """A real SIGINT inside the block raises nothing and is noted; on leaving, the caller's handlers are back (a
    Python session's Ctrl-C works again), or, on the command line (``keep_ignored``), both stay ignored."""
    from gaitlib.study.runner import StopSignals

    seen = []
    mine = lambda signum, frame: seen.append(signum)  # noqa: E731 - the caller's own handler
    before = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        signal.signal(signal.SIGINT, mine)
        with StopSignals() as signals:
            assert signal.getsignal(signal.SIGINT) == signals.handle
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100):  # the handler runs in the main thread, at its next instruction
                if signals.name:
                    break
                time.sleep(0.01)
        assert signals.name == "SIGINT" and signals.status(0) == 130 and seen == []
        assert signal.getsignal(signal.SIGINT) is mine
        assert signal.getsignal(signal.SIGTERM) == before[signal.SIGTERM]
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(100):
            if seen:
                break
            time.sleep(0.01)
        assert seen == [signal.SIGINT]
        with StopSignals(keep_ignored=True) as command_line:
            command_line.handle(signal.SIGTERM, None)
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN == signal.getsignal(signal.SIGTERM)
        with StopSignals(keep_ignored=True):  # no stop: the handlers are back
            pass
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # as it was set before this block
    finally:
        for number, handler in before.items():
            signal.signal(number, handler)


def test_a_job_started_while_the_stop_is_under_way_is_ended(runner_here, tmp_path, monkeypatch):
    """The stop lands while a job's process is being started (between the runner's check and its registration):
    that process is ended with the others, not left to run to its time limit."""
    from gaitlib.study import runner

    real = subprocess.Popen
    stoppers = []

    def popen(*args, **kwargs):
        stopper = threading.Thread(target=runner_here.stop, args=("SIGINT",))
        stoppers.append(stopper)
        stopper.start()
        stopper.join(timeout=1.0)  # the stop runs now (or waits for this start to be registered)
        return real(*args, **kwargs)

    monkeypatch.setattr(runner.subprocess, "Popen", popen)
    job = _job(tmp_path)
    start = time.monotonic()
    returncode, _, _ = runner_here._execute(job, ["sleep", "30"], tmp_path / "scratch.ipynb", append=False)
    took = time.monotonic() - start
    monkeypatch.undo()
    for stopper in stoppers:
        stopper.join(timeout=30)
    assert runner_here.stopping == "SIGINT"
    assert returncode == -signal.SIGTERM and took < 15, (returncode, took)
    assert runner_here.children == {}


def test_no_job_starts_once_a_stop_is_asked_for(runner_here, tmp_path, monkeypatch):
    """A signal noted by the handler, before the runner's loop has acted on it: the next job never starts."""
    from gaitlib.study import runner

    started = []
    monkeypatch.setattr(runner.subprocess, "Popen", lambda *a, **k: started.append(a) or pytest.fail("started"))
    runner_here.signals = runner.StopSignals()
    runner_here.signals.handle(signal.SIGINT, None)
    returncode, _, _ = runner_here._execute(_job(tmp_path), ["sleep", "30"], tmp_path / "scratch.ipynb", append=False)
    assert returncode == -signal.SIGTERM and started == []
    with pytest.raises(runner.Stopped, match="SIGINT"):
        runner_here.check_stop()
    assert runner_here.stopping == "SIGINT"


def test_no_child_is_started_with_a_preexec_fn():
    """A ``preexec_fn`` runs Python between fork and exec, which is unsafe in a process that runs threads (the
    batch, a Dask worker, a kernel): every child of gaitlib arms its own death with its parent instead."""
    found = [str(path.relative_to(REPO)) for path in sorted((REPO / "gaitlib").rglob("*.py"))
             if "preexec_fn=" in path.read_text()]
    assert found == []


def test_a_child_dies_with_its_parent_and_ends_at_once_when_it_is_gone(tmp_path, child_processes):
    """``die_with_parent`` in the child: it runs on when the PID it was given is its parent's, ends at once (SIGKILL)
    when it is not (the parent died before the child armed its signal), and dies when its parent dies."""
    from gaitlib.common.processes import PARENT_VARIABLE, with_parent

    code = ("import os, sys, time; from gaitlib.common.processes import die_with_parent; die_with_parent(); "
            "print(os.environ.get('GAITLIB_PARENT_PID', 'removed'), flush=True); time.sleep(float(sys.argv[1]))")
    here = subprocess.run([sys.executable, "-c", code, "0"], env=with_parent(dict(os.environ)), cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert here.returncode == 0 and here.stdout.strip() == "removed", here.stderr
    gone = subprocess.run([sys.executable, "-c", code, "0"], env={**os.environ, PARENT_VARIABLE: "1"}, cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert gone.returncode == -signal.SIGKILL and gone.stdout == "", (gone.returncode, gone.stdout, gone.stderr)
    # A parent that starts the child, then dies: the child gets SIGKILL.
    middle = ("import os, subprocess, sys; from gaitlib.common.processes import with_parent; "
              f"child = subprocess.Popen([sys.executable, '-c', {code!r}, '60'], env=with_parent(dict(os.environ)), "
              "stdout=subprocess.PIPE, text=True); print(child.pid, child.stdout.readline().strip(), flush=True)")
    done = subprocess.run([sys.executable, "-c", middle], cwd=REPO, capture_output=True, text=True, timeout=60)
    pid, said = done.stdout.split()
    assert said == "removed", done.stdout + done.stderr
    import psutil

    end = time.monotonic() + 10
    while time.monotonic() < end:
        try:
            if psutil.Process(int(pid)).status() == psutil.STATUS_ZOMBIE:
                break
        except psutil.NoSuchProcess:
            break
        time.sleep(0.05)
    else:
        os.kill(int(pid), signal.SIGKILL)
        raise AssertionError(f"the child {pid} outlived its parent")
