"""A user model in the project's own style: postponed annotations and a frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from casroa.systems import ControlSystem


@dataclass(frozen=True, kw_only=True)
class Gains:
    a: float = 0.5


def build(a: float = 0.5) -> ControlSystem:
    g = Gains(a=a)
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return ControlSystem(name="styled", state_names=("p", "q"), input_names=("u",), x=x, u=u,
                         rhs=ca.vertcat(g.a * x[0] + u[0] - x[0] ** 3, -x[1]), parameters={"a": a})
