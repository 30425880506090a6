"""The environment of every process of the study that trains: one function builds it for a batch's job, the seed
pool's workers, the test suite and the CPU digest, so that all of them are pinned alike."""

from __future__ import annotations

from .cpu_pins import with_cpu_pins
from .threads import with_training_threads
from .xla_cache import with_xla_cache


def job_environment(env: dict[str, str], threads: int, xla_cache: bool = True) -> dict[str, str]:
    """``env`` with the training threads at ``threads``, TensorFlow's C++ log quiet, the CPU pins (unless ``env``
    turns them off) and, with ``xla_cache``, the compilation cache keyed by those settings (last, so that its key
    sees every flag)."""
    env = with_cpu_pins(with_training_threads(env, threads))
    env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    return with_xla_cache(env) if xla_cache else env
