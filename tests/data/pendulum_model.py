"""An inverted pendulum for the problem-file tests: theta'' = g sin(theta) - b theta' + u (unit m, l)."""

import casadi as ca

from casroa.systems import ControlSystem


def build(g: float = 9.81, b: float = 0.1) -> ControlSystem:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return ControlSystem(name="pendulum", state_names=("theta", "omega"), input_names=("tau",), x=x, u=u,
                         rhs=ca.vertcat(x[1], g * ca.sin(x[0]) - b * x[1] + u[0]), parameters={"g": g, "b": b})
