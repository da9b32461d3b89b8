"""Control laws as CasADi expressions, and closing the loop."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.control.linearize import as_vector
from casroa.errors import ModelError
from casroa.systems.base import ControlSystem

__all__ = ["ClosedLoop", "Controller", "LinearStateFeedback", "NoInput", "close_loop"]


class Controller(abc.ABC):
    """A static state feedback ``u = k(x)``."""

    @abc.abstractmethod
    def law(self, x: ca.SX) -> ca.SX:
        """The input as an expression of the state symbol ``x``."""

    def describe(self) -> dict:
        return {"kind": type(self).__name__}


@dataclass(frozen=True, kw_only=True, eq=False)
class LinearStateFeedback(Controller):
    """``u = u_eq - K (x - x_des)`` (optionally saturated to ``[u_min, u_max]``)."""

    K: np.ndarray
    u_eq: np.ndarray
    x_des: np.ndarray
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None

    def __post_init__(self):
        K = np.atleast_2d(np.asarray(self.K, dtype=float))
        nu, nx = K.shape
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "u_eq", as_vector(self.u_eq, nu, "u_eq"))
        object.__setattr__(self, "x_des", as_vector(self.x_des, nx, "x_des"))
        for name in ("u_min", "u_max"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, as_vector(getattr(self, name), nu, name))

    def law(self, x: ca.SX) -> ca.SX:
        u = ca.DM(self.u_eq) - ca.mtimes(ca.DM(self.K), x - ca.DM(self.x_des))
        if self.u_min is not None:
            u = ca.fmax(u, ca.DM(self.u_min))
        if self.u_max is not None:
            u = ca.fmin(u, ca.DM(self.u_max))
        return u

    def describe(self) -> dict:
        out = {"kind": "linear_state_feedback", "K": self.K.tolist(), "u_eq": self.u_eq.tolist(),
               "x_des": self.x_des.tolist()}
        if self.u_min is not None or self.u_max is not None:
            out["saturation"] = [None if v is None else v.tolist() for v in (self.u_min, self.u_max)]
        return out


class NoInput(Controller):
    """For autonomous systems (``nu = 0``)."""

    def law(self, x: ca.SX) -> ca.SX:
        return ca.SX(0, 1)

    def describe(self) -> dict:
        return {"kind": "none"}


@dataclass(frozen=True, kw_only=True, eq=False)
class ClosedLoop:
    """``xdot = f(x, k(x))`` as one expression in ``x``."""

    system: ControlSystem
    controller: Controller
    x: ca.SX
    rhs: ca.SX
    input_expr: ca.SX

    @property
    def nx(self) -> int:
        return self.system.nx

    @property
    def state_names(self) -> tuple[str, ...]:
        return self.system.state_names

    def function(self) -> ca.Function:
        return ca.Function("f_cl", [self.x], [self.rhs], ["x"], ["xdot"])

    def input_function(self) -> ca.Function:
        return ca.Function("k", [self.x], [self.input_expr], ["x"], ["u"])


def close_loop(system: ControlSystem, controller: Controller) -> ClosedLoop:
    """Substitute ``u = k(x)`` into ``f(x, u)``, common subexpressions merged (``ca.cse``: a model
    and its disturbance each build the rotation, and the 3-D quadrotor's loop then evaluates 15
    sines and cosines where 6 are distinct; merged, its compiled kernel runs faster, the values
    unchanged)."""
    u = controller.law(system.x)
    if system.nu == 0:
        rhs = system.rhs
    else:
        if u.shape != (system.nu, 1):
            raise ModelError(f"controller gives {u.shape[0]} inputs, system '{system.name}' has {system.nu}")
        rhs = ca.substitute(system.rhs, system.u, u)
    rhs = ca.cse(rhs)
    return ClosedLoop(system=system, controller=controller, x=system.x, rhs=rhs, input_expr=u)
