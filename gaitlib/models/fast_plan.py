"""The fast path's plan (``fastfit``): a gait model's forward pass written over packed, trainable-only parameters.

The gait models see one time step from a zero state, so a recurrent layer's recurrent kernel (and an LSTM's forget
gate) never moves: the plan leaves those weights out, writes each cell's maths out as Keras 3 does (LSTM gates
i, f, c, o; GRU z, r, h with ``reset_after``), and knows how to pack the weights that can move and write them back.
A model with any other layer than Dense, Reshape, LSTM, GRU and Bidirectional has no plan (NotImplementedError).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import keras
import numpy as np
import tensorflow as tf

from .architectures import UnsupportedModel, one_step_layers

ACTIVATIONS: dict[str, Callable] = {
    "relu": tf.nn.relu, "sigmoid": tf.sigmoid, "tanh": tf.tanh, "linear": lambda t: t,
}


def _activation_name(fn) -> str:
    name = getattr(fn, "__name__", str(fn))
    if name not in ACTIVATIONS:
        raise NotImplementedError(f"activation {name!r}")
    return name


@dataclass
class Param:
    """One packed trainable tensor: where it comes from in the model and how it goes back."""

    variable: keras.Variable
    extract: Callable[[np.ndarray], np.ndarray]
    insert: Callable[[np.ndarray, np.ndarray], np.ndarray]

    def initial(self) -> np.ndarray:
        return np.ascontiguousarray(self.extract(np.asarray(self.variable.numpy())))


def _whole() -> tuple[Callable, Callable]:
    return (lambda full: full), (lambda full, packed: packed)


def _columns(blocks: list[tuple[int, int]]) -> tuple[Callable, Callable]:
    """Keep only these [start, stop) ranges of the last axis."""
    def extract(full):
        return np.concatenate([full[..., a:b] for a, b in blocks], axis=-1)

    def insert(full, packed):
        out, at = full.copy(), 0
        for a, b in blocks:
            out[..., a:b] = packed[..., at:at + b - a]
            at += b - a
        return out
    return extract, insert


@dataclass
class Plan:
    params: list[Param] = field(default_factory=list)
    steps: list[Callable] = field(default_factory=list)  # each: (h, params list) -> h
    description: list[str] = field(default_factory=list)
    skipped_weights: int = 0  # weights whose gradient is exactly zero, left as they are
    forward_macs: int = 0     # multiply-accumulates per sample the plan computes

    def add(self, variable, packing=None) -> int:
        extract, insert = packing or _whole()
        self.params.append(Param(variable, extract, insert))
        return len(self.params) - 1

    def forward(self, x, params):
        h = x
        for step in self.steps:
            h = step(h, params)
        return h


def _dense_step(layer, plan: Plan, n_in: int) -> int:
    act = ACTIVATIONS[_activation_name(layer.activation)]
    k = plan.add(layer.kernel)
    b = plan.add(layer.bias) if layer.use_bias else None
    units = layer.units

    def step(h, p):
        z = tf.matmul(h, p[k])
        if b is not None:
            z = z + p[b]
        return act(z)
    plan.steps.append(step)
    plan.forward_macs += n_in * units
    plan.description.append(f"Dense({units}, {_activation_name(layer.activation)})")
    return units


def _check_rnn(layer) -> None:
    cell = layer.cell
    if getattr(cell, "dropout", 0) or getattr(cell, "recurrent_dropout", 0):
        raise NotImplementedError(f"{layer.name}: dropout")
    if getattr(cell, "use_bias", True) is False:
        raise NotImplementedError(f"{layer.name}: no bias")


def _lstm_cell(layer, plan: Plan, n_in: int) -> Callable:
    """h = o * act(i * act(x Kc + bc)), i/o = ract(x K + b); c0 = h0 = 0, forget gate unused."""
    _check_rnn(layer)
    cell, u = layer.cell, layer.cell.units
    act = ACTIVATIONS[_activation_name(cell.activation)]
    ract = ACTIVATIONS[_activation_name(cell.recurrent_activation)]
    ico = _columns([(0, u), (2 * u, 4 * u)])  # gates i, c, o (Keras order i, f, c, o)
    k = plan.add(cell.kernel, ico)
    b = plan.add(cell.bias, ico)
    plan.skipped_weights += int(np.prod(cell.recurrent_kernel.shape)) + (n_in + 1) * u
    plan.forward_macs += n_in * 3 * u

    def run(h, p):
        z = tf.matmul(h, p[k]) + p[b]
        i = ract(z[:, :u])
        c = i * act(z[:, u:2 * u])
        o = ract(z[:, 2 * u:])
        return o * act(c)
    plan.description.append(f"LSTM({u}, {_activation_name(cell.activation)})")
    return run


def _gru_cell(layer, plan: Plan, n_in: int) -> Callable:
    """Keras 3 GRU, one step from h0 = 0: h = (1 - z) * act(x_h + r * rb_h) (reset_after)."""
    _check_rnn(layer)
    cell, u = layer.cell, layer.cell.units
    act = ACTIVATIONS[_activation_name(cell.activation)]
    ract = ACTIVATIONS[_activation_name(cell.recurrent_activation)]
    k = plan.add(cell.kernel)
    plan.skipped_weights += int(np.prod(cell.recurrent_kernel.shape))
    plan.forward_macs += n_in * 3 * u
    if cell.reset_after:
        bias = plan.add(cell.bias)  # (2, 3u): input bias, recurrent bias

        def run(h, p):
            mx = tf.matmul(h, p[k]) + p[bias][0]
            rb = p[bias][1]
            z = ract(mx[:, :u] + rb[:u])
            r = ract(mx[:, u:2 * u] + rb[u:2 * u])
            hh = act(mx[:, 2 * u:] + r * rb[2 * u:])
            return (1 - z) * hh
    else:
        bias = plan.add(cell.bias)  # (3u,)

        def run(h, p):
            mx = tf.matmul(h, p[k]) + p[bias]
            z = ract(mx[:, :u])
            return (1 - z) * act(mx[:, 2 * u:])
    plan.description.append(f"GRU({u}, {_activation_name(cell.activation)}, reset_after={cell.reset_after})")
    return run


def _rnn_cell(layer, plan, n_in):
    if isinstance(layer, keras.layers.LSTM):
        return _lstm_cell(layer, plan, n_in)
    if isinstance(layer, keras.layers.GRU):
        return _gru_cell(layer, plan, n_in)
    raise NotImplementedError(f"{layer.name}: recurrent layer {type(layer).__name__}")


def build_plan(model: keras.Model) -> Plan:
    """The model's forward pass over trainable-only parameters; NotImplementedError if unknown."""
    try:
        stack = one_step_layers(model)
    except UnsupportedModel as err:
        raise NotImplementedError(str(err)) from err
    plan = Plan()
    width = int(model.inputs[0].shape[-1])
    for kind, group in stack:
        if kind == "dense":
            width = _dense_step(group[0], plan, width)
        elif len(group) == 1:
            plan.steps.append(_rnn_cell(group[0], plan, width))
            width = group[0].cell.units
        else:
            fwd = _rnn_cell(group[0], plan, width)
            bwd = _rnn_cell(group[1], plan, width)  # one step: same maths, own weights
            plan.steps.append(lambda h, p, fwd=fwd, bwd=bwd: tf.concat([fwd(h, p), bwd(h, p)], axis=-1))
            plan.description[-2:] = [f"Bidirectional({plan.description[-2]})"]
            width = group[0].cell.units + group[1].cell.units
    return plan


def training_flops_per_sample(plan: Plan) -> float:
    """Forward + backward FLOPs per sample of the fast path: ~3 x 2 x forward MACs."""
    return 6.0 * plan.forward_macs
