"""A real Dask cluster on loopback: the batch's checks of its workers, and the search in KerasTuner's distributed
mode.

The module starts its own ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (no nanny: a
killed worker stays dead, so its job must move to the other one) and stops them itself. dask.distributed
is imported at the top on purpose: without it these tests fail, they do not skip. The batch itself on this cluster,
a worker killed under its training job and the results byte for byte those of the local batch, is the fault suite's
(tests/faults/test_cluster_worker.py, ``make faults``), on the fault suite's reference batch.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import distributed  # noqa: F401 - a missing dask.distributed must fail this module, not skip it
import numpy as np
import pytest

from conftest import REPO

DASK = Path(sys.executable).parent / "dask"


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=15)


def _wait(condition, timeout: float, what: str, step: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class LoopbackCluster:
    """A scheduler and two single-slot workers on 127.0.0.1, as a user would start them by hand."""

    def __init__(self, folder: Path):
        self.folder, self.processes, self.workers = folder, [], []
        scheduler_file = folder / "scheduler.json"
        self.scheduler = self._start("scheduler", [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                                   "--no-dashboard", "--scheduler-file", str(scheduler_file)])
        info = _wait(lambda: scheduler_file.is_file() and json.loads(scheduler_file.read_text() or "{}"), 60,
                     "the scheduler file")
        self.address = info["address"]
        for k in range(2):
            self.workers.append(self._start(f"worker{k}", [str(DASK), "worker", self.address, "--nthreads", "1",
                                                           "--nworkers", "1", "--no-nanny", "--host", "127.0.0.1",
                                                           "--no-dashboard"]))
        with self.client() as client:
            client.wait_for_workers(2, timeout=60)

    def _start(self, name: str, command: list[str]) -> subprocess.Popen:
        log = open(self.folder / f"{name}.log", "w")
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
        log.close()
        self.processes.append(process)
        return process

    def client(self):
        return distributed.Client(self.address, timeout=30, set_as_default=False)

    def stop(self) -> None:
        for process in reversed(self.processes):  # workers first, then the scheduler
            _stop(process)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, child_processes):
    folder = tmp_path_factory.mktemp("dask")
    started = LoopbackCluster.__new__(LoopbackCluster)
    started.processes = []
    try:
        started.__init__(folder)
        yield started
    finally:
        started.stop()


def test_mismatched_and_unreachable_clusters_are_named(cluster, tmp_path):
    from gaitlib.study.cluster import ClusterError, ClusterMismatch, check_workers, connect, local_report, write_token

    with cluster.client() as client:
        expected = local_report(str(tmp_path), write_token(tmp_path))
        workers = list(client.nthreads())
        assert workers and set(check_workers(client, expected, tmp_path)) == set(workers)
        with pytest.raises(ClusterMismatch) as err:
            check_workers(client, {**expected, "gaitlib": "9.9.9", "repository": "/elsewhere"}, tmp_path)
    message = str(err.value)
    assert all(f"worker {w}: gaitlib" in message for w in workers), message
    assert message.count("gaitlib expected '9.9.9', found '0.1.0'") == len(workers)
    assert "repository expected '/elsewhere'" in message and "tcp://127.0.0.1:" in message

    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        closed = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
    with pytest.raises(ClusterError, match=f"cannot connect to the Dask scheduler at {closed}"):
        connect(closed, timeout=3)
    result = subprocess.run([sys.executable, "-m", "gaitlib.batch", "--profile", "smoke", "--output-dir",
                             str(tmp_path / "out"), "--scheduler", closed], cwd=REPO, capture_output=True, text=True,
                            timeout=120, env={**os.environ, "GAITLIB_CLUSTER_TIMEOUT": "3"})
    assert result.returncode == 2 and closed in result.stderr, result.stderr[-2000:]


def test_a_worker_with_other_code_or_another_folder_is_refused(cluster, tmp_path):
    """A worker started from a copy of the repository with one changed module, at another path, is named with the
    field that differs; a token the workers do not read back (another output folder) is named too."""
    import shutil

    from gaitlib.study.cluster import ClusterMismatch, check_workers, local_report, write_token

    copy = tmp_path / "repo"
    for name in ("gaitlib", "params"):
        shutil.copytree(REPO / name, copy / name, ignore=shutil.ignore_patterns("__pycache__"))
    changed = copy / "gaitlib" / "report" / "html.py"
    changed.write_text(changed.read_text() + "\n# another line\n")
    log = open(tmp_path / "other-worker.log", "w")
    other = subprocess.Popen([str(DASK), "worker", cluster.address, "--nthreads", "1", "--no-nanny", "--host",
                              "127.0.0.1", "--no-dashboard"], stdout=log, stderr=subprocess.STDOUT, cwd=copy,
                             env={**os.environ, "PYTHONPATH": str(copy)})
    log.close()
    try:
        with cluster.client() as client:
            before = set(client.nthreads())
            _wait(lambda: len(set(client.nthreads()) - before) == 1, 60, "the other worker")
            stranger = (set(client.nthreads()) - before).pop()
            out = tmp_path / "out"
            expected = local_report(str(out), write_token(out))
            with pytest.raises(ClusterMismatch) as err:
                check_workers(client, expected, out)
            message = str(err.value)
            assert f"worker {stranger}: gaitlib source differs" in message, message
            assert f"worker {stranger}: repository expected" in message
            assert all(f"worker {w}: gaitlib source" not in message for w in before)
            with pytest.raises(ClusterMismatch) as err:
                check_workers(client, {**expected, "output folder token": "a token nobody wrote"}, out)
            assert all(f"worker {w}: does not see this batch's output folder" in str(err.value) for w in before)
    finally:
        _stop(other)


def test_distributed_search_uses_both_tuners_and_returns_the_best(tmp_path, child_processes):
    from gaitlib.models.losses import pack_targets
    from gaitlib.models.tuning import bayesian_search

    rng = np.random.default_rng(0)

    def data(n):
        return rng.normal(size=(n, 3)).astype("float32"), pack_targets(rng.normal(size=(n, 3)), np.ones((n, 3)))

    search = {"max_trials": 4, "epochs": [1, 2], "learning_rate": [0.001, 0.01], "batch_size": [32, 64]}
    project = tmp_path / "tuning" / "dnn-proposed"
    start = time.monotonic()
    best = bayesian_search("dnn", "proposed", (8, 8), search, data(300), data(100), project, seed=1,
                           search_workers=2)
    assert time.monotonic() - start < 180
    assert best["trials"] == 4 and best["failed_trials"] == []
    assert set(best["trials_by_tuner"]) == {"tuner0", "tuner1"}  # both tuner processes ran trials
    assert sorted(t for ids in best["trials_by_tuner"].values() for t in ids) == ["0", "1", "2", "3"]
    assert 1 <= best["epochs"] <= 2 and best["batch_size"] in (32, 64) and 0.001 <= best["learning_rate"] <= 0.01
    scores = [json.loads(p.read_text())["score"] for p in project.glob("trial_*/trial.json")]
    assert best["val_loss"] == min(scores)
    for trial_id in best["trials_by_tuner"]["tuner1"]:
        assert json.loads((project / f"trial_{trial_id}" / "ran_by.json").read_text())["tuner_id"] == "tuner1"


def test_a_tuned_run_records_which_tuner_ran_each_trial(outputs_copy, child_processes):
    """tune + search_workers through the training code: two local tuner processes, best values written."""
    import yaml

    from gaitlib.study.training import train_run

    run = train_run("", outputs_copy, 1, "dnn", "proposed", "smoke", seeds=[1],
                    overrides={"tune": True, "search_workers": 2})
    folder = run.seeds[0].folder
    tuned = yaml.safe_load((folder / "params.yaml").read_text())["tuned"]
    best = yaml.safe_load((folder / "best_hyperparameters.yaml").read_text())
    ran = sorted(t for ids in tuned["trials_by_tuner"].values() for t in ids)
    assert set(tuned["trials_by_tuner"]) <= {"tuner0", "tuner1"} and len(ran) == tuned["trials"] == 2
    assert tuned["search_workers"] == 2 and tuned["failed_trials"] == []
    assert {k: best[k] for k in ("epochs", "learning_rate", "batch_size")} == {
        k: tuned[k] for k in ("epochs", "learning_rate", "batch_size")}
