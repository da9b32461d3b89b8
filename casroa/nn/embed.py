"""A trained MLP as a CasADi expression (not a callback), so CasADi differentiates it."""

from __future__ import annotations

import casadi as ca
import numpy as np

from casroa.errors import ModelError
from casroa.nn.mlp import MLP

__all__ = ["mlp_expression"]


def mlp_expression(mlp: MLP, inputs):
    """``mlp(inputs)`` as an SX/MX column of shape ``(n_outputs, 1)``."""
    if inputs.shape != (mlp.n_inputs, 1):
        raise ModelError(f"network inputs: expected shape ({mlp.n_inputs}, 1), got {inputs.shape}")
    h = (inputs - ca.DM(mlp.in_mean)) / ca.DM(mlp.in_std)
    for layer in mlp.layers:
        if layer.kind == "linear":
            h = ca.mtimes(ca.DM(np.asarray(layer.weight)), h) + ca.DM(np.asarray(layer.bias))
        elif layer.kind == "tanh":
            h = ca.tanh(h)
        elif layer.kind == "relu":
            h = ca.fmax(h, 0)
        elif layer.kind == "sigmoid":
            h = 1 / (1 + ca.exp(-h))
        elif layer.kind == "softplus":
            z = layer.beta * h
            h = ca.if_else(z > layer.threshold, h, ca.log1p(ca.exp(ca.fmin(z, layer.threshold))) / layer.beta)
    return ca.DM(mlp.out_mean) + ca.DM(mlp.out_std) * h
