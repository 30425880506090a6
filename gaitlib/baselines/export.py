"""Every fitted baseline as a ``controller.npz`` that ``gaitlib.deploy.controller`` evaluates, like a learned
model's: the basis model's coefficients (kind ``basis``), or the FSM's and the interpolation's training strides
and their rule between tasks (kind ``task_curves``). Each baseline states its own part
(``controller_block``); this module adds the header, the trained range and the personal arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gaitlib.common.config import Study
from gaitlib.deploy.controller import Controller
from gaitlib.deploy.controller_files import (
    add_personal,
    add_personal_population,
    add_trained,
    controller_of,
    header,
    write_controller,
)

from .fit import Baseline


def baseline_controller_content(model: Baseline, study: Study, *, train_tasks,
                                personal: dict | None = None) -> tuple[dict, dict]:
    """(spec, arrays) of a fitted baseline's controller file, in memory. ``train_tasks``: the (speed m/s,
    incline deg) tasks it was fitted on (its trained range); ``personal``: the training subjects' curves
    (``data.preprocess.personal_reference``) that ``Controller.personalized`` needs, or None."""
    kind, block, arrays = model.controller_block()
    spec = add_trained(header(model.name, kind, model.joints, study.normalisation), train_tasks)
    spec[kind] = block
    arrays = {key: np.asarray(value) for key, value in arrays.items()}
    add_personal(spec, arrays, personal)
    add_personal_population(spec, arrays)
    return spec, arrays


def baseline_controller(model: Baseline, study: Study, *, train_tasks) -> Controller:
    """The controller a fitted baseline exports, without writing it."""
    return controller_of(*baseline_controller_content(model, study, train_tasks=train_tasks))


def export_baseline(model: Baseline, path: Path | str, study: Study, *, train_tasks,
                    personal: dict | None = None) -> Path:
    """Write a fitted baseline (basis, FSM or interpolation) as one controller ``.npz``, atomically."""
    return write_controller(path, *baseline_controller_content(model, study, train_tasks=train_tasks,
                                                               personal=personal))
