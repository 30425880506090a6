"""The seven gait models of docs/study.md section 4, in Keras 3."""

from __future__ import annotations

from pathlib import Path

import keras
from keras import layers

RECURRENT = {"lstm": layers.LSTM, "gru": layers.GRU, "bilstm": layers.LSTM, "bigru": layers.GRU}
SINGLE_MODELS = ("dnn", "lstm", "gru", "bilstm", "bigru")
ENSEMBLES = {"lstm_gru": ("lstm", "gru"), "bilstm_bigru": ("bilstm", "bigru")}
MODEL_NAMES = SINGLE_MODELS + tuple(ENSEMBLES)


def check_model_name(name: str) -> str:
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; valid models: {', '.join(MODEL_NAMES)}")
    return name


def build_model(name: str, hidden: tuple[int, ...] = (128, 512, 16), n_inputs: int = 3,
                n_outputs: int = 3, unroll: bool = False, kernel_initializer: str = "glorot_uniform") -> keras.Model:
    """One trainable model: (batch, 3) normalised inputs -> (batch, 3) angles in degrees.

    Recurrent models reshape the input to (batch, 1, 3), one time step, as the paper does.
    ``unroll`` only changes how Keras executes that single step, not the model's maths.
    ``kernel_initializer``: every layer's input kernel's (Keras' default, the paper's, is ``glorot_uniform``;
    a profile's ``kernel_initializer`` setting); recurrent kernels stay orthogonal and biases zero.
    """
    check_model_name(name)
    if name in ENSEMBLES:
        raise ValueError(f"{name!r} is an ensemble of {ENSEMBLES[name]}: build its members and "
                         "combine them with ensemble_model()")
    inputs = keras.Input(shape=(n_inputs,), name="phase_incline_speed")
    x = inputs
    if name == "dnn":
        for units in hidden:
            x = layers.Dense(units, activation="relu", kernel_initializer=kernel_initializer)(x)
    else:
        x = layers.Reshape((1, n_inputs))(x)
        for k, units in enumerate(hidden):
            last = k == len(hidden) - 1
            cell = RECURRENT[name](units, activation="relu", return_sequences=not last, unroll=unroll,
                                   kernel_initializer=kernel_initializer)
            x = layers.Bidirectional(cell)(x) if name.startswith("bi") else cell(x)
    outputs = layers.Dense(n_outputs, activation="linear", name="angles", kernel_initializer=kernel_initializer)(x)
    return keras.Model(inputs, outputs, name=name)


def ensemble_model(name: str, members: list[keras.Model]) -> keras.Model:
    """The average of trained members' predictions, as one saveable model (no new training)."""
    check_model_name(name)
    inputs = keras.Input(shape=members[0].input_shape[1:], name="phase_incline_speed")
    outputs = layers.Average(name="angles")([member(inputs) for member in members])
    return keras.Model(inputs, outputs, name=name)


def save_model(model: keras.Model, path: Path | str) -> Path:
    path = Path(path)
    model.save(path)
    return path


def load_model(path: Path | str) -> keras.Model:
    """Load a saved model without its training loss (custom losses are not needed to predict)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: saved model not found")
    return keras.models.load_model(path, compile=False)


class UnsupportedModel(ValueError):
    """A model outside what the one-step fast path and the controller export understand."""


def one_step_layers(model: keras.Model) -> list[tuple[str, list]]:
    """The model's computing layers as ("dense", [layer]) or ("recurrent", [forward(, backward)]).

    Recurrent layers must follow the reshape to one time step (1, n_inputs): that is what lets
    the fast path and the NumPy controller drop the zero initial state's terms.
    """
    if len(model.inputs) != 1 or len(model.outputs) != 1:
        raise UnsupportedModel(f"model {model.name}: several inputs or outputs")
    width = int(model.inputs[0].shape[-1])
    one_step, stack = False, []
    for layer in model.layers:
        if isinstance(layer, layers.InputLayer):
            continue
        if isinstance(layer, layers.Reshape):
            if tuple(layer.target_shape) != (1, width):
                raise UnsupportedModel(f"layer {layer.name}: reshape to {layer.target_shape}, "
                                       f"not to one time step (1, {width})")
            one_step = True
            continue
        if isinstance(layer, layers.Dense):
            stack.append(("dense", [layer]))
            width = int(layer.units)
            continue
        bidirectional = isinstance(layer, layers.Bidirectional)
        rnns = [layer.forward_layer, layer.backward_layer] if bidirectional else [layer]
        if not all(isinstance(r, (layers.LSTM, layers.GRU)) for r in rnns):
            raise UnsupportedModel(f"layer {layer.name}: {type(layer).__name__} is not supported "
                                   "(Dense, Reshape, LSTM, GRU, Bidirectional only)")
        if not one_step:
            raise UnsupportedModel(f"layer {layer.name}: recurrent layer without the one-step reshape")
        if bidirectional and layer.merge_mode != "concat":
            raise UnsupportedModel(f"layer {layer.name}: Bidirectional merge_mode {layer.merge_mode!r} "
                                   "(only 'concat')")
        if any(getattr(r, "stateful", False) or getattr(r, "return_state", False) for r in rnns):
            raise UnsupportedModel(f"layer {layer.name}: stateful or return_state recurrent layer")
        stack.append(("recurrent", rnns))
        width = sum(int(r.cell.units) for r in rnns)
    if not stack:
        raise UnsupportedModel(f"model {model.name}: no layers")
    return stack
