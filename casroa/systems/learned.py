"""A learned disturbance: a trained network added to a model as one CasADi expression.

The network sees the paper's features ``(bvx, bvy, theta, u1, u2)`` (body-frame
velocity, attitude, thrusts) and predicts the disturbance acceleration on the
``vx, vy`` rows.  The features are built from the system's own symbols with
its trigonometry option, and the same function makes the training data, so
training and use cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from casroa.errors import ModelError
from casroa.nn.embed import mlp_expression
from casroa.nn.mlp import MLP
from casroa.systems.base import AdditiveTerm, ControlSystem
from casroa.systems.trig import trig_pair

__all__ = ["BODY_FEATURES", "LABEL_ROWS", "LearnedDisturbance", "body_velocity_features"]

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


@dataclass(frozen=True, kw_only=True, eq=False)
class LearnedDisturbance(AdditiveTerm):
    """``pi_hat(x, u) = mlp(features(x, u))`` on the rows ``rows``."""

    mlp: MLP
    rows: tuple[str, ...] = LABEL_ROWS
    name: str = "learned"

    def expression(self, system: ControlSystem) -> ca.SX:
        feats = body_velocity_features(system)
        if self.mlp.n_inputs != feats.shape[0] or self.mlp.n_outputs != len(self.rows):
            raise ModelError(f"network has {self.mlp.n_inputs} inputs and {self.mlp.n_outputs} outputs; "
                             f"expected {feats.shape[0]} and {len(self.rows)}")
        out = ca.SX.zeros(system.nx, 1)
        pred = mlp_expression(self.mlp, feats)
        for k, row in enumerate(self.rows):
            out[system.state_index(row)] = pred[k]
        return out

    def parameters(self) -> dict[str, object]:
        return {"architecture": self.mlp.architecture()}
