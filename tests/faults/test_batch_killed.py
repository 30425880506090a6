"""SIGKILL of the batch's own process (as the out-of-memory killer or a crash would do it) at five moments: during
the first job, between jobs, during a write, during a training after its first seed, and during the report. Each
next batch takes the dead one's lock over, reuses what finished, and the last one ends with the reference's files.
"""

from __future__ import annotations

import os
import signal

from .conftest import differences, kernel_of, record, run_batch, start_batch, text_of, token_processes, wait_for

SEED1 = ("runs", "case1", "gru-proposed", "seed1")


def _scratch(out):
    """A run folder being written: Staging's scratch folder beside it."""
    return [p for p in out.glob("**/.*.tmp-*") if ".batch" not in p.parts]


def test_sigkill_of_the_batch_at_five_moments(request, tmp_path, child_processes):
    out = tmp_path / "outputs"  # a folder of its own: it needs the reference only at its end, to compare
    seed1 = out.joinpath(*SEED1)
    moments = {
        "during the first job (preprocessing)": lambda: kernel_of(out, "preprocess"),
        "between jobs (preprocessing just recorded)": lambda: (out / ".batch" / "preprocess.json").is_file(),
        "during a write (a run folder's scratch folder exists)": lambda: _scratch(out),
        "during a training, its seed 1 done": lambda: ((seed1 / "checksums.json").is_file()
                                                       and kernel_of(out, "train_case1_gru-proposed")),
        "during the report": lambda: kernel_of(out, "report"),
    }
    seen = {}
    for number, (moment, condition) in enumerate(moments.items()):
        log = tmp_path / f"batch{number}.log"
        batch = start_batch(out, log)
        try:  # once the batch has taken the lock over and swept what the last one left
            wait_for(lambda log=log: "batch: profile" in text_of(log), 600, "the batch's first line", process=batch)
            wait_for(condition, 1200, moment, step=0.01, process=batch)
        finally:
            os.kill(batch.pid, signal.SIGKILL)  # the batch's process alone: its jobs must die with it
            batch.wait(timeout=60)
        # Its papermill processes die with it (SIGKILL on their parent's death), their kernels within a second.
        wait_for(lambda: not token_processes(out), 30, f"the jobs of the batch killed {moment} to end")
        seen[moment] = text_of(log)
        if moment.startswith("during a training"):
            seed1_files = {p.name: p.stat().st_mtime_ns for p in seed1.iterdir()}
            # The kernel outlives the batch by up to a second: a seed 2 it finished in that second is whole (its
            # checksums.json is written last) and is reused; one it did not finish is trained again.
            seed2_whole = (seed1.parent / "seed2" / "checksums.json").is_file()
        if number:
            assert "took over the lock left by PID" in seen[moment], seen[moment][-3000:]
    last = run_batch(out)
    assert last.returncode == 0, last.stdout[-4000:] + last.stderr[-2000:]
    assert "took over the lock left by PID" in last.stdout
    # Seed 1 finished before the fourth kill: never trained again (the fifth batch finished its job, reusing it).
    assert {p.name: p.stat().st_mtime_ns for p in seed1.iterdir()} == seed1_files
    reused = 2 if seed2_whole else 1
    assert f"({reused} reused)" in (out / "runs" / "case1" / "gru-proposed" / "02_train.ipynb").read_text()
    assert not [p for p in out.rglob(".*") if ".tmp-" in p.name or ".old-" in p.name]  # scratch swept
    same = differences(request.getfixturevalue("reference"), out)
    assert same == [], same
    record("SIGKILL of the batch, at five moments: during the first job, between jobs, during a run folder's "
           "write, during a training after its seed 1, during the report",
           "its jobs die with it (SIGKILL on their parent's death, the kernels within a second); each next batch "
           "waits for them, takes the lock over, removes the scratch a killed write left, reruns the unfinished "
           "jobs, reuses seed 1 and retrains seed 2 (reuses it too where the dying kernel finished it: "
           f"{'so this run' if seed2_whole else 'not this run'})",
           "`note: took over the lock left by PID ...`, `note: removed N scratch file(s) ...`; the last batch "
           "exits 0", True)
