"""One writer per output folder at a time: its lock (``BatchLock``), taken by a batch for its jobs, or by any entry
point run by hand (``writes_output_folder``), so that no two runs write into the same folder at once."""

from __future__ import annotations

import fcntl
import functools
import inspect
import json
import os
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

from .processes import alive
from .runs import resolve_path

TOKEN_VARIABLE = "GAITLIB_BATCH_TOKEN"  # set by the batch for its jobs: they write under the batch's lock
_HELD: dict[Path, "BatchLock"] = {}     # folders this process holds (an entry point may call another)


class BatchLocked(RuntimeError):
    """Another batch, or a hand run, holds the output folder's lock."""


class BatchLock:
    """An OS lock (``fcntl.flock``) on ``<output_dir>/.batch/lock``, for a whole batch or one hand run.

    The file records the holder's PID and start time. The OS drops the lock when its process
    dies, so a lock left by a killed batch is simply taken over, and the batch says whose it was.
    """

    def __init__(self, output_dir: Path, what: str = "batch"):
        self.path = Path(output_dir) / ".batch" / "lock"
        self.handle = None
        self.previous: dict | None = None
        self.what = what                  # who holds it: "batch", or the hand run's entry point
        self.token = uuid.uuid4().hex     # the batch passes it to its jobs (TOKEN_VARIABLE): they run under it

    def holder(self) -> dict | None:
        """What the lock file says of its holder (None when free or unreadable)."""
        return self._read()

    def _read(self) -> dict | None:
        try:
            text = self.path.read_text()
            return json.loads(text) if text.strip() else None
        except (OSError, ValueError):
            return None

    def acquire(self) -> "BatchLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")
        try:
            self._lock(handle)
        except BlockingIOError:
            holder = {}
            for _ in range(20):  # the holder may be between truncating the file and writing its PID
                holder = self._read() or {}
                if holder:
                    break
                time.sleep(0.05)
            handle.close()
            raise BatchLocked(f"{self.path}: this output folder is in use by {holder.get('what', 'a batch')} "
                              f"(PID {holder.get('pid', '?')}, started {holder.get('started', '?')}); "
                              "wait for it to finish or use another output folder") from None
        self.previous = self._read()
        handle.seek(0)
        handle.truncate()
        handle.write(json.dumps({"pid": os.getpid(), "started": time.strftime("%Y-%m-%d %H:%M:%S %z"),
                                 "argv": sys.argv, "what": self.what, "token": self.token}))
        handle.flush()
        self.handle = handle
        return self

    def _lock(self, handle, dead_holder_s: float = 30.0) -> None:
        """Take the lock, or BlockingIOError. A killed batch's jobs hold it until they die with it (their
        ``die_with_parent``), a moment later: while the PID in the file is gone, wait up to ``dead_holder_s``."""
        end = time.monotonic() + dead_holder_s
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                pid = (self._read() or {}).get("pid")
                if not isinstance(pid, int) or alive(pid) or time.monotonic() > end:
                    raise
                time.sleep(0.2)

    def release(self) -> None:
        if self.handle is not None:
            self.handle.seek(0)
            self.handle.truncate()  # an empty file: released cleanly, nothing to take over
            self.handle.flush()
            fcntl.flock(self.handle, fcntl.LOCK_UN)
            self.handle.close()
            self.handle = None

    def __enter__(self) -> "BatchLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


@contextmanager
def output_folder_lock(output_dir: Path | str, what: str):
    """Hold ``output_dir``'s lock while an entry point (``what``: e.g. 'train_run') writes into it.

    A job of a batch (``TOKEN_VARIABLE`` in its environment) runs under its batch's lock, as long as that batch
    still holds it; any other caller takes the lock itself, and BatchLocked names the holder at once, before
    anything is written, when a batch or another hand run has it."""
    folder = Path(output_dir).resolve()
    token = os.environ.get(TOKEN_VARIABLE)
    if folder in _HELD:
        yield _HELD[folder]
        return
    lock = BatchLock(folder, what)
    if token:
        holder = lock.holder() or {}
        if holder.get("token") != token:
            raise BatchLocked(f"{lock.path}: {what} was started by a batch that no longer holds this output folder "
                              f"(held by {holder.get('what', 'nobody')}, PID {holder.get('pid', '-')}); not writing")
        yield None
        return
    lock.acquire()
    _HELD[folder] = lock
    try:
        yield lock
    finally:
        _HELD.pop(folder, None)
        lock.release()


def writes_output_folder(function):
    """Decorator for an entry point with an ``output_dir`` parameter: it holds that folder's lock
    (``output_folder_lock``) while it runs, so a hand run never writes beside a batch, nor a batch beside it."""
    signature = inspect.signature(function)

    @functools.wraps(function)
    def holding_the_lock(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        with output_folder_lock(resolve_path(bound.arguments["output_dir"]), function.__name__):
            return function(*args, **kwargs)

    return holding_the_lock
