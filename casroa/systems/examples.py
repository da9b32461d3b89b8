"""Small autonomous systems with known regions of attraction (for tests and demos)."""

from __future__ import annotations

import casadi as ca

from casroa.systems.base import ControlSystem

__all__ = ["van_der_pol_reversed", "cubic_strip"]


def van_der_pol_reversed(*, mu: float = 1.0) -> ControlSystem:
    """``x1' = -x2, x2' = x1 + mu (x1^2 - 1) x2``: the time-reversed Van der Pol.

    The origin is stable and its ROA is the inside of the Van der Pol limit cycle.
    """
    x = ca.SX.sym("x", 2)
    rhs = ca.vertcat(-x[1], x[0] + mu * (x[0] ** 2 - 1) * x[1])
    return ControlSystem(name="van_der_pol_reversed", state_names=("x1", "x2"), input_names=(),
                         x=x, u=ca.SX(0, 1), rhs=rhs, parameters={"mu": mu})


def cubic_strip() -> ControlSystem:
    """``x' = -x + x^3, y' = -y``: the ROA of the origin is exactly the strip ``|x| < 1``."""
    x = ca.SX.sym("x", 2)
    rhs = ca.vertcat(-x[0] + x[0] ** 3, -x[1])
    return ControlSystem(name="cubic_strip", state_names=("x", "y"), input_names=(),
                         x=x, u=ca.SX(0, 1), rhs=rhs, parameters={})
