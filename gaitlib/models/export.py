"""Export trained gait models to the NumPy-only controller format read by ``gaitlib.deploy.controller``.

One ``.npz`` per model (``gaitlib.deploy.controller_files`` writes it, atomically): the arrays
``w0``, ``w1``, ... (float32, as trained), ``joints``, ``trained_ranges`` and
``normalisation_ranges`` ((3, 2) each: phase, incline deg, speed m/s) and ``spec``, a JSON text
with the architecture (model kind, members, per layer its type, units, activations,
bidirectional flag and which arrays hold its weights), the same two ranges and the training
tasks. The two ranges are kept apart: the trained range (the smallest and largest speed and
incline of ``train_tasks``; the controller refuses queries outside it unless asked to clamp or
extrapolate) and the normalisation range (``params/study.yaml``; the inputs' map to [0, 1] and
the limit of extrapolation). Export therefore needs ``train_tasks``. Recurrent
kernels are left out by default: the models see one time step from a zero state, so they
multiply zeros (``include_recurrent=True`` stores them anyway, the controller ignores them).
"""

from __future__ import annotations

from pathlib import Path

import keras
import numpy as np

from gaitlib.common.config import Study
from gaitlib.data.preprocess import encode_phase, n_model_inputs
from gaitlib.deploy.controller import Controller
from gaitlib.deploy.controller import load as load_controller
from gaitlib.deploy.controller_files import (
    add_personal,
    add_personal_population,
    add_trained,
    header,
    write_controller,
)

from .architectures import one_step_layers

MODEL_INPUTS = {"linear": ("phase", "incline", "speed"),
                "periodic": ("sin(2 pi phase)", "cos(2 pi phase)", "incline", "speed")}
ONE_STEP_NOTE = ("recurrent layers see one time step from a zero state: the recurrent kernels "
                 "(and an LSTM's forget gate) multiply zeros and are not needed")


def _activation_name(fn) -> str:
    return getattr(fn, "__name__", str(fn))


class _Arrays:
    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def add(self, value) -> str:
        key = f"w{len(self.arrays)}"
        self.arrays[key] = np.asarray(keras.ops.convert_to_numpy(value), dtype=np.float32)
        return key


def _recurrent_spec(layer, arrays: _Arrays, include_recurrent: bool) -> dict:
    cell = layer.cell
    entry = {"kernel": arrays.add(cell.kernel)}
    if cell.use_bias:
        entry["bias"] = arrays.add(cell.bias)
    else:
        n = cell.kernel.shape[1]
        shape = (2, n) if isinstance(layer, keras.layers.GRU) and cell.reset_after else (n,)
        entry["bias"] = arrays.add(np.zeros(shape, np.float32))
    if include_recurrent:
        entry["recurrent_kernel"] = arrays.add(cell.recurrent_kernel)
    return entry


def _member_spec(model: keras.Model, arrays: _Arrays, include_recurrent: bool, encoding: str = "linear") -> dict:
    width, expected = int(model.inputs[0].shape[-1]), n_model_inputs(encoding)
    if width != expected:
        raise ValueError(f"model {model.name}: expected {expected} inputs ({', '.join(MODEL_INPUTS[encoding])}) "
                         f"for phase_encoding={encoding!r}, got {width}")
    layers, kind = [], "dnn"
    for layer_kind, group in one_step_layers(model):
        if layer_kind == "dense":
            layer = group[0]
            layers.append({"type": "dense", "units": int(layer.units),
                           "activation": _activation_name(layer.activation),
                           "kernel": arrays.add(layer.kernel),
                           "bias": arrays.add(layer.bias if layer.use_bias else np.zeros(layer.units))})
            continue
        bidirectional = len(group) == 2
        cell = group[0].cell
        rtype = "lstm" if isinstance(group[0], keras.layers.LSTM) else "gru"
        kind = ("bi" if bidirectional else "") + rtype
        spec = {"type": rtype, "units": int(cell.units), "bidirectional": bidirectional,
                "activation": _activation_name(cell.activation),
                "recurrent_activation": _activation_name(cell.recurrent_activation),
                "directions": [_recurrent_spec(r, arrays, include_recurrent) for r in group]}
        if rtype == "gru":
            spec["reset_after"] = bool(cell.reset_after)
        layers.append(spec)
    return {"name": model.name, "kind": kind, "layers": layers}


def _members(model: keras.Model) -> list[keras.Model]:
    """The member models of an ensemble (nested Models averaged by an Average layer), or [model]."""
    nested = [layer for layer in model.layers if isinstance(layer, keras.Model)]
    if not nested:
        return [model]
    others = [layer for layer in model.layers if not isinstance(layer, (keras.Model, keras.layers.InputLayer))]
    if len(others) != 1 or not isinstance(others[0], keras.layers.Average):
        raise ValueError(f"model {model.name}: nested models must be combined by exactly one Average layer, "
                         f"found {[type(o).__name__ for o in others]}")
    return nested


def controller_content(model: keras.Model, study: Study, include_recurrent: bool = False, *, train_tasks,
                       phase_encoding: str = "linear", personal: dict | None = None) -> tuple[dict, dict]:
    """(spec, arrays): what ``export_controller`` writes for ``model``, in memory (its arguments)."""
    arrays = _Arrays()
    members = [_member_spec(m, arrays, include_recurrent, phase_encoding) for m in _members(model)]
    spec = add_trained(header(model.name, "keras", study.joints, study.normalisation), train_tasks)
    spec.update(phase_encoding=phase_encoding, model_inputs=list(MODEL_INPUTS[phase_encoding]),
                architecture=members[0]["kind"] if len(members) == 1 else "ensemble",
                members=members, combine="mean", evaluation=ONE_STEP_NOTE,
                recurrent_kernels_included=bool(include_recurrent))
    add_personal(spec, arrays.arrays, personal)
    add_personal_population(spec, arrays.arrays)
    return spec, arrays.arrays


def check_against_model(controller: Controller, model: keras.Model, phase_encoding: str, where: str) -> None:
    """ValueError naming ``where`` when ``controller`` differs from ``model(x)`` on a few hundred points by more
    than 1e-3 deg (per 100 deg of output)."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (256, 3)).astype(np.float32)
    encoded = encode_phase(x, phase_encoding).astype(np.float32)
    theirs = np.asarray(keras.ops.convert_to_numpy(model(encoded, training=False)), dtype=np.float64)
    ours = controller.predict_normalised(x)
    worst = float(np.max(np.abs(ours - theirs)))
    if not worst <= 1e-3 * max(1.0, float(np.abs(theirs).max()) / 100):
        raise ValueError(f"{where}: the exported controller differs from the Keras model by {worst:.3g} deg")


def export_controller(model: keras.Model, path: Path | str, study: Study, include_recurrent: bool = False,
                      verify: bool = True, *, train_tasks, phase_encoding: str = "linear",
                      personal: dict | None = None) -> Path:
    """Write ``model`` (any of the seven, ensembles included) as one controller ``.npz``.

    ``train_tasks``: the (speed m/s, incline deg) tasks the model was trained on (e.g.
    ``config.load_case(case, study)``); their min/max is the trained range the controller checks.
    ``phase_encoding``: how the model was fed phase ('linear', or 'periodic': sin and cos of
    2 pi phase, four inputs); the controller applies it, so its API is the same for both.
    ``personal``: the training subjects' curves (``data.preprocess.personal_reference``) that
    ``Controller.personalized`` needs; None: a controller that cannot be personalized.

    With ``verify`` (default) the written file is loaded back and checked against
    ``model(x)`` on a few hundred grid points (max difference 1e-3 deg, else ValueError).
    """
    spec, arrays = controller_content(model, study, include_recurrent, train_tasks=train_tasks,
                                      phase_encoding=phase_encoding, personal=personal)
    path = write_controller(path, spec, arrays)
    if verify:
        check_against_model(load_controller(path), model, phase_encoding, str(path))
    return path



