"""The thread counts of a process that trains: the trained weights' sums depend on them."""

from __future__ import annotations

THREAD_VARIABLES = ("TF_NUM_INTRAOP_THREADS", "TF_NUM_INTEROP_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                    "MKL_NUM_THREADS")


def with_training_threads(env: dict[str, str], threads: int) -> dict[str, str]:
    """``env`` with every thread pool a training touches (TensorFlow's, OpenMP's, the BLAS') at ``threads``, so that
    every process of the study that trains gets the same count."""
    return {**env, **dict.fromkeys(THREAD_VARIABLES, str(threads))}
