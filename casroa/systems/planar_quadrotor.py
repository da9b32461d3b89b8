"""The planar quadrotor of the paper (eq. 1-3), SPEC.md's parameters."""

from __future__ import annotations

import casadi as ca

from casroa.errors import ModelError
from casroa.systems.base import ControlSystem
from casroa.systems.trig import trig_pair

__all__ = ["planar_quadrotor"]

STATES = ("x", "vx", "y", "vy", "theta", "omega")
INPUTS = ("u1", "u2")


def planar_quadrotor(*, m: float = 0.486, r: float = 0.25, I: float = 0.00383, g: float = 9.81,
                     trig: str = "taylor3") -> ControlSystem:
    """Planar quadrotor, state ``[x, vx, y, vy, theta, omega]``, input rotor thrusts.

    ``xdot = [vx, -(u1+u2)/m sin(theta), vy, (u1+u2)/m cos(theta) - g, omega, r (u1-u2)/I]``.
    """
    for key, value in (("m", m), ("r", r), ("I", I)):
        if not value > 0:
            raise ModelError(f"planar_quadrotor: {key} must be > 0, got {value!r}")
    sin, cos = trig_pair(trig)
    x = ca.SX.sym("x", len(STATES))
    u = ca.SX.sym("u", len(INPUTS))
    theta = x[4]
    thrust = u[0] + u[1]
    rhs = ca.vertcat(
        x[1],
        -thrust / m * sin(theta),
        x[3],
        thrust / m * cos(theta) - g,
        x[5],
        r * (u[0] - u[1]) / I,
    )
    return ControlSystem(
        name="planar_quadrotor",
        state_names=STATES,
        input_names=INPUTS,
        x=x,
        u=u,
        rhs=rhs,
        parameters={"m": m, "r": r, "I": I, "g": g, "trig": trig},
        state_units=("m", "m/s", "m", "m/s", "rad", "rad/s"),
    )
