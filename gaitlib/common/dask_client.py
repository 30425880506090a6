"""Connections to a Dask scheduler, for every stage that uses one (the batch, the search).

``dask.distributed`` is imported only when a scheduler is used, so local runs never need it.
"""

from __future__ import annotations

import os

ADDRESS_VARIABLE = "DASK_SCHEDULER_ADDRESS"


class ClusterError(RuntimeError):
    """The scheduler cannot be reached, has no workers, or a job could not run on it."""


def scheduler_address(arg: str | None = None) -> str | None:
    """The ``--scheduler`` option, else ``DASK_SCHEDULER_ADDRESS``; None (or empty) means local processes."""
    address = arg if arg is not None else os.environ.get(ADDRESS_VARIABLE, "")
    address = address.strip()
    return address or None


def connect(address: str, timeout: float = 30.0, workers: int = 1):
    """A ``distributed.Client`` on ``address`` with at least ``workers`` workers, or ClusterError naming the address."""
    try:
        from distributed import Client
    except ImportError as err:
        raise ClusterError(f"--scheduler {address}: dask.distributed is not installed ({err}); "
                           "install the pinned environment.txt") from None
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise ClusterError(f"cannot connect to the Dask scheduler at {address} within {timeout:.0f} s: {err}; "
                           f"start one with `dask scheduler` and pass its address (tcp://HOST:PORT)") from None
    try:
        client.wait_for_workers(workers, timeout=timeout)
    except TimeoutError:
        client.close()
        raise ClusterError(f"the Dask scheduler at {address} has no workers after {timeout:.0f} s; "
                           f"start some with `dask worker {address}`") from None
    return client


def worker_address() -> str:
    """The Dask worker this code runs on, or 'local' outside a worker."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"
