"""The batch on a Dask distributed cluster: connecting, checking the workers, and running one job on a worker.

Dask does the scheduling: each job is one task that holds one worker thread while its papermill process
runs, so a worker started with ``--nthreads N`` runs N jobs at a time; a task on a worker that dies is
rescheduled on another by the scheduler itself (``distributed.scheduler.allowed-failures``). The workers
must see the repository and the output folder at the same paths as the batch (a shared filesystem):
``check_workers`` stops the batch before any job runs when one does not.

``dask.distributed`` is imported only here and only when a scheduler is used, so the local batch never
needs it.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

from gaitlib.common.dask_client import (  # noqa: F401 - connect and the errors are this module's API too
    ADDRESS_VARIABLE,
    ClusterError,
    connect,
    scheduler_address,
    worker_address,
)
from gaitlib.common.locks import TOKEN_VARIABLE
from gaitlib.common.processes import with_parent
from gaitlib.common.xla_cache import with_xla_cache


class ClusterMismatch(ClusterError):
    """A worker does not see the batch's repository, environment or output folder."""


TOKEN_FILE = ".batch/worker-token"  # under the output folder: written by the batch, read back by every worker
REMOTE_FOLDER = "remote"            # under .batch/: each remote job's .alive file, and a killed batch's cancel mark
HEARTBEAT_S = 2.0                   # how often a remote job says it is alive
CANCELLED = -9                      # the return code of a job its batch's successor cancelled


def write_token(output_dir: str | Path) -> str:
    """A fresh token in the output folder, which every worker must read back (the same folder, not a copy)."""
    token = uuid.uuid4().hex
    path = Path(output_dir) / TOKEN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(token)
    return token


def local_report(output_dir: str, token: str = "") -> dict[str, Any]:
    """What the batch's own process has, the reference every worker is compared with: the repository, the
    version, the environment, the digest of the whole gaitlib source, and the output folder's token."""
    from gaitlib import __version__
    from gaitlib.common.provenance import environment_digest, source_digest
    from gaitlib.common.runs import REPO

    return {"repository": str(REPO), "gaitlib": __version__, "environment": environment_digest(),
            "gaitlib source": source_digest(), "output folder token": token,
            "output folder writable": True, "output_dir": str(output_dir)}


def worker_report(output_dir: str) -> dict[str, Any]:
    """Run on each worker (``client.run``): its repository path, gaitlib version, environment digest, the digest
    of the gaitlib source it imports, the token it reads in the output folder, and whether it can really write
    that folder (a temporary file made and deleted there)."""
    import gaitlib
    from gaitlib.common.provenance import environment_digest, source_digest
    from gaitlib.common.runs import REPO

    try:
        token = (Path(output_dir) / TOKEN_FILE).read_text().strip()
    except OSError as err:
        token = f"(cannot read {Path(output_dir) / TOKEN_FILE}: {err.strerror})"

    writable, why = True, ""
    try:
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        handle, name = tempfile.mkstemp(prefix=".worker-write-test-", dir=output_dir)
        os.close(handle)
        os.unlink(name)
    except OSError as err:
        writable, why = False, str(err)
    return {"repository": str(REPO), "gaitlib": gaitlib.__version__, "environment": environment_digest(),
            "gaitlib source": source_digest(), "output folder token": token,
            "output folder writable": writable, "output_dir": str(output_dir), "write error": why,
            "host": socket.gethostname(), "pid": os.getpid()}


def _environment_difference(expected: str, found: str) -> str:
    """The packages whose versions differ between two environment digests, e.g. 'keras 3.16.0 vs 3.15.0'."""
    try:
        a, b = json.loads(expected), json.loads(found)
    except ValueError:
        return f"expected {expected}, found {found}"
    parts = [f"{key} {a.get(key, '(missing)')} vs {b.get(key, '(missing)')}"
             for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key)]
    return "expected vs found: " + "; ".join(parts)


def mismatches(expected: dict[str, Any], reports: dict[str, dict[str, Any]]) -> list[str]:
    """One line per worker and field that differs from ``expected``, naming the worker."""
    lines = []
    for worker, report in sorted(reports.items()):
        for key in ("repository", "gaitlib", "gaitlib source", "environment", "output folder token",
                    "output folder writable"):
            if report.get(key) == expected[key]:
                continue
            if key == "environment":
                difference = _environment_difference(expected[key], report.get(key, ""))
                lines.append(f"worker {worker}: environment differs ({difference})")
            elif key == "gaitlib source":
                lines.append(f"worker {worker}: gaitlib source differs (another checkout or a changed module: "
                             f"expected digest {str(expected[key])[:12]}, found {str(report.get(key))[:12]})")
            elif key == "output folder token":
                lines.append(f"worker {worker}: does not see this batch's output folder (the token "
                             f"{expected[key]!r} the batch just wrote, found {report.get(key)!r})")
            elif key == "output folder writable":
                lines.append(f"worker {worker}: cannot write the output folder {report.get('output_dir')} "
                             f"({report.get('write error') or 'no reason given'})")
            else:
                lines.append(f"worker {worker}: {key} expected {expected[key]!r}, found {report.get(key)!r}")
    return lines


def check_workers(client, expected: dict[str, Any], output_dir: str | Path) -> dict[str, dict[str, Any]]:
    """Every worker's report; ClusterMismatch naming each worker and field at fault when one differs."""
    try:
        reports = client.run(worker_report, str(output_dir))
    except Exception as err:  # noqa: BLE001 - e.g. gaitlib not importable on a worker
        raise ClusterMismatch(f"the workers could not report their set-up ({type(err).__name__}: {err}); "
                              "each worker must run in this repository's environment, on a shared filesystem") from None
    if not reports:
        raise ClusterError("the scheduler has no workers")
    lines = mismatches(expected, reports)
    if lines:
        raise ClusterMismatch("the cluster does not match this batch (the workers need the same repository, "
                              "environment and output folder, on a shared filesystem):\n  " + "\n  ".join(lines))
    return reports


def run_job(argv: list[str], env: dict[str, str], log: str, scratch_dir: str, slug: str, cwd: str,
            append: bool = False) -> dict[str, Any]:
    """One job on a worker: ``python <argv...>`` with the scratch notebook ``{scratch}`` made unique per attempt.

    Submitted by the batch as a Dask task; it holds its worker thread (its slot) while the process runs. A
    rerun after a worker died gets a fresh scratch file, so nothing of the dead attempt is moved into place.
    """
    worker = worker_address()
    Path(scratch_dir).mkdir(parents=True, exist_ok=True)
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    scratch = str(Path(scratch_dir) / f"{slug}.{uuid.uuid4().hex[:8]}.ipynb")
    command = [sys.executable] + [scratch if part == "{scratch}" else part for part in argv]
    token = env.get(TOKEN_VARIABLE, "")
    remote = Path(scratch_dir).parent / REMOTE_FOLDER  # the batch's state folder, on the shared filesystem
    start = time.perf_counter()
    if token and (remote / f"cancel-{token}").exists():  # its batch was killed and replaced: never start
        return {"returncode": CANCELLED, "seconds": 0.0, "worker": worker, "scratch": scratch}
    remote.mkdir(parents=True, exist_ok=True)
    alive = remote / f"{slug}.{uuid.uuid4().hex[:8]}.alive"
    with open(log, "a" if append else "w") as handle:
        handle.write(f"# on Dask worker {worker} (host {socket.gethostname()}, PID {os.getpid()})\n")
        handle.flush()
        # The job's process (gaitlib.study.kernel_watch) dies with this worker: it arms that itself, from the PID
        # ``with_parent`` names.
        process = subprocess.Popen(command, stdout=handle, stderr=subprocess.STDOUT, cwd=cwd,
                                   env=with_parent(with_xla_cache({**os.environ, **env})))
        returncode = _watch(process, alive, remote / f"cancel-{token}", {"token": token, "worker": worker,
                                                                          "job": slug})
    return {"returncode": returncode, "seconds": time.perf_counter() - start, "worker": worker,
            "scratch": scratch}


def _watch(process: subprocess.Popen, alive: Path, cancel: Path, record: dict[str, Any]) -> int:
    """Wait for a remote job's process, refreshing its ``.alive`` file (so no batch takes the folder over while
    it runs) and killing it when its batch has been cancelled (``cancel`` appears); its return code."""
    try:
        while True:
            alive.write_text(json.dumps(record))
            try:
                return process.wait(timeout=HEARTBEAT_S)
            except subprocess.TimeoutExpired:
                if cancel.exists():
                    process.kill()
                    process.wait()
                    return CANCELLED
    finally:
        alive.unlink(missing_ok=True)


def remote_jobs(state_dir: Path | str, token: str, fresh_s: float = 6.0) -> list[str]:
    """The jobs of the batch with ``token`` that still run on some worker (their ``.alive`` file is fresh)."""
    found = []
    for path in sorted((Path(state_dir) / REMOTE_FOLDER).glob("*.alive")):
        try:
            record = json.loads(path.read_text())
            age = time.time() - path.stat().st_mtime
        except (OSError, ValueError):
            continue
        if record.get("token") == token and age < fresh_s:
            found.append(f"{record.get('job')} on {record.get('worker')}")
    return found


def cancel_remote_jobs(state_dir: Path | str, token: str, timeout_s: float = 120.0) -> list[str]:
    """Cancel every job of the (killed) batch with ``token`` still running on the cluster, and wait until they
    have stopped: the jobs that were cancelled. Jobs not started yet see the mark and never start. RuntimeError
    naming the jobs if some still run after ``timeout_s``."""
    remote = Path(state_dir) / REMOTE_FOLDER
    running = remote_jobs(state_dir, token)
    remote.mkdir(parents=True, exist_ok=True)
    (remote / f"cancel-{token}").write_text(time.strftime("%Y-%m-%d %H:%M:%S %z"))
    end = time.monotonic() + timeout_s
    while remote_jobs(state_dir, token):
        if time.monotonic() > end:
            still = ", ".join(remote_jobs(state_dir, token))
            raise RuntimeError(f"the killed batch's jobs still run on the cluster after {timeout_s:.0f} s: {still}")
        time.sleep(0.5)
    return running


def submit_job(client, key: str, argv: list[str], env: dict[str, str], log: Path, scratch_dir: Path, slug: str,
               cwd: Path, append: bool = False) -> dict[str, Any]:
    """Run ``run_job`` on the cluster and wait for it; a job whose workers kept dying raises ClusterError."""
    future = client.submit(run_job, argv, env, str(log), str(scratch_dir), slug, str(cwd), append,
                           key=f"{key}-{uuid.uuid4().hex[:8]}", pure=False, retries=0)
    try:
        return future.result()
    except Exception as err:  # noqa: BLE001 - KilledWorker, a lost scheduler: the job failed, the batch goes on
        raise ClusterError(f"{key}: the cluster could not run it ({type(err).__name__}: {err})") from None
