"""How right the batch's ETA was, and how often its progress line moved, from what a terminal showed.

    make study 2>&1 | tee study.log
    python -m gaitlib.experiments.eta_accuracy study.log outputs/batch.json

Reads the progress line's updates (tqdm's carriage-return frames: ``[mm:ss elapsed, ETA ... | running jobs]``) and
the batch's record (``expected_seconds``, the first figure printed, against ``seconds``, the real wall time). Says:

* the first printed figure's error against the real time;
* the ETA's error at 10, 25, 50 and 75 % of the real time (elapsed + ETA against the real end);
* the longest stretch in which nothing on the line changed but the clock and the ETA (the jobs done, the cost
  done and what each running job reports), the 'nothing moves for minutes' of a batch that trains for long.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from gaitlib.study.eta import read_clock

FRAME = re.compile(r"\[(?P<elapsed>(?:\d+:)?\d+:\d\d) elapsed, ETA (?P<eta>[^|\]]+?)\s*(?:\||\])(?P<rest>[^\[]*)")
STATE = re.compile(r"study: (?P<jobs>\d+)/(?P<total>\d+) jobs,\s+(?P<cost>\d+)% of the expected cost")


@dataclass(frozen=True)
class Frame:
    """One update of the progress line."""

    elapsed_s: float
    eta_s: float | None
    state: str  # what moved: jobs done, cost done, the running jobs' reports


def clock_seconds(text: str) -> float:
    """'1:02:03' or '02:03' (tqdm's elapsed) as seconds."""
    parts = [int(p) for p in text.strip().split(":")]
    seconds = 0
    for part in parts:
        seconds = seconds * 60 + part
    return float(seconds)


def frames(log: str) -> list[Frame]:
    """Every progress-line update in a captured terminal output, in order."""
    found = []
    for chunk in re.split(r"[\r\n]", log):
        state = STATE.search(chunk)
        frame = FRAME.search(chunk)
        if not state or not frame:
            continue
        running = frame.group("rest").strip().rstrip("]").strip()
        found.append(Frame(clock_seconds(frame.group("elapsed")), read_clock(frame.group("eta")),
                           f"{state.group('jobs')}/{state.group('total')} {state.group('cost')}%"
                           + (f" | {running}" if running else "")))
    return found


def longest_still(found: list[Frame]) -> tuple[float, float]:
    """The longest stretch (seconds) in which the line's state did not change, and when it began."""
    longest, began = 0.0, 0.0
    start = found[0] if found else None
    for previous, frame in zip(found, found[1:]):
        if frame.state != previous.state:
            if start is not None and frame.elapsed_s - start.elapsed_s > longest:
                longest, began = frame.elapsed_s - start.elapsed_s, start.elapsed_s
            start = frame
    if start is not None and found and found[-1].elapsed_s - start.elapsed_s > longest:
        longest, began = found[-1].elapsed_s - start.elapsed_s, start.elapsed_s
    return longest, began


def accuracy(log: str, record: dict) -> dict:
    """The first figure's error, the ETA's error at fractions of the real time, the longest still stretch."""
    real = float(record["seconds"])
    found = frames(log)
    result = {"real_s": real, "jobs": len(record.get("job_seconds") or {}), "frames": len(found)}
    if "expected_seconds" in record:
        result["first_expected_s"] = float(record["expected_seconds"])
        result["first_error"] = result["first_expected_s"] / real - 1.0
    with_eta = [f for f in found if f.eta_s is not None]
    for share in (0.10, 0.25, 0.50, 0.75):
        at = next((f for f in with_eta if f.elapsed_s >= share * real), None)
        if at is not None:
            result[f"error_at_{int(share * 100)}pct"] = (at.elapsed_s + at.eta_s) / real - 1.0
    result["longest_still_s"], result["longest_still_from_s"] = longest_still(found)
    return result


def describe(result: dict) -> str:
    lines = [f"real wall time: {result['real_s'] / 60:.1f} min over {result['jobs']} job(s); "
             f"{result['frames']} progress-line updates read"]
    if "first_expected_s" in result:
        lines.append(f"first printed figure: {result['first_expected_s'] / 60:.1f} min "
                     f"({result['first_error']:+.1%} of the real time)")
    for key in sorted(k for k in result if k.startswith("error_at_")):
        share = key.removeprefix("error_at_").removesuffix("pct")
        lines.append(f"at {share} % of the real time: elapsed + ETA was {result[key]:+.1%} of the real end")
    lines.append(f"longest stretch with nothing moving but the clock: {result['longest_still_s']:.0f} s "
                 f"(from {result['longest_still_from_s'] / 60:.1f} min)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, help="the batch's captured terminal output")
    parser.add_argument("record", type=Path, help="the batch's batch.json")
    parser.add_argument("--json", action="store_true", help="print the numbers as JSON")
    args = parser.parse_args(argv)
    try:
        log = args.log.read_text(errors="replace")
        record = json.loads(args.record.read_text())
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if "seconds" not in record:
        print(f"error: {args.record}: no 'seconds' (the batch did not finish)", file=sys.stderr)
        return 2
    result = accuracy(log, record)
    print(json.dumps(result, indent=1) if args.json else describe(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
