"""A user-defined model for the problem-file tests: x' = a x + u, y' = -y."""

import casadi as ca

from casroa.systems import ControlSystem


def build(a: float = 1.0) -> ControlSystem:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return ControlSystem(name="user_linear", state_names=("p", "q"), input_names=("u",), x=x, u=u,
                         rhs=ca.vertcat(a * x[0] + u[0] - x[0] ** 3, -x[1]), parameters={"a": a})


def not_a_system(a: float = 1.0):
    return 42
