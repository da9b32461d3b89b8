"""Additive disturbance terms (paper eq. 4-5, as fixed by SPEC.md)."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from casroa.errors import ModelError
from casroa.systems.base import AdditiveTerm, ControlSystem
from casroa.systems.trig import trig_pair

__all__ = ["PayloadDragDisturbance"]


@dataclass(frozen=True, kw_only=True)
class PayloadDragDisturbance(AdditiveTerm):
    """Payload mass and rotor/fuselage drag on a planar quadrotor.

    ``pi = -F dm/(m mT) - R(theta) (Dr bv + Df bv|bv|) / mT`` on the ``vx, vy``
    rows, with ``F = (u1+u2) [-sin, cos]`` the world-frame thrust and
    ``bv = R(theta)^T [vx, vy]`` the body-frame velocity.  ``m`` and ``trig``
    are read from the system it is added to, so model and disturbance share
    one trigonometry option (SPEC.md).
    """

    dm: float = 0.1
    Dr: tuple[float, float] = (0.2, 0.4)
    Df: float = 0.3
    name: str = "payload_drag"

    def __post_init__(self):
        object.__setattr__(self, "Dr", tuple(float(v) for v in self.Dr))
        if len(self.Dr) != 2:
            raise ModelError(f"payload_drag: Dr must have 2 entries, got {len(self.Dr)}")

    def parameters(self) -> dict[str, object]:
        return {"dm": self.dm, "Dr": list(self.Dr), "Df": self.Df}

    def expression(self, system: ControlSystem) -> ca.SX:
        needed = ("vx", "vy", "theta")
        for name in needed:
            system.state_index(name)
        if system.nu != 2 or "m" not in system.parameters:
            raise ModelError(f"payload_drag needs a planar quadrotor (2 thrust inputs and parameter m); got '{system.name}'")
        m = float(system.parameters["m"])
        mT = m + self.dm
        if not mT > 0:
            raise ModelError(f"payload_drag: m + dm must be > 0, got {mT}")
        sin, cos = trig_pair(str(system.parameters.get("trig", "exact")))
        x = system.x
        vx, vy, theta = (x[system.state_index(n)] for n in needed)
        s, c = sin(theta), cos(theta)
        thrust = system.u[0] + system.u[1]
        force = ca.vertcat(-thrust * s, thrust * c)
        rot = ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))
        bv = rot.T @ ca.vertcat(vx, vy)
        drag_body = ca.diag(ca.DM(self.Dr)) @ bv + self.Df * bv * ca.fabs(bv)
        acc = -force * self.dm / (m * mT) - rot @ drag_body / mT
        out = ca.SX.zeros(system.nx, 1)
        out[system.state_index("vx")] = acc[0]
        out[system.state_index("vy")] = acc[1]
        return out
