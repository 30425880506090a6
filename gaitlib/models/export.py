"""Export trained gait models to the NumPy-only controller format read by ``gaitlib.deploy.controller``.

One ``.npz`` per model, written atomically (a temporary file, then ``os.replace``): the arrays
``w0``, ``w1``, ... (float32, as trained), ``joints``, ``trained_ranges`` and
``normalisation_ranges`` ((3, 2) each: phase, incline deg, speed m/s) and ``spec``, a JSON text
with the architecture (model kind, members, per layer its type, units, activations,
bidirectional flag and which arrays hold its weights), the same two ranges and the training
tasks. The two ranges are kept apart: the trained range (the smallest and largest speed and
incline of ``train_tasks``; the controller refuses queries outside it unless asked to clamp or
extrapolate) and the normalisation range (``params/study.yaml``; the inputs' map to [0, 1] and
the limit of extrapolation). Both export functions therefore need ``train_tasks``. Recurrent
kernels are left out by default: the models see one time step from a zero state, so they
multiply zeros (``include_recurrent=True`` stores them anyway, the controller ignores them).
"""

from __future__ import annotations

import io
import json
import os
import uuid
from pathlib import Path

import keras
import numpy as np

from gaitlib.common.config import Study
from gaitlib.data.preprocess import encode_phase, n_model_inputs
from gaitlib.deploy.controller import FORMAT, VERSION, Controller
from gaitlib.deploy.controller import load as load_controller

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


def _normalisation_ranges(study: Study) -> dict[str, list[float]]:
    norm = study.normalisation
    return {"phase": [0.0, 1.0], "incline": [norm["incline"]["low"], norm["incline"]["high"]],
            "speed": [norm["speed"]["low"], norm["speed"]["high"]]}


def _train_tasks(train_tasks) -> list[list[float]]:
    """The training tasks as [[speed m/s, incline deg], ...]; ValueError if empty or malformed."""
    if train_tasks is None or isinstance(train_tasks, (str, bytes)):
        raise ValueError(f"train_tasks={train_tasks!r}: expected the training tasks, a list of (speed, incline)")
    tasks = []
    for task in train_tasks:
        values = np.asarray(task, dtype=np.float64).ravel()
        if values.shape != (2,) or not np.isfinite(values).all():
            raise ValueError(f"train_tasks: {task!r} is not a finite (speed m/s, incline deg) pair")
        tasks.append([float(values[0]), float(values[1])])
    if not tasks:
        raise ValueError("train_tasks is empty: the trained range needs at least one training task")
    return tasks


def _trained_ranges(tasks: list[list[float]], normalisation: dict[str, list[float]]) -> dict[str, list[float]]:
    """Speed and incline min/max over the training tasks (phase: the whole cycle)."""
    speeds, inclines = np.array(tasks).T
    trained = {"phase": [0.0, 1.0], "incline": [float(inclines.min()), float(inclines.max())],
               "speed": [float(speeds.min()), float(speeds.max())]}
    for key, unit in (("speed", "m/s"), ("incline", "deg")):
        (lo, hi), (n_lo, n_hi) = trained[key], normalisation[key]
        if lo < n_lo or hi > n_hi:
            raise ValueError(f"train_tasks: {key} {lo:g} to {hi:g} {unit} reaches outside the normalisation range "
                             f"[{n_lo:g}, {n_hi:g}] {unit} (tasks are (speed m/s, incline deg) pairs)")
    return trained


def _content(spec: dict, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every entry of the controller file: the arrays, the spec as JSON and the tables derived from it."""
    def table(ranges):
        return np.array([ranges["phase"], ranges["incline"], ranges["speed"]], dtype=np.float64)

    return dict(arrays, spec=np.array(json.dumps(spec)), joints=np.array(spec["joints"]),
                trained_ranges=table(spec["trained_ranges"]),
                normalisation_ranges=table(spec["normalisation_ranges"]))


def _write_npz(path: Path | str, spec: dict, arrays: dict[str, np.ndarray]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, **_content(spec, arrays))
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as handle:
            handle.write(buffer.getvalue())
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _header(study: Study, name: str, kind: str) -> dict:
    return {"format": FORMAT, "version": VERSION, "kind": kind, "model": name,
            "joints": list(study.joints), "normalisation_ranges": _normalisation_ranges(study),
            "units": {"phase": "cycle fraction", "incline": "deg", "speed": "m/s", "angles": "deg"},
            "inputs": ["phase", "incline", "speed"],
            "normalisation": "(value - low) / (high - low) for incline and speed, with normalisation_ranges; "
                             "phase as is",
            "trained_ranges_note": "min and max of speed and incline over train_tasks: queries outside are "
                                   "refused unless clamped or explicitly extrapolated (up to normalisation_ranges)"}


def _add_trained(spec: dict, train_tasks) -> dict:
    tasks = _train_tasks(train_tasks)
    spec["train_tasks"] = tasks
    spec["trained_ranges"] = _trained_ranges(tasks, spec["normalisation_ranges"])
    return spec


PERSONAL_ARRAYS = ("personal_tasks", "personal_subjects", "personal_stride_sd")


def _add_personal(spec: dict, arrays: dict, personal: dict | None) -> None:
    """The training subjects' own curves a controller needs to personalize itself (docs/study.md 15)."""
    if personal is None:
        return
    missing = [k for k in PERSONAL_ARRAYS if k not in personal]
    if missing:
        raise ValueError(f"personal: missing {', '.join(missing)} (see data.preprocess.personal_reference)")
    arrays.update({k: np.asarray(personal[k]) for k in PERSONAL_ARRAYS})
    spec["personal"] = {"n_subjects": int(len(personal["personal_subjects"])),
                        "note": "personal_subjects (S, T, J, 150): the training subjects' own mean curves at "
                                "personal_tasks (speed m/s, incline deg); personal_stride_sd (J, 150): the "
                                "pooled stride-to-stride SD; used by Controller.personalized"}


def _add_personal_population(spec: dict, arrays: dict) -> None:
    """Add the model's own curves at the training subjects' tasks (``personal_population``) to a controller that
    can be personalized, so that ``Controller.personalized`` never evaluates the model there on the device. They
    come from the controller the file would hold (its spec through JSON, as a loaded file has it)."""
    if "personal_subjects" not in arrays:
        return
    content = _content(spec, arrays)
    written = Controller(json.loads(str(content.pop("spec"))), content)
    arrays["personal_population"] = written.population_at_personal_tasks()
    spec["personal"]["note"] += "; personal_population (T, J, 150): this model's own curves there (float64)"


def controller_content(model: keras.Model, study: Study, include_recurrent: bool = False, *, train_tasks,
                       phase_encoding: str = "linear", personal: dict | None = None) -> tuple[dict, dict]:
    """(spec, arrays): what ``export_controller`` writes for ``model``, in memory (its arguments)."""
    arrays = _Arrays()
    members = [_member_spec(m, arrays, include_recurrent, phase_encoding) for m in _members(model)]
    spec = _add_trained(_header(study, model.name, "keras"), train_tasks)
    spec.update(phase_encoding=phase_encoding, model_inputs=list(MODEL_INPUTS[phase_encoding]),
                architecture=members[0]["kind"] if len(members) == 1 else "ensemble",
                members=members, combine="mean", evaluation=ONE_STEP_NOTE,
                recurrent_kernels_included=bool(include_recurrent))
    _add_personal(spec, arrays.arrays, personal)
    _add_personal_population(spec, arrays.arrays)
    return spec, arrays.arrays


def controller_of(spec: dict, arrays: dict[str, np.ndarray], dtype=np.float32) -> Controller:
    """The controller a file of this spec and these arrays holds, without writing it (its spec through JSON,
    as a loaded file has it)."""
    content = _content(spec, arrays)
    return Controller(json.loads(str(content.pop("spec"))), content, dtype=dtype)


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


def write_controller(path: Path | str, spec: dict, arrays: dict[str, np.ndarray]) -> Path:
    """``controller_content``'s spec and arrays as one controller ``.npz``, written atomically."""
    return _write_npz(path, spec, arrays)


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
    path = _write_npz(path, spec, arrays)
    if verify:
        check_against_model(load_controller(path), model, phase_encoding, str(path))
    return path


def export_basis(basis_model, path: Path | str, study: Study, *, train_tasks, personal: dict | None = None) -> Path:
    """Write a fitted ``baselines.BasisModel`` as a controller ``.npz`` (same evaluator API).

    ``train_tasks``: the (speed m/s, incline deg) tasks it was fitted on (its trained range).
    """
    coef = getattr(basis_model, "coef", None)
    if coef is None:
        raise ValueError("basis model is not fitted (no coef)")
    spec = _header(study, getattr(basis_model, "name", "basis"), "basis")
    if hasattr(basis_model, "speed_range") and hasattr(basis_model, "incline_range"):
        spec["normalisation_ranges"].update(speed=[float(v) for v in basis_model.speed_range],
                                            incline=[float(v) for v in basis_model.incline_range])
    _add_trained(spec, train_tasks)
    if hasattr(basis_model, "joints"):
        spec["joints"] = list(basis_model.joints)
    spec["basis"] = {"fourier_order": int(basis_model.fourier_order), "speed_degree": int(basis_model.speed_degree),
                     "incline_degree": int(basis_model.incline_degree), "coef": "coef",
                     "design": "row-wise Kronecker product fourier(phase) x bernstein(speed) x bernstein(incline), "
                               "incline index fastest; fourier columns 1, cos(2 pi k phase), sin(2 pi k phase)"}
    arrays = {"coef": np.asarray(coef, dtype=np.float64)}
    _add_personal(spec, arrays, personal)
    _add_personal_population(spec, arrays)
    return _write_npz(path, spec, arrays)
