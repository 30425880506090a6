"""A batch job's progress as it goes: which training of how many, at which epoch, in a small JSON file.

The runner names the file in ``$GAITLIB_PROGRESS`` (``<output_dir>/.batch/progress/<job>.json``, beside the batch's
own state and never in a run folder, so no result file, seed checksum or stamp ever sees it) and reads it to show
the running jobs; a notebook run by hand has no such variable and reports nothing. The file is replaced atomically
(a temporary file renamed), at most every ``EVERY_S`` seconds within a training, so a reader never sees half a file
and training never waits on the disk. It reports; it decides nothing, so no seed's fingerprint or job's stamp
holds its source (``provenance.REPORTING_ONLY``): an edit here retrains nothing.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

PROGRESS_VARIABLE = "GAITLIB_PROGRESS"
EVERY_S = 5.0


class JobProgress:
    """The progress file of the job this process runs (``path`` None: report nothing)."""

    def __init__(self, path: Path | str | None):
        self.path = Path(path) if path else None
        self.state: dict[str, Any] = {"done": 0, "total": 0, "what": "", "epoch": 0}
        self._written = 0.0

    def training(self, done: int, total: int, what: str) -> None:
        """A training starts: ``done`` of ``total`` are finished; ``what`` names it (e.g. 'seed 3')."""
        self.state.update(done=int(done), total=int(total), what=what, epoch=0)
        self._write()

    def epoch(self, epochs_done: int) -> None:
        """An epoch of the current training ended (written every few seconds, not every epoch)."""
        self.state["epoch"] = int(epochs_done)
        if time.monotonic() - self._written >= EVERY_S:
            self._write()

    def finished(self, done: int) -> None:
        self.state.update(done=int(done), epoch=0, what="")
        self._write()

    def _write(self) -> None:
        if self.path is None:
            return
        self._written = time.monotonic()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            scratch = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            scratch.write_text(json.dumps({**self.state, "updated": time.time()}))
            os.replace(scratch, self.path)
        except OSError:  # a full or vanished state folder costs the progress line, never the job
            pass


_CURRENT: JobProgress | None = None


def job_progress() -> JobProgress:
    """This process's ``JobProgress``, on the file ``$GAITLIB_PROGRESS`` names (none: a silent one)."""
    global _CURRENT
    wanted = os.environ.get(PROGRESS_VARIABLE) or None
    if _CURRENT is None or (str(_CURRENT.path) if _CURRENT.path else None) != wanted:
        _CURRENT = JobProgress(wanted)
    return _CURRENT


def read_progress(path: Path) -> dict[str, Any] | None:
    """What a job last reported, with ``updated`` (seconds since the epoch); None before its first report."""
    try:
        found = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return found if isinstance(found, dict) and "updated" in found else None


def progress_text(found: dict[str, Any]) -> str:
    """'seed 3/5, epoch 140': the training running and its place among the job's trainings."""
    what, total = found.get("what", ""), int(found.get("total", 0))
    if not what:
        return f"{found.get('done', 0)}/{total} trained" if total else ""
    place = int(found.get("done", 0)) + 1
    text = f"{what}/{total}" if what == f"seed {place}" else f"{what} ({place}/{total})"
    return text + (f", epoch {found['epoch']}" if found.get("epoch") else "")


def fraction_done(found: dict[str, Any] | None) -> float:
    """The share of the job's trainings finished (finished ones only: an epoch count has no known end)."""
    if not found or not found.get("total"):
        return 0.0
    return min(1.0, max(0.0, int(found.get("done", 0)) / int(found["total"])))
