"""Ending child processes, and finding them: for every stage that starts them (the batch, the search, the pool)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys

try:  # loaded here, not in the forked child, where loading a library is not safe
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
except OSError:
    _LIBC = None


def die_with_parent() -> None:
    """In the child, before exec: get SIGKILL when the worker dies, so a dead worker leaves no job running."""
    if _LIBC is not None:  # elsewhere the orphan finishes into its own scratch file, which nothing reads
        _LIBC.prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG


def end_process_tree(pid: int, grace_s: float = 3.0) -> None:
    """End a process and every process it started (a papermill job and its kernel, which runs in a session of its
    own): SIGTERM, then SIGKILL for any still alive after ``grace_s`` (a stopped or hung kernel included). Nothing
    is reaped here: the parent of ``pid`` still reads its exit status."""
    import time

    import psutil

    try:
        root = psutil.Process(pid)
        family = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return

    def ended(process) -> bool:
        try:
            return process.status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    for signal_of in ("terminate", "kill"):
        for process in family:
            try:
                if not ended(process):
                    getattr(process, signal_of)()
            except psutil.NoSuchProcess:
                pass
        end = time.monotonic() + grace_s
        while time.monotonic() < end and not all(ended(process) for process in family):
            time.sleep(0.05)


def processes_with(variable: str, value: str) -> list:
    """This user's processes whose environment has ``variable=value`` (e.g. the kernels of a killed batch, which
    outlive it by up to a second), as psutil.Process objects; none but this process."""
    import psutil

    found = []
    for process in psutil.process_iter():
        try:
            if process.pid != os.getpid() and process.environ().get(variable) == value:
                found.append(process)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess, OSError):
            continue
    return found


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
