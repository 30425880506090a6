"""The batch's progress line (tqdm): the jobs' expected cost done, the ETA from the cost model at this machine's pace
(``eta.Forecast``), and what each running job is training (``progress``), e.g.

    study: 12/56 jobs,  31% of the expected cost |######              | [14:02 elapsed, ETA 41 min |
    train case2 bigru-proposed: seed 3/5, epoch 140 | loso AB05: gru seed 1 (2/7)]

A job's finished trainings count in the cost done as they finish; a job that has reported nothing for longer than
its expected time is marked "no progress for N min" (a warning: the time limit is the runner's business). It only
reports: no digest of what a result depends on holds it (``provenance.REPORTING_ONLY``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from pathlib import Path

from tqdm import tqdm

from .eta import Forecast, Pace, clock
from .progress import fraction_done, progress_text, read_progress

BAR_FORMAT = "{desc}, {percentage:3.0f}% of the expected cost |{bar:20}| [{elapsed} elapsed{postfix}]"


class ProgressLine:
    """The bar over the jobs' expected cost, its ETA and the running jobs' progress."""

    def __init__(self, jobs: list, needs: dict[str, set[str]], slots: int, pace: Pace, progress_dir: Path,
                 runs: Iterable[str] | None = None, file=None):
        self.jobs = {job.name: job for job in jobs}
        self.forecast = Forecast(jobs, needs, slots, pace, runs)
        running = len(self.jobs) if runs is None else len(set(runs))
        print(f"expected: {clock(self.forecast.first)} for {running} of {len(jobs)} jobs to run, {slots} at a time, "
              f"at this machine's pace from {pace.where}", file=file or sys.stdout, flush=True)
        self.progress_dir = Path(progress_dir)
        self.started: dict[str, float] = {}    # running job -> time.time() at its start
        self.credited: dict[str, float] = {}   # running job -> the cost counted done so far (finished trainings)
        self.warned: set[str] = set()
        self.jobs_done = 0
        self.bar = tqdm(total=sum(job.cost for job in jobs), desc=f"study: 0/{len(jobs)} jobs",
                        file=file or sys.stdout, unit="cost-s", bar_format=BAR_FORMAT,
                        postfix=f"ETA {clock(self.forecast.first)}")

    def note(self, text: str) -> None:
        """A line above the bar."""
        self.bar.write(text, file=self.bar.fp)

    def progress_file(self, job) -> Path:
        return self.progress_dir / f"{job.slug}.json"

    def start(self, job) -> None:
        self.progress_file(job).unlink(missing_ok=True)  # a report left by an earlier batch is not this one's
        self.started[job.name] = time.time()
        self.credited[job.name] = 0.0

    def finish(self, job, line: str) -> None:
        """A job is done (ran, skipped, failed or not run): its line above the bar, the rest of its cost counted."""
        began = self.started.pop(job.name, None)
        credited = self.credited.pop(job.name, 0.0)
        self.progress_file(job).unlink(missing_ok=True)
        ran = job.status in ("ok", "failed") and began is not None
        self.forecast.finished(job.name, job.seconds, ran)
        self.note(line)
        self.jobs_done += 1
        self.bar.set_description_str(f"study: {self.jobs_done}/{len(self.jobs)} jobs", refresh=False)
        self.bar.update(max(0.0, min(job.cost - credited, self.bar.total - self.bar.n)))  # sums' rounding: <= total
        self.tick()

    def tick(self) -> None:
        """Read the running jobs' reports: count their finished trainings, redraw the ETA and what they train."""
        now, running, shown = time.time(), {}, []
        for name, began in self.started.items():
            job = self.jobs[name]
            found = read_progress(self.progress_file(job))
            fraction = fraction_done(found)
            gained = min(job.cost * fraction - self.credited[name], self.bar.total - self.bar.n)
            if gained > 0:
                self.credited[name] += gained
                self.bar.update(gained)
            running[name] = (now - began, fraction)
            text = f"{name}: {progress_text(found)}" if found and progress_text(found) else name
            silent = now - (found["updated"] if found else began)
            expected = self.forecast.expected.get(name, 0.0) * self.forecast.correction
            if expected > 0 and silent > max(expected, 60.0):
                text += f" (no progress for {silent / 60:.0f} min)"
                if name not in self.warned:
                    self.warned.add(name)
                    self.note(f"warning  {name}: no progress for {silent / 60:.0f} min (expected {clock(expected)} "
                              f"in all); its log: {job.log}")
            shown.append(text)
        eta = self.forecast.remaining(running)
        self.bar.set_postfix_str(" | ".join([f"ETA {clock(eta)}", *shown]), refresh=True)

    def close(self) -> None:
        self.bar.close()
