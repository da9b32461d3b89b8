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


def broken(a: float = 1.0) -> ControlSystem:
    raise RuntimeError("the factory itself fails")


def wrong_shape(a: float = 1.0) -> ControlSystem:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return ControlSystem(name="user_wrong", state_names=("p", "q"), input_names=("u",), x=x, u=u,
                         rhs=ca.vertcat(a * x[0] + u[0], -x[1], 0), parameters={"a": a})


def stray_symbol(a: float = 1.0) -> ControlSystem:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    k = ca.SX.sym("k")
    return ControlSystem(name="user_stray", state_names=("p", "q"), input_names=("u",), x=x, u=u,
                         rhs=ca.vertcat(k * x[0] + u[0], -x[1]), parameters={"a": a})


def with_erfinv(a: float = 1.0) -> ControlSystem:
    """Stable, but with an operation the C emitter does not translate."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return ControlSystem(name="user_erfinv", state_names=("p", "q"), input_names=("u",), x=x, u=u,
                         rhs=ca.vertcat(-x[0] + 0.1 * ca.erfinv(0.5 * ca.tanh(x[1])) + u[0], -x[1]),
                         parameters={"a": a})
