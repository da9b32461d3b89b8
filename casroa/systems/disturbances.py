"""Additive disturbance terms (paper eq. 4-5, as fixed by SPEC.md)."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from casroa.errors import ModelError
from casroa.systems.base import AdditiveTerm, ControlSystem
from casroa.systems.rotation import rotation_zyx
from casroa.systems.trig import trig_pair

__all__ = ["PayloadDragDisturbance", "PayloadDragDisturbance3D", "payload_drag_acceleration"]


def payload_drag_acceleration(force, rot, v, *, m: float, dm: float, Dr, Df, term: str = "payload_drag") -> ca.SX:
    """``-F dm/(m mT) - R (Dr bv + Df bv|bv|) / mT`` with ``bv = R^T v``: the world-frame acceleration
    the payload (the thrust ``F`` now moves ``mT = m + dm``) and the body-frame drag add.  ``dm`` may
    be negative (a design model heavier than the plant); drag may not (it would feed energy in)."""
    mT = m + dm
    if not mT > 0:
        raise ModelError(f"{term}: m + dm must be > 0, got {mT}")
    for name, values in (("Dr", Dr), ("Df", Df)):
        values = list(values) if isinstance(values, (list, tuple)) else [values]
        if not all(float(c) >= 0 for c in values):
            raise ModelError(f"{term}: the drag coefficients {name} must be >= 0 (drag opposes the motion), "
                             f"got {values}")
    bv = rot.T @ v
    drag_body = ca.diag(ca.DM(Dr)) @ bv + ca.DM(Df) * bv * ca.fabs(bv)
    return -force * dm / (m * mT) - rot @ drag_body / mT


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
        sin, cos = trig_pair(str(system.parameters.get("trig", "exact")))
        x = system.x
        vx, vy, theta = (x[system.state_index(n)] for n in needed)
        s, c = sin(theta), cos(theta)
        thrust = system.u[0] + system.u[1]
        force = ca.vertcat(-thrust * s, thrust * c)
        rot = ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))
        acc = payload_drag_acceleration(force, rot, ca.vertcat(vx, vy), m=m, dm=self.dm, Dr=self.Dr, Df=self.Df)
        out = ca.SX.zeros(system.nx, 1)
        out[system.state_index("vx")] = acc[0]
        out[system.state_index("vy")] = acc[1]
        return out


@dataclass(frozen=True, kw_only=True)
class PayloadDragDisturbance3D(AdditiveTerm):
    """The planar term in 3-D, on the ``vx, vy, vz`` rows of a :func:`~casroa.systems.quadrotor3d.quadrotor3d`.

    ``F = R [0, 0, u1+u2+u3+u4]``, ``bv = R^T [vx, vy, vz]`` with ``R`` the model's ZYX rotation
    (same trigonometry option).  ``Dr`` are the rotor-drag coefficients along the body x, y, z
    axes: the planar model's ``(0.2, 0.4)`` are its body x (in the rotor plane) and z (the thrust
    axis), so the airframe's symmetry gives ``(0.2, 0.2, 0.4)``; ``Df`` is one coefficient or
    three.  The payload hangs at the centre of mass: it changes the mass, not the inertia.
    """

    dm: float = 0.1
    Dr: tuple[float, float, float] = (0.2, 0.2, 0.4)
    Df: float | tuple[float, float, float] = 0.3
    name: str = "payload_drag_3d"

    def __post_init__(self):
        object.__setattr__(self, "Dr", tuple(float(v) for v in self.Dr))
        if len(self.Dr) != 3:
            raise ModelError(f"payload_drag_3d: Dr must have 3 entries (body x, y, z), got {len(self.Dr)}")
        df = (self.Df,) * 3 if isinstance(self.Df, (int, float)) else tuple(float(v) for v in self.Df)
        if len(df) != 3:
            raise ModelError(f"payload_drag_3d: Df must be a number or 3 entries (body x, y, z), got {len(df)}")
        object.__setattr__(self, "Df", df)

    def parameters(self) -> dict[str, object]:
        return {"dm": self.dm, "Dr": list(self.Dr), "Df": list(self.Df)}

    def expression(self, system: ControlSystem) -> ca.SX:
        needed = ("vx", "vy", "vz", "phi", "theta", "psi")
        if system.nu != 4 or "m" not in system.parameters or any(n not in system.state_names for n in needed):
            raise ModelError(f"payload_drag_3d needs a 3-D quadrotor (states {list(needed)}, 4 thrust inputs and "
                             f"parameter m); got '{system.name}'")
        vx, vy, vz, phi, theta, psi = (system.x[system.state_index(n)] for n in needed)
        rot = rotation_zyx(phi, theta, psi, str(system.parameters.get("trig", "exact")))
        force = rot[:, 2] * ca.sum1(system.u)
        acc = payload_drag_acceleration(force, rot, ca.vertcat(vx, vy, vz), m=float(system.parameters["m"]),
                                        dm=self.dm, Dr=self.Dr, Df=self.Df, term=self.name)
        out = ca.SX.zeros(system.nx, 1)
        for k, row in enumerate(("vx", "vy", "vz")):
            out[system.state_index(row)] = acc[k]
        return out
