"""Child processes: tying each to its parent's life (``with_parent`` in the parent, ``die_with_parent`` in the child),
ending them, and finding them: for every stage that starts them (the batch, the search, the pool)."""

from __future__ import annotations

import ctypes
import os
import signal
import sys

try:
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
except OSError:
    _LIBC = None
PR_SET_PDEATHSIG = 1
PARENT_VARIABLE = "GAITLIB_PARENT_PID"  # the PID of the process a child dies with (``die_with_parent``)


def with_parent(env: dict) -> dict:
    """``env`` naming this process as the parent its child must die with: the child arms itself at its start
    (``die_with_parent``), never in a ``preexec_fn``, which is unsafe in a process that runs threads."""
    return {**env, PARENT_VARIABLE: str(os.getpid())}


def die_with(parent_pid: int) -> None:
    """In a child, at its start: SIGKILL when ``parent_pid`` (its parent) dies, so a dead batch, worker or pool
    leaves nothing running; if that parent is gone already (it died before the signal was armed, and the child
    was handed to another parent), the child ends at once."""
    if _LIBC is not None:  # elsewhere the orphan finishes into its own scratch file, which nothing reads
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGKILL)  # what the armed signal would have done


def die_with_parent() -> None:
    """In a child started with ``with_parent``'s environment: ``die_with`` the PID it names. The variable is
    removed, so that the child's own children never read a PID that is not their parent's."""
    parent = os.environ.pop(PARENT_VARIABLE, "")
    if parent.isdigit():
        die_with(int(parent))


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
