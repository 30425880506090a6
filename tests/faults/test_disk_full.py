"""A full disk: the output folder on a small tmpfs (mounted as root here; skipped with the reason where mounting is
not allowed, and never skipped where GAITLIB_REQUIRE_TMPFS=1, as in CI)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import pytest

from .conftest import differences, record, run_batch

KEEP = 256 * 1024  # bytes left free: the batch's own small files fit, a seed's folder does not


def _mount(point, size: int) -> str:
    """'' when a tmpfs of ``size`` bytes is mounted at ``point``, else why not."""
    if os.geteuid() != 0:
        return "mounting a tmpfs needs root"
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(point)],
                              capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"mount failed: {err}"
    return "" if done.returncode == 0 else f"mount -t tmpfs refused: {done.stderr.strip()}"


def test_a_full_disk(reference, copy_of, tmp_path):
    from gaitlib.common.runs import changed_files

    point = tmp_path / "disk"
    point.mkdir()
    # room for the data file written again beside the old one (preprocessing reruns when the params changed)
    size = sum(p.stat().st_size for p in reference.rglob("*") if p.is_file()) + (160 << 20)
    refused = _mount(point, size)
    if refused:
        if os.environ.get("GAITLIB_REQUIRE_TMPFS") == "1":
            pytest.fail(f"the full-disk fault must run here (GAITLIB_REQUIRE_TMPFS=1): {refused}")
        pytest.skip(f"no tmpfs for the full-disk fault: {refused}")
    try:
        out = copy_of(point / "outputs")
        shutil.rmtree(out / "runs" / "case1" / "gru-proposed" / "seed2")  # the training job writes seed 2 again
        filler = point / "filler"
        with open(filler, "wb") as handle:
            os.posix_fallocate(handle.fileno(), 0, max(0, shutil.disk_usage(point).free - KEEP))
        full = run_batch(out)
        text = full.stdout + full.stderr
        assert full.returncode == 1, text[-3000:]
        # The job writing when the space ran out, or the batch's own record, says so and names the path.
        assert re.search(rf"(FAILED [^:]+: |error: )the disk is full.*could not write {re.escape(str(point))}", text), \
            text[-3000:]
        # No seed folder claims to be complete without its files: each is absent, or has every file it recorded.
        for folder in (out / "runs").glob("case*/*/seed*"):
            assert changed_files(folder) == [], folder
        assert not (out / "runs" / "case1" / "gru-proposed" / "seed2").exists()
        filler.unlink()  # space freed
        again = run_batch(out)
        assert again.returncode == 0, again.stdout[-3000:]
        same = differences(reference, out)
        assert same == [], same
    finally:
        subprocess.run(["umount", "-l", str(point)], capture_output=True, timeout=60)
    record("a full disk (the output folder on a tmpfs with 256 KB left) while a seed is written",
           "the seed's scratch folder is removed, the run folder left as it was (no seed folder without every "
           "file its checksums.json lists); the job fails, the batch exits 1; after space is freed the next "
           "batch finishes",
           "`FAILED train case1 gru-proposed: the disk is full (N bytes free): could not write <path>`, or, when "
           "the batch's own record cannot be written, `error: the disk is full: could not write <path> (N bytes "
           "free)` with the jobs left `NOT RUN (the batch stopped: the disk is full)`", True)
