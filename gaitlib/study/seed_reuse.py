"""When a trained seed's folder is reused (docs/reproducibility.md): its fingerprint (what its result depends on,
the library versions included) matches, and its files are exactly those it was written with (``checksums.json``)."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import numpy as np

from gaitlib.common.runs import changed_files, read_params, write_checksums
from gaitlib.common.validation import PARALLELISM_SETTINGS

# What must agree for a seed folder to be reused, or for an ensemble to average a member.
FINGERPRINT_KEYS = ("case", "model", "loss", "phase_encoding", "profile", "seed", "training", "train_tasks",
                    "study_params", "targets_sha256", "gaitlib_source", "versions")


def _versions() -> dict[str, str]:
    from importlib import metadata

    import keras
    import tensorflow as tf

    return {"python": platform.python_version(), "tensorflow": tf.__version__, "keras": keras.__version__,
            "keras_tuner": metadata.version("keras-tuner"), "numpy": np.__version__, "machine": platform.machine()}


def fingerprint(params: dict[str, Any]) -> dict[str, Any]:
    """What a seed folder's result depends on; how the run was spread over processes is left out."""
    found = {key: params.get(key) for key in FINGERPRINT_KEYS}
    if isinstance(found.get("training"), dict):
        found["training"] = {k: v for k, v in found["training"].items() if k not in PARALLELISM_SETTINGS}
    return found


def _differences(expected: dict[str, Any], found: dict[str, Any]) -> list[str]:
    return [key for key in FINGERPRINT_KEYS if expected.get(key) != found.get(key)]


def _finished_params(folder: Path) -> dict[str, Any] | None:
    """The params.yaml of a seed folder that is complete and unchanged since it was written, else None."""
    if all((folder / name).is_file() for name in SEED_FILES) and _intact(folder):
        return read_params(folder)
    return None


def _write_checksums(folder: Path) -> None:
    """sha256 of every file a seed folder holds, as written: a later change by hand is then seen."""
    write_checksums(folder)


def _intact(folder: Path) -> bool:
    """Whether a seed folder's files are exactly those it was written with."""
    return changed_files(folder) == []


SEED_FILES = ("model.keras", "controller.npz", "params.yaml", "predictions.csv", "errors.csv", "continuity.csv")
