"""A Dask worker killed mid-job on the loopback cluster (a scheduler and two single-slot workers, no nanny): the
scheduler reruns the task on the other worker (Dask's own rule for a task whose worker died,
``distributed.scheduler.allowed-failures``), and the results equal the local batch's byte for byte."""

from __future__ import annotations

import os
import shutil
import signal
import time

import pytest

from .conftest import differences, record, start_batch, text_of

distributed = pytest.importorskip("distributed", reason="the cluster fault needs dask.distributed")


def test_a_dask_worker_killed_mid_job(reference, copy_of, tmp_path):
    from test_cluster import LoopbackCluster, _stop, _wait

    cluster = LoopbackCluster.__new__(LoopbackCluster)
    cluster.processes = []
    try:
        cluster.__init__(tmp_path)
        out = copy_of()
        for seed in ("seed1", "seed2"):  # the training job runs again, on the cluster
            shutil.rmtree(out / "runs" / "case1" / "gru-proposed" / seed)
        env = {k: v for k, v in os.environ.items() if k != "DASK_SCHEDULER_ADDRESS"}
        log = tmp_path / "batch.log"
        batch = start_batch(out, log, "--scheduler", cluster.address, env=env)
        try:
            with cluster.client() as client:
                def training_worker():
                    for worker, keys in client.processing().items():
                        if any(str(key).startswith("train_case") for key in keys):
                            return worker
                    return None

                victim = _wait(training_worker, 600, "the training job on a worker", step=0.2)
                time.sleep(3)  # inside the job: its papermill process is running
                pids = client.run(os.getpid)
            ours = {p.pid for p in cluster.workers}
            assert pids[victim] in ours, (pids, ours)  # one of this cluster's two workers
            os.kill(pids[victim], signal.SIGKILL)
            batch.wait(timeout=1200)
        finally:
            _stop(batch)
    finally:
        cluster.stop()
    text = text_of(log)
    assert batch.returncode == 0, text[-4000:]
    survivor = next(w for w in pids if w != victim)
    line = [x for x in text.splitlines() if "ok  train case1 gru-proposed in" in x]
    assert line and line[0].endswith(f"on {survivor}"), (line, survivor)  # rescheduled on the other worker
    assert " failed  " not in text and "FAILED" not in text  # the rerun is not counted as a failure
    same = differences(reference, out)
    assert same == [], same
    record("a Dask worker killed (SIGKILL) mid-job on the loopback cluster, the training running on it",
           "the scheduler reruns the task on the other worker (Dask's own allowed-failures rule; the killed "
           "worker's papermill process dies with it); the batch exits 0",
           f"`ok  train case1 gru-proposed in N s (...) on {survivor.rsplit(':', 1)[0]}:<port>` (the survivor)",
           True)
