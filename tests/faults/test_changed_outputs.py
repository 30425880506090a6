"""Output files changed or truncated after the batch wrote them: each run folder records its files' digests
(``checksums.json``); the next batch names the change, sets the changed folder aside (kept, never silently
overwritten), rebuilds the run and never reads the changed files as good."""

from __future__ import annotations

from pathlib import Path

from .conftest import differences, record, run_batch


def _truncate(path, keep: float = 0.5) -> bytes:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path.read_bytes()


def _change_one_byte(path) -> bytes:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] = ord("7") if data[len(data) // 2] != ord("7") else ord("8")
    path.write_bytes(bytes(data))
    return bytes(data)


def test_changed_and_truncated_outputs_are_found_and_rebuilt(reference, copy_of):
    out = copy_of()
    run = out / "runs" / "case1" / "gru-proposed"
    base = out / "baselines" / "case1"
    combined = out / "loso" / "new-person" / "gru" / "errors.csv"
    edited = {
        run / "seed1" / "predictions.csv": _change_one_byte,
        run / "seed1" / "history.csv": _truncate,
        run / "seed2" / "errors.csv": _truncate,
        run / "seed2" / "controller.npz": _truncate,
        base / "fsm" / "errors.csv": _change_one_byte,
        base / "interp" / "controller.npz": _truncate,
        combined: _truncate,
    }
    contents = {path: change(path) for path, change in edited.items()}
    done = run_batch(out)
    text = done.stdout + done.stderr
    assert done.returncode == 0, text[-4000:]
    for path in edited:  # the batch names every changed file (the combined one: the report, unless a LOSO fold
        # job ran first and rebuilt it, as when the code changed since the reference)
        assert str(path.relative_to(out)) in text or (path == combined and "ok  loso AB01" in text), (path, text)
    assert "ok  train case1 gru-proposed" in text and "ok  baselines case1" in text and "ok  report" in text
    executed = (run / "02_train.ipynb").read_text()
    assert "seeds [1, 2] (0 reused)" in executed  # a changed seed is never read as good
    # The changed folders were set aside, with the changed bytes, not overwritten; the report rebuilt the combined
    # file from the folds (a report output, no run folder of its own).
    aside = out / ".batch" / "set-aside"  # <time>/<the folder's path in the output folder>
    kept = {Path(*p.relative_to(aside).parts[1:]): p for p in aside.rglob("*") if p.is_file()}
    for path, content in contents.items():
        if path != combined:
            assert kept[path.relative_to(out)].read_bytes() == content, path
    same = differences(reference, out)
    assert same == [], same
    record("a changed or truncated output file: a seed's predictions.csv (1 byte), history.csv, errors.csv and "
           "controller.npz (half); a baseline's errors.csv and controller.npz; the combined LOSO errors.csv",
           "finds each through the run folder's checksums.json and the job's record; retrains both seeds (neither "
           "is reused), refits the baselines, rebuilds the combined file from the folds; the changed folders are "
           "moved to .batch/set-aside/, not overwritten",
           "`ok  train case1 gru-proposed ... (outputs changed since the job finished: runs/case1/gru-proposed/"
           "seed1/predictions.csv, ...)` and `note: <folder> differs from the files it was written with (...): it "
           "is rebuilt, and the changed folder kept at <path>` in the job's notebook", True)
