"""A learned disturbance: a trained network added to a model as one CasADi expression.

The network sees the paper's features: body-frame velocity, attitude and thrusts,
``(bvx, bvy, theta, u1, u2)`` for the planar quadrotor and
``(bvx, bvy, bvz, phi, theta, psi, u1, u2, u3, u4)`` for the 3-D one, and predicts
the disturbance acceleration on the velocity rows (``vx, vy``; ``vx, vy, vz``).
The features are built from the system's own symbols with its trigonometry
option, and the same function makes the training data, so training and use
cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import casadi as ca

from casroa.errors import ModelError
from casroa.nn.embed import mlp_expression
from casroa.nn.io import load_mlp
from casroa.nn.mlp import MLP
from casroa.systems.base import AdditiveTerm, ControlSystem
from casroa.systems.rotation import rotation_zyx
from casroa.systems.trig import trig_pair

__all__ = ["BODY_FEATURES", "FeatureMap", "LABEL_ROWS", "LearnedDisturbance", "body_velocity_features",
           "body_velocity_features_3d", "feature_map", "network_disturbance"]

BODY_FEATURES = ("bvx", "bvy", "theta", "u1", "u2")
LABEL_ROWS = ("vx", "vy")


def body_velocity_features(system: ControlSystem) -> ca.SX:
    """``(bvx, bvy, theta, u1, u2)`` of a planar quadrotor as an SX column in ``x, u``."""
    try:
        vx, vy, th = (system.x[system.state_index(n)] for n in ("vx", "vy", "theta"))
    except ModelError as exc:
        raise ModelError(f"body-velocity features need states vx, vy, theta: {exc}") from None
    if system.nu != 2:
        raise ModelError(f"body-velocity features need 2 thrust inputs, '{system.name}' has {system.nu}")
    sin, cos = trig_pair(str(system.parameters.get("trig", "exact")))
    s, c = sin(th), cos(th)
    # bv = R(theta)^T v
    return ca.vertcat(c * vx + s * vy, -s * vx + c * vy, th, system.u[0], system.u[1])


def body_velocity_features_3d(system: ControlSystem) -> ca.SX:
    """``(bvx, bvy, bvz, phi, theta, psi, u1, u2, u3, u4)`` of a 3-D quadrotor, ``bv = R^T v``."""
    names = ("vx", "vy", "vz", "phi", "theta", "psi")
    try:
        vx, vy, vz, phi, theta, psi = (system.x[system.state_index(n)] for n in names)
    except ModelError as exc:
        raise ModelError(f"3-D body-velocity features need states {list(names)}: {exc}") from None
    rot = rotation_zyx(phi, theta, psi, str(system.parameters.get("trig", "exact")))
    return ca.vertcat(rot.T @ ca.vertcat(vx, vy, vz), phi, theta, psi, system.u)


@dataclass(frozen=True, kw_only=True)
class FeatureMap:
    """What the network sees (``names``, built by ``build``) and the rows it predicts."""

    names: tuple[str, ...]
    label_rows: tuple[str, ...]
    build: Callable[[ControlSystem], ca.SX]


PLANAR = FeatureMap(names=BODY_FEATURES, label_rows=LABEL_ROWS, build=body_velocity_features)
SPATIAL = FeatureMap(names=("bvx", "bvy", "bvz", "phi", "theta", "psi", "u1", "u2", "u3", "u4"),
                     label_rows=("vx", "vy", "vz"), build=body_velocity_features_3d)


def feature_map(system: ControlSystem) -> FeatureMap:
    """The 3-D map for a model with a ``vz`` state and four thrusts, else the planar one."""
    return SPATIAL if "vz" in system.state_names and system.nu == 4 else PLANAR


@dataclass(frozen=True, kw_only=True, eq=False)
class LearnedDisturbance(AdditiveTerm):
    """``pi_hat(x, u) = mlp(features(x, u))`` on the model's velocity rows (:func:`feature_map`)."""

    mlp: MLP
    name: str = "learned"

    def expression(self, system: ControlSystem) -> ca.SX:
        fmap = feature_map(system)
        feats = fmap.build(system)
        if self.mlp.n_inputs != feats.shape[0] or self.mlp.n_outputs != len(fmap.label_rows):
            raise ModelError(f"network has {self.mlp.n_inputs} inputs and {self.mlp.n_outputs} outputs; "
                             f"'{system.name}' needs {feats.shape[0]} ({list(fmap.names)}) and "
                             f"{len(fmap.label_rows)} ({list(fmap.label_rows)})")
        # A network that names what it was trained on must have been trained on these (the same number
        # of other features, or these in another order, would be taken silently).
        names = (tuple(self.mlp.input_names), tuple(self.mlp.output_names))
        if (names[0] and names[0] != fmap.names) or (names[1] and names[1] != fmap.label_rows):
            raise ModelError(f"network was trained on inputs {list(names[0])} and outputs {list(names[1])}; "
                             f"'{system.name}' gives {list(fmap.names)} and {list(fmap.label_rows)}")
        out = ca.SX.zeros(system.nx, 1)
        pred = mlp_expression(self.mlp, feats)
        for k, row in enumerate(fmap.label_rows):
            out[system.state_index(row)] = pred[k]
        return out

    def parameters(self) -> dict[str, object]:
        return {"architecture": self.mlp.architecture()}


def network_disturbance(file: str) -> LearnedDisturbance:
    """A network saved by casroa (``file``: the stem, or its ``.json``, of a ``network.json`` /
    ``network.npz`` pair such as a run writes into ``results/<name>/``) as an additive term: a model
    with a learned part, simulated and proven like any other (the problem file's ``term = "network"``)."""
    return LearnedDisturbance(mlp=load_mlp(file), name="network")
