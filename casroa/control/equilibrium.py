"""Equilibria and trim inputs by Newton's method (CasADi ``rootfinder``)."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.control.controllers import ClosedLoop
from casroa.control.linearize import as_vector, check_finite_jacobian
from casroa.errors import NotLinearisable, SolverError
from casroa.systems.base import ControlSystem

__all__ = ["Equilibrium", "find_equilibrium", "trim_input"]


@dataclass(frozen=True, kw_only=True, eq=False)
class Equilibrium:
    """A closed-loop equilibrium ``x*`` and its offset from the target ``x_des``."""

    x_star: np.ndarray
    x_des: np.ndarray
    residual: float
    jacobian: np.ndarray
    poles: np.ndarray

    @property
    def offset(self) -> np.ndarray:
        return self.x_star - self.x_des

    @property
    def stable(self) -> bool:
        """Locally exponentially stable: every pole of the linearisation in the open left half plane."""
        return bool(self.poles.real.max() < 0)

    @property
    def non_hyperbolic(self) -> bool:
        """No pole in the right half plane and some on the imaginary axis (to rounding): the
        linearisation decides nothing, and only a Lyapunov proof of the loop itself can say whether
        the equilibrium is stable (Drake's star: the linearisation is zero)."""
        top = float(self.poles.real.max()) if self.poles.size else 0.0
        scale = max(1.0, float(np.abs(self.poles).max())) if self.poles.size else 1.0
        return not self.stable and top <= 1e-9 * scale


def _newton(name: str, unknown: ca.SX, residual: ca.SX, guess: np.ndarray, tol: float) -> np.ndarray:
    g = ca.Function(name, [unknown], [residual])
    solver = ca.rootfinder(f"{name}_newton", "newton", g, {"abstol": tol, "max_iter": 100, "error_on_fail": False})
    sol = np.asarray(solver(guess), dtype=float).ravel()
    res = float(np.max(np.abs(np.asarray(g(sol)).ravel()))) if sol.size else 0.0
    if not np.all(np.isfinite(sol)) or not res <= 1e3 * tol:  # a NaN residual is no root
        raise SolverError(f"{name}: Newton's method did not converge from {guess.tolist()} (residual {res:.3g}); "
                          "try another initial guess")
    return sol


def find_equilibrium(closed_loop: ClosedLoop, x_des, *, guess=None, tol: float = 1e-12) -> Equilibrium:
    """The closed-loop equilibrium nearest ``x_des`` (Newton from ``guess``, default ``x_des``)."""
    nx = closed_loop.nx
    x_des = as_vector(x_des, nx, "x_des")
    guess = x_des if guess is None else as_vector(guess, nx, "guess")
    # Checked where Newton starts: from a NaN it would only say it did not converge (and CasADi
    # would print a warning of its own).
    f0 = np.asarray(closed_loop.function()(guess), dtype=float).ravel()
    if not np.isfinite(f0).all():
        i = int(np.argmin(np.isfinite(f0)))
        raise NotLinearisable(f"the closed loop's right-hand side is not finite at x = {guess.tolist()}, where the "
                              f"search for x* starts (d{closed_loop.state_names[i]}/dt = {f0[i]}), so the model "
                              "cannot be linearised there")
    jac = ca.Function("closed_loop_jacobian", [closed_loop.x], [ca.jacobian(closed_loop.rhs, closed_loop.x)])
    names = closed_loop.state_names
    at_root = float(np.max(np.abs(f0), initial=0.0)) <= 1e3 * tol
    where = f"x* = {guess.tolist()}" if at_root else f"x = {guess.tolist()}, where the search for x* starts,"
    check_finite_jacobian(np.asarray(jac(guess), dtype=float).reshape(nx, nx), names, names, where,
                          "the closed loop's Jacobian")
    x_star = _newton("closed_loop_equilibrium", closed_loop.x, closed_loop.rhs, guess, tol)
    J = np.asarray(jac(x_star), dtype=float).reshape(nx, nx)
    check_finite_jacobian(J, names, names, f"x* = {x_star.tolist()}", "the closed loop's Jacobian")
    res = float(np.max(np.abs(np.asarray(closed_loop.function()(x_star)).ravel())))
    poles = np.linalg.eigvals(J)
    return Equilibrium(x_star=x_star, x_des=x_des, residual=res, jacobian=J, poles=poles[np.argsort(-poles.real)])


def trim_input(system: ControlSystem, x_des, rows, *, guess=None, tol: float = 1e-12) -> np.ndarray:
    """The input ``u`` that zeroes the rows ``rows`` (state names) of ``f(x_des, u)``.

    For a hovering quadrotor the vertical and angular rows (``vy``, ``omega``)
    fix the two thrusts: ``m g / 2`` each for the nominal model.
    """
    x_des = as_vector(x_des, system.nx, "x_des")
    idx = [system.state_index(r) for r in rows]
    if len(idx) != system.nu:
        raise SolverError(f"trim_input: need {system.nu} rows to fix {system.nu} inputs, got {list(rows)}")
    guess = np.zeros(system.nu) if guess is None else as_vector(guess, system.nu, "guess")
    residual = ca.substitute(system.rhs, system.x, ca.DM(x_des))[idx]
    return _newton("trim", system.u, residual, guess, tol)
