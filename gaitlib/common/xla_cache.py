"""XLA's persistent compilation cache, shared by the study's processes: one folder per everything that changes the
compiled code.

A folder is named from the TensorFlow version, the CPU (its model and instruction sets), and a digest of every
setting that changes what XLA compiles: ``XLA_FLAGS``, ``TF_XLA_FLAGS`` (less the cache's own flag) and the CPU pins
(``cpu_pins.CPU_PINS``' variables, as the process has them). A change to any of them starts a new, empty folder;
the old folders are never read again and stay on disk until deleted (the whole cache may be deleted at any time:
it only spares a process the compile of an epoch another process compiled).
"""

from __future__ import annotations

import hashlib
import os
import platform
from pathlib import Path

from .cpu_pins import CPU_PINS
from .machine import cpu_lines

XLA_CACHE_VARIABLE = "GAITLIB_XLA_CACHE"  # a folder for compiled epochs shared by processes; '' or 'off': none
XLA_CACHE_FLAG = "--tf_xla_persistent_cache_directory"
COMPILE_VARIABLES = ("XLA_FLAGS", "TF_XLA_FLAGS", *sorted(CPU_PINS))  # what changes the code XLA compiles


def _short_digest(value: object) -> str:
    return hashlib.sha256(repr(value).encode()).hexdigest()[:10]


def _tensorflow_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    for name in ("tensorflow-cpu", "tensorflow", "tensorflow_cpu"):
        try:
            return version(name)
        except PackageNotFoundError:
            continue
    return "unknown"


def _cpu() -> str:
    """A digest of this CPU's model name and instruction sets."""
    return _short_digest(cpu_lines())


def compile_settings(env: dict[str, str]) -> dict[str, str]:
    """The settings of ``env`` that change compiled code, the cache's own flag left out (it names the folder)."""
    settings = {}
    for name in COMPILE_VARIABLES:
        flags = env.get(name, "").split()
        kept = [flag for flag in flags if not flag.startswith(XLA_CACHE_FLAG)]
        if kept:
            settings[name] = " ".join(kept)
    return settings


def cache_key(env: dict[str, str]) -> str:
    """The cache folder's name for a process with environment ``env`` on this machine."""
    return (f"tf{_tensorflow_version()}-{platform.machine()}-{_cpu()}-"
            f"flags{_short_digest(sorted(compile_settings(env).items()))}")


def xla_cache_dir(env: dict[str, str] | None = None) -> Path | None:
    """Where a process with ``env`` (this process's environment by default) keeps XLA's compiled code:
    ``$GAITLIB_XLA_CACHE`` ('' or 'off': none), else ``~/.cache/gaitlib/xla``, one folder per ``cache_key``.
    No digest or result reads it (tests/test_compile_cache.py checks that the trained numbers are bit-identical
    with and without it)."""
    env = dict(os.environ) if env is None else env
    chosen = env.get(XLA_CACHE_VARIABLE)
    if chosen is not None and chosen.strip().lower() in ("", "off"):
        return None
    cache_home = Path(env.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return (Path(chosen) if chosen else cache_home / "gaitlib" / "xla") / cache_key(env)


def with_xla_cache(env: dict[str, str]) -> dict[str, str]:
    """``env`` with ``TF_XLA_FLAGS`` naming the persistent compilation cache for ``env``'s own settings (other flags
    there are kept; a cache flag already there wins). For a process that has not started TensorFlow yet: apply it
    after the pins and any other flag, as ``training_env.job_environment`` does."""
    folder = xla_cache_dir(env)
    flags = env.get("TF_XLA_FLAGS", "")
    if folder is None or XLA_CACHE_FLAG in flags:
        return dict(env)
    folder.mkdir(parents=True, exist_ok=True)
    return {**env, "TF_XLA_FLAGS": f"{flags} {XLA_CACHE_FLAG}={folder}".strip()}
