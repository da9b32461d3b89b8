"""A framework-free description of a trained multilayer perceptron.

The network is held as plain arrays (no torch objects), with its input and
output normalisation, so it can be saved without pickle, embedded in CasADi
and evaluated in numpy for checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from casroa.errors import ModelError

__all__ = ["ACTIVATIONS", "Layer", "MLP"]

ACTIVATIONS = ("tanh", "relu", "sigmoid", "softplus")


@dataclass(frozen=True, kw_only=True, eq=False)
class Layer:
    """``kind = "linear"`` (``weight`` of shape (out, in), ``bias`` (out,)) or an activation.

    ``softplus`` carries torch's ``beta`` and ``threshold``.
    """

    kind: str
    weight: np.ndarray | None = None
    bias: np.ndarray | None = None
    beta: float = 1.0
    threshold: float = 20.0


@dataclass(frozen=True, kw_only=True, eq=False)
class MLP:
    """``y = out_mean + out_std * net((x - in_mean) / in_std)``."""

    layers: tuple[Layer, ...]
    in_mean: np.ndarray
    in_std: np.ndarray
    out_mean: np.ndarray
    out_std: np.ndarray
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        width = None
        for i, layer in enumerate(self.layers):
            if layer.kind == "linear":
                W = np.asarray(layer.weight, dtype=float)
                b = np.asarray(layer.bias, dtype=float)
                if W.ndim != 2 or b.shape != (W.shape[0],):
                    raise ModelError(f"layer {i}: expected weight (out, in) and bias (out,), got {W.shape} and {b.shape}")
                if width is not None and W.shape[1] != width:
                    raise ModelError(f"layer {i}: expected {width} inputs, got weight of shape {W.shape}")
                if not (np.all(np.isfinite(W)) and np.all(np.isfinite(b))):
                    raise ModelError(f"layer {i}: weights or biases are not finite")
                width = W.shape[0]
            elif layer.kind not in ACTIVATIONS:
                raise ModelError(f"layer {i}: unsupported layer '{layer.kind}'; supported: linear, {', '.join(ACTIVATIONS)}")
        if not self.layers or self.layers[0].kind != "linear":
            raise ModelError("an MLP must start with a linear layer")
        n_in, n_out = self.n_inputs, self.n_outputs
        for name, v, n in (("in_mean", self.in_mean, n_in), ("in_std", self.in_std, n_in),
                           ("out_mean", self.out_mean, n_out), ("out_std", self.out_std, n_out)):
            a = np.asarray(v, dtype=float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ModelError(f"{name}: expected {n} finite values, got shape {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.in_std <= 0) or np.any(self.out_std <= 0):
            raise ModelError("normalisation standard deviations must be > 0")

    @property
    def n_inputs(self) -> int:
        return int(np.asarray(self.layers[0].weight).shape[1])

    @property
    def n_outputs(self) -> int:
        return int(np.asarray([l for l in self.layers if l.kind == "linear"][-1].weight).shape[0])

    def architecture(self) -> list:
        out = []
        for layer in self.layers:
            if layer.kind == "linear":
                out.append(["linear", *np.asarray(layer.weight).shape[::-1]])
            elif layer.kind == "softplus":
                out.append(["softplus", layer.beta, layer.threshold])
            else:
                out.append([layer.kind])
        return out

    def forward(self, X) -> np.ndarray:
        """numpy evaluation, rows are samples (float64)."""
        H = (np.atleast_2d(np.asarray(X, dtype=float)) - self.in_mean) / self.in_std
        for layer in self.layers:
            if layer.kind == "linear":
                H = H @ np.asarray(layer.weight).T + layer.bias
            elif layer.kind == "tanh":
                H = np.tanh(H)
            elif layer.kind == "relu":
                H = np.maximum(H, 0)
            elif layer.kind == "sigmoid":
                H = 1 / (1 + np.exp(-H))
            elif layer.kind == "softplus":
                z = layer.beta * H
                H = np.where(z > layer.threshold, H, np.log1p(np.exp(np.minimum(z, layer.threshold))) / layer.beta)
        return self.out_mean + self.out_std * H
