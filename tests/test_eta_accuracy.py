"""The ETA check's reading of a progress line as tqdm draws it (carriage returns, the running jobs after the ETA)."""

from __future__ import annotations

import json

import pytest

from gaitlib.experiments import eta_accuracy


def _frame(elapsed: str, eta: str, jobs: int, cost: int, running: str = "") -> str:
    tail = f" | {running}" if running else ""
    return (f"study: {jobs}/4 jobs, {cost:3d}% of the expected cost |##        | [{elapsed} elapsed, ETA {eta}{tail}]")


LOG = "\r".join([
    "expected: 10 min for 4 of 4 jobs to run, 2 at a time",
    _frame("00:00", "10 min", 0, 0),
    _frame("00:05", "10 min", 0, 0, "train a: seed 1/2, epoch 10"),
    _frame("01:05", "9 min", 0, 0, "train a: seed 1/2, epoch 10"),   # 60 s with nothing moving
    _frame("02:05", "8 min", 0, 0, "train a: seed 1/2, epoch 10"),   # 120 s
    _frame("02:10", "8 min", 0, 10, "train a: seed 2/2"),
    _frame("06:00", "5 min", 2, 60, "train b: seed 1/1, epoch 3"),
    _frame("1:00:00", "35 s", 3, 99),
]) + "\nok  report in 1 s\n"


def test_the_frames_their_clock_and_eta():
    found = eta_accuracy.frames(LOG)
    assert [f.elapsed_s for f in found] == [0, 5, 65, 125, 130, 360, 3600]
    assert [f.eta_s for f in found] == [600, 600, 540, 480, 480, 300, 35]
    assert found[1].state == "0/4 0% | train a: seed 1/2, epoch 10" and found[0].state == "0/4 0%"


def test_accuracy_against_the_record(tmp_path):
    result = eta_accuracy.accuracy(LOG, {"seconds": 720.0, "expected_seconds": 600.0, "job_seconds": {"a": 1}})
    assert result["first_error"] == pytest.approx(600 / 720 - 1)
    assert result["error_at_10pct"] == pytest.approx((125 + 480) / 720 - 1)  # the first frame at >= 72 s
    assert result["error_at_50pct"] == pytest.approx((360 + 300) / 720 - 1)  # 06:00, exactly half
    assert result["longest_still_s"] == 3240 and result["longest_still_from_s"] == 360  # 06:00 to the end
    still = eta_accuracy.longest_still(eta_accuracy.frames(LOG)[:5])
    assert still == (125.0, 5.0)  # 00:05 to 02:10: the epoch count stood still


def test_the_command_refuses_an_unfinished_batch(tmp_path, capsys):
    (tmp_path / "log").write_text(LOG)
    (tmp_path / "batch.json").write_text(json.dumps({"expected_seconds": 600.0}))
    assert eta_accuracy.main([str(tmp_path / "log"), str(tmp_path / "batch.json")]) == 2
    assert "did not finish" in capsys.readouterr().err
    (tmp_path / "batch.json").write_text(json.dumps({"seconds": 720.0, "expected_seconds": 600.0}))
    assert eta_accuracy.main([str(tmp_path / "log"), str(tmp_path / "batch.json")]) == 0
    assert "first printed figure: 10.0 min (-16.7% of the real time)" in capsys.readouterr().out
