"""Between torch ``nn.Sequential`` networks and :class:`~casroa.nn.mlp.MLP` (torch imported lazily)."""

from __future__ import annotations

import numpy as np

from casroa.errors import ModelError
from casroa.nn.mlp import MLP, Layer

__all__ = ["mlp_from_torch", "mlp_to_torch"]


def mlp_from_torch(net, *, in_mean=None, in_std=None, out_mean=None, out_std=None, input_names=(), output_names=(),
                   meta=None) -> MLP:
    """Read a torch ``nn.Sequential`` of Linear/Tanh/ReLU/Sigmoid/Softplus layers."""
    import torch.nn as nn

    if not isinstance(net, nn.Sequential):
        raise ModelError(f"expected a torch nn.Sequential, got {type(net).__name__}")
    layers = []
    for i, mod in enumerate(net):
        if isinstance(mod, nn.Linear):
            b = mod.bias.detach().double().numpy() if mod.bias is not None else np.zeros(mod.out_features)
            layers.append(Layer(kind="linear", weight=mod.weight.detach().double().numpy().copy(), bias=b.copy()))
        elif isinstance(mod, nn.Tanh):
            layers.append(Layer(kind="tanh"))
        elif isinstance(mod, nn.ReLU):
            layers.append(Layer(kind="relu"))
        elif isinstance(mod, nn.Sigmoid):
            layers.append(Layer(kind="sigmoid"))
        elif isinstance(mod, nn.Softplus):
            layers.append(Layer(kind="softplus", beta=float(mod.beta), threshold=float(mod.threshold)))
        else:
            raise ModelError(f"layer {i} ({type(mod).__name__}) is not supported; "
                             "use Linear, Tanh, ReLU, Sigmoid or Softplus")
    n_in = layers[0].weight.shape[1] if layers and layers[0].kind == "linear" else 0
    n_out = [l for l in layers if l.kind == "linear"][-1].weight.shape[0] if layers else 0
    return MLP(layers=tuple(layers),
               in_mean=np.zeros(n_in) if in_mean is None else in_mean,
               in_std=np.ones(n_in) if in_std is None else in_std,
               out_mean=np.zeros(n_out) if out_mean is None else out_mean,
               out_std=np.ones(n_out) if out_std is None else out_std,
               input_names=tuple(input_names), output_names=tuple(output_names), meta=dict(meta or {}))


def mlp_to_torch(mlp: MLP):
    """The un-normalised core network as a float64 torch ``nn.Sequential``."""
    import torch
    import torch.nn as nn

    mods = []
    for layer in mlp.layers:
        if layer.kind == "linear":
            W = np.asarray(layer.weight)
            lin = nn.Linear(W.shape[1], W.shape[0]).double()
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(W))
                lin.bias.copy_(torch.from_numpy(np.asarray(layer.bias)))
            mods.append(lin)
        else:
            mods.append({"tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid}[layer.kind]()
                        if layer.kind != "softplus" else nn.Softplus(beta=layer.beta, threshold=layer.threshold))
    return nn.Sequential(*mods).double()
