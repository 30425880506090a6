"""The fault-injection suite's shared pieces: one uninterrupted reference batch per session, and the table of what
each fault did (printed at the end; ``--reliability-doc docs/reliability.md`` writes it into that page).

Every fault test works on a copy of the reference (``copy_outputs``) or on a folder of its own, so the reference
stays as the uninterrupted batch left it, and each test's final files are compared with it byte for byte.

``make faults`` runs two tests at a time (pytest-xdist): the reference is made once, by the first worker that needs
it, and the other waits for it (a file lock); each row of the table travels to the controller in its test's report.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gaitlib.common.doc_blocks import without_tmp_paths, write_between

from conftest import KERNEL, REPO

# The reference: the smoke profile, Case 1, the GRU (one training job of two seeds), the baselines, one LOSO fold
# (so that the combined LOSO file exists) and the report: 5 jobs, 2 at a time.
BATCH_ARGS = ("--profile", "smoke", "--cases", "1", "--models", "gru", "--only", "main", "loso",
              "--loso-subjects", "AB01", "--jobs", "2")
# What the byte-for-byte comparison leaves out: files that say when or how long, not what (an executed notebook's
# timings, a seed's or a LOSO fold's wall time, the .keras archive's save date and the checksums that digest those,
# the batch's own records and logs), and the report's products, rebuilt from the run files whenever they change (its
# HTML pages, its tables, which carry each seed's wall seconds and pandas' random style ids, and its figures).
RESULTS = ("data", "runs", "baselines", "loso", "personal")
NOT_RESULT_NAMES = ("timing.yaml", "model.keras", "checksums.json")
# In a run's records (params.yaml, source.json), what says which checkout and when, not what: the git commit, the
# digests of the gaitlib source and of the study's params files (they change when someone commits or edits beside
# the suite; the results made from them are compared). The rest of each record, and every other file, is compared
# byte for byte.
PROVENANCE = ("git", "gaitlib_source", "study_params")
ROWS: list[dict[str, str]] = []
GIVEN: list[Path] = []  # a reference folder given by GAITLIB_FAULTS_REFERENCE
TABLE_START, TABLE_END = "<!-- faults table: written by make faults -->", "<!-- end of the faults table -->"


def batch_command(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "gaitlib.batch", *BATCH_ARGS, "--output-dir", str(out), "--kernel", KERNEL,
            *extra]


def run_batch(out: Path, *extra: str, timeout: int = 1200, env: dict | None = None) -> subprocess.CompletedProcess:
    """The reference's batch on ``out``, to its end."""
    return subprocess.run(batch_command(out, *extra), cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          env=env)


def start_batch(out: Path, log: Path, *extra: str, env: dict | None = None) -> subprocess.Popen:
    """The reference's batch on ``out`` in the background, its output in ``log`` (read it with ``text_of``)."""
    handle = open(log, "w")
    process = subprocess.Popen(batch_command(out, *extra), cwd=REPO, stdout=handle, stderr=subprocess.STDOUT,
                               text=True, env=env)
    handle.close()
    return process


def text_of(log: Path) -> str:
    """A batch's output as lines (its progress line redraws with carriage returns)."""
    return log.read_text(errors="replace").replace("\r", "\n") if log.is_file() else ""


def wait_for(condition, timeout: float, what: str, step: float = 0.05, process: subprocess.Popen | None = None):
    """``condition()``'s first truthy value; AssertionError naming ``what`` after ``timeout`` s or if ``process``
    ended first."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        if process is not None and process.poll() is not None:
            raise AssertionError(f"the batch ended (code {process.returncode}) before {what}")
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def result_files(folder: Path, places: tuple[Path, ...] = ()) -> dict[str, str]:
    """{relative path: sha256} of every result file under ``folder`` (``NOT_RESULTS`` left out), the output folders'
    own paths (``folder`` and ``places``) written as ``<out>``: data/source.json records where the data file is."""
    found = {}
    for path in sorted(folder.rglob("*")):
        relative = path.relative_to(folder)
        if (path.is_file() and relative.parts[0] in RESULTS and path.name not in NOT_RESULT_NAMES
                and path.suffix != ".ipynb" and not path.name.startswith(".")):
            content = path.read_bytes()
            for place in sorted({str(folder), *map(str, places)}, key=len, reverse=True):
                content = content.replace(place.encode(), b"<out>")
            if path.name in ("params.yaml", "source.json"):
                content = _without_provenance(content)
            found[relative.as_posix()] = hashlib.sha256(content).hexdigest()
    return found


def _without_provenance(content: bytes) -> bytes:
    """A record (YAML or JSON) without its ``PROVENANCE`` keys, at any depth, as canonical JSON."""
    import yaml

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in PROVENANCE}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return json.dumps(strip(yaml.safe_load(content)), sort_keys=True, default=str).encode()


def differences(reference: Path, folder: Path) -> list[str]:
    """The result files that differ between two output folders, or exist in one only."""
    a, b = result_files(reference, (folder, *GIVEN)), result_files(folder, (reference, *GIVEN))
    return sorted(name for name in set(a) | set(b) if a.get(name) != b.get(name))


def tree_state(folder: Path) -> dict[str, tuple[int, int]]:
    """{path: (size, mtime)} of every file: what any write would change."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def token_processes(out: Path) -> list:
    """Processes still running with a batch's lock token of ``out`` (its jobs, their kernels)."""
    from gaitlib.common.locks import TOKEN_VARIABLE
    from gaitlib.common.processes import processes_with

    try:
        token = json.loads((out / ".batch" / "lock").read_text() or "{}").get("token")
    except (OSError, ValueError):
        return []
    return processes_with(TOKEN_VARIABLE, token) if token else []


def record(fault: str, did: str, sees: str, same: bool | str) -> None:
    """One row of the table: the fault, what the batch did, what the user sees, and whether the final run files
    equal the uninterrupted batch's byte for byte (yes, no, or why the question does not apply). It rides on the
    running test's report (``pytest_runtest_logreport`` collects it, in the controller when xdist runs the tests)."""
    same = same if isinstance(same, str) else ("yes" if same else "no")
    row = {"fault": fault, "did": did, "sees": sees, "same": same}
    RUNNING[-1].user_properties.append((ROW_PROPERTY, row))


def said(message: str, characters: int) -> str:
    """The first ``characters`` of what the user saw, its temporary folders shown as ``<tmp>`` first: the excerpt
    does not depend on how deep pytest's folder is (one level more under xdist)."""
    return without_tmp_paths(message)[:characters]


ROW_PROPERTY = "fault_row"
RUNNING: list[pytest.Item] = []  # the test running in this process


@pytest.fixture(autouse=True)
def _running_test(request):
    RUNNING.append(request.node)
    yield
    RUNNING.pop()


def pytest_runtest_logreport(report):
    if report.when == "call":
        ROWS.extend(value for name, value in report.user_properties if name == ROW_PROPERTY)


def table(rows: list[dict[str, str]] | None = None) -> str:
    lines = ["| fault | what the batch did | what the user sees | final run files = uninterrupted batch's |",
             "|---|---|---|---|"]
    for row in ROWS if rows is None else rows:
        cells = [row[k].replace("|", "\\|").replace("\n", " ") for k in ("fault", "did", "sees", "same")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pytest_addoption(parser):
    parser.addoption("--reliability-doc", default="", metavar="PATH",
                     help="write the faults table into PATH between its markers (make faults: docs/reliability.md)")


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not ROWS or hasattr(config, "workerinput"):  # an xdist worker: the controller writes the table
        return
    terminalreporter.section("faults: what the batch survived")
    terminalreporter.write_line(table())
    path = config.getoption("--reliability-doc")
    if path:
        doc = Path(path) if Path(path).is_absolute() else REPO / path
        text = doc.read_text()
        if TABLE_START in text and TABLE_END in text:
            old = text.split(TABLE_START, 1)[1].split(TABLE_END, 1)[0]
            # A run of some of the faults (pytest -k) replaces their rows and keeps the others'.
            rows = {row["fault"]: row for row in _rows_of(old)}
            rows.update({row["fault"]: row for row in ROWS})
            seconds = time.monotonic() - START
            stamp = (f"\n\n_Last run: {len(ROWS)} of the {len(rows)} faults, {seconds / 60:.1f} min on "
                     f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}; pytest exit status {exitstatus}._\n\n")
            body = without_tmp_paths(table(list(rows.values())))  # a row names pytest's folder as <tmp>
            write_between(doc, TABLE_START, TABLE_END, "\n\n" + body + stamp)
            terminalreporter.write_line(f"table written to {doc}")


def _rows_of(markdown: str) -> list[dict[str, str]]:
    """The rows of a table ``table`` wrote."""
    import re

    rows = []
    for line in markdown.splitlines():
        if line.startswith("| ") and not line.startswith(("| fault |", "|---")):
            cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip()[1:-1])]
            if len(cells) == 4:
                rows.append(dict(zip(("fault", "did", "sees", "same"), cells)))
    return rows


START = time.monotonic()


@pytest.fixture(scope="session")
def reference(tmp_path_factory, request, child_processes) -> Path:
    """The uninterrupted batch every fault's final files are compared with, made once per session
    (``GAITLIB_FAULTS_REFERENCE``: a copy of that folder instead, one made so by this code, to rerun some faults)."""
    given = os.environ.get("GAITLIB_FAULTS_REFERENCE")
    if given:
        GIVEN.append(Path(given))  # the copy's records name it where they name their own folder
    # Under xdist each worker has its own basetemp below one shared folder: the reference goes there, made once.
    shared = tmp_path_factory.getbasetemp()
    if hasattr(request.config, "workerinput"):
        shared = shared.parent
    folder = shared / "reference"
    folder.mkdir(exist_ok=True)
    out, made = folder / "outputs", folder / "made.json"
    with open(folder / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, also if this process dies
        if not made.is_file():
            if given:
                from conftest import copy_outputs

                copy_outputs(Path(given), out)
            else:
                done = run_batch(out)
                assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-3000:]
                assert "5 ok of 5 jobs" in done.stdout, done.stdout[-2000:]
            made.write_text(json.dumps({"by": os.getpid(), "given": given or None}))
    return out


@pytest.fixture
def copy_of(reference, tmp_path):
    """A private copy of the reference for a test that breaks it (``copy_of()``; ``copy_of(target)``)."""
    from conftest import copy_outputs

    def make(target: Path | None = None) -> Path:
        return copy_outputs(reference, target or tmp_path / "outputs")

    return make


def kernel_of(out: Path, slug: str):
    """The running kernel (a psutil.Process) of the batch job ``slug`` (e.g. 'train_case1_gru-proposed') on
    ``out``, or None: the child of the job's papermill process, whose command names the job's scratch notebook."""
    for process in token_processes(out):
        try:
            if any(f"{slug}.ipynb" in part for part in process.cmdline()):
                children = process.children()
                if children:
                    return children[0]
        except Exception:  # noqa: BLE001 - it ended meanwhile
            continue
    return None
