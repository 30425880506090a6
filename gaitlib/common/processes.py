"""Child processes and Dask connections, for every stage that starts them (the batch, the search).

``dask.distributed`` is imported only when a scheduler is used, so local runs never need it.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import signal
import sys
from pathlib import Path

ADDRESS_VARIABLE = "DASK_SCHEDULER_ADDRESS"
XLA_CACHE_VARIABLE = "GAITLIB_XLA_CACHE"  # a folder for compiled epochs shared by processes; '' or 'off': none
XLA_CACHE_FLAG = "--tf_xla_persistent_cache_directory"


def _machine() -> str:
    """The TensorFlow version and this CPU (its model and instruction sets): compiled code is kept per both."""
    from importlib.metadata import PackageNotFoundError, version

    for name in ("tensorflow-cpu", "tensorflow", "tensorflow_cpu"):
        try:
            tf_version = version(name)
            break
        except PackageNotFoundError:
            tf_version = "unknown"
    try:
        cpu = [line for line in Path("/proc/cpuinfo").read_text().splitlines()
               if line.startswith(("model name", "flags"))][:2]
    except OSError:
        cpu = [platform.processor()]
    return f"tf{tf_version}-{platform.machine()}-{hashlib.sha256(repr(cpu).encode()).hexdigest()[:10]}"


def xla_cache_dir() -> Path | None:
    """Where XLA's persistent compilation cache lives: ``$GAITLIB_XLA_CACHE`` ('' or 'off': none), else
    ``~/.cache/gaitlib/xla``; one folder per TensorFlow version and CPU. No digest or result reads it: it only
    spares a process the compile of an epoch another process compiled (tests/test_compile_cache.py checks that
    the trained numbers are bit-identical with and without it)."""
    chosen = os.environ.get(XLA_CACHE_VARIABLE)
    if chosen is not None and chosen.strip().lower() in ("", "off"):
        return None
    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return (Path(chosen) if chosen else cache_home / "gaitlib" / "xla") / _machine()


# The kernels every process of the study is held to, so that any x86-64 CPU with AVX2 and FMA computes the same bits
# (docs/reproducibility.md, "Across CPUs"): oneDNN (TensorFlow's kernels) and XLA (the compiled epochs) would use
# AVX-512 where the CPU has it, OpenBLAS (NumPy's matrix products: the baselines, the controller) its SkylakeX
# kernels, and NumPy its own AVX-512 loops (its dispatch groups of NumPy 2.4). They are read when each library loads
# or first runs: a process must start with them.
CPU_PINS = {"ONEDNN_MAX_CPU_ISA": "AVX2", "XLA_FLAGS": "--xla_cpu_max_isa=AVX2", "OPENBLAS_CORETYPE": "Haswell",
            "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
PINS_VARIABLE = "GAITLIB_CPU_PINS"  # 'off': the libraries choose their kernels by CPU (experiments.cpu_dependence)


def with_training_threads(env: dict[str, str], threads: int) -> dict[str, str]:
    """``env`` with every thread pool a training touches (TensorFlow's, OpenMP's, the BLAS') at ``threads``: the
    trained weights' sums depend on them, so every process of the study that trains gets the same count."""
    count = str(threads)
    return {**env, "TF_NUM_INTRAOP_THREADS": count, "TF_NUM_INTEROP_THREADS": count, "OMP_NUM_THREADS": count,
            "OPENBLAS_NUM_THREADS": count, "MKL_NUM_THREADS": count}


def with_cpu_pins(env: dict[str, str], pins: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` with ``pins`` (the study's CPU_PINS by default, unless ``env`` turns them off); XLA_FLAGS are merged
    with any already there."""
    if pins is None and env.get(PINS_VARIABLE, "").strip().lower() == "off":
        return dict(env)
    pins = CPU_PINS if pins is None else pins
    merged = {**env, **{k: v for k, v in pins.items() if k != "XLA_FLAGS"}}
    if "XLA_FLAGS" in pins:
        kept = [flag for flag in env.get("XLA_FLAGS", "").split() if not flag.startswith("--xla_cpu_max_isa")]
        merged["XLA_FLAGS"] = " ".join([*kept, pins["XLA_FLAGS"]])
    return merged


def with_xla_cache(env: dict[str, str]) -> dict[str, str]:
    """``env`` with ``TF_XLA_FLAGS`` naming the persistent compilation cache (other flags there are kept; a cache
    flag already there wins). For a process that has not started TensorFlow yet."""
    folder = xla_cache_dir()
    flags = env.get("TF_XLA_FLAGS", "")
    if folder is None or XLA_CACHE_FLAG in flags:
        return dict(env)
    folder.mkdir(parents=True, exist_ok=True)
    return {**env, "TF_XLA_FLAGS": f"{flags} {XLA_CACHE_FLAG}={folder}".strip()}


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


try:  # loaded here, not in the forked child, where loading a library is not safe
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
except OSError:
    _LIBC = None


def die_with_parent() -> None:
    """In the child, before exec: get SIGKILL when the worker dies, so a dead worker leaves no job running."""
    if _LIBC is not None:  # elsewhere the orphan finishes into its own scratch file, which nothing reads
        _LIBC.prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG


def end_process_tree(pid: int, grace_s: float = 3.0) -> None:
    """End a process and every process it started (a papermill job and its kernel, which runs in a session of its
    own): SIGTERM, then SIGKILL for any still alive after ``grace_s`` (a stopped or hung kernel included). Nothing
    is reaped here: the parent of ``pid`` still reads its exit status."""
    import time

    import psutil

    try:
        root = psutil.Process(pid)
        family = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return

    def ended(process) -> bool:
        try:
            return process.status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    for signal_of in ("terminate", "kill"):
        for process in family:
            try:
                if not ended(process):
                    getattr(process, signal_of)()
            except psutil.NoSuchProcess:
                pass
        end = time.monotonic() + grace_s
        while time.monotonic() < end and not all(ended(process) for process in family):
            time.sleep(0.05)


def processes_with(variable: str, value: str) -> list:
    """This user's processes whose environment has ``variable=value`` (e.g. the kernels of a killed batch, which
    outlive it by up to a second), as psutil.Process objects; none but this process."""
    import psutil

    found = []
    for process in psutil.process_iter():
        try:
            if process.pid != os.getpid() and process.environ().get(variable) == value:
                found.append(process)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess, OSError):
            continue
    return found


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
