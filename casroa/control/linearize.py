"""Exact linearisation by CasADi Jacobians."""

from __future__ import annotations

import casadi as ca
import numpy as np

from casroa.errors import ModelError, NotLinearisable
from casroa.systems.base import ControlSystem

__all__ = ["linearize", "as_vector", "check_finite_jacobian"]


def as_vector(value, n: int, name: str) -> np.ndarray:
    """``value`` as a float vector of length ``n``, or an error naming ``name``."""
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (n,):
        raise ModelError(f"{name}: expected {n} values, got shape {np.shape(value)}")
    return arr


def linearize(system: ControlSystem, x0, u0=None) -> tuple[np.ndarray, np.ndarray]:
    """``A = df/dx``, ``B = df/du`` at ``(x0, u0)``, evaluated exactly.

    Returns arrays of shape ``(nx, nx)`` and ``(nx, nu)``.
    """
    x0 = as_vector(x0, system.nx, "x0")
    u0 = as_vector(np.zeros(system.nu) if u0 is None else u0, system.nu, "u0")
    jac = ca.Function("linearization", [system.x, system.u],
                      [ca.jacobian(system.rhs, system.x), ca.jacobian(system.rhs, system.u)],
                      ["x", "u"], ["A", "B"])
    A, B = jac(x0, u0)
    A = np.asarray(A, dtype=float).reshape(system.nx, system.nx)
    B = np.asarray(B, dtype=float).reshape(system.nx, system.nu)
    where = f"x = {x0.tolist()}, u = {u0.tolist()}"
    check_finite_jacobian(A, system.state_names, system.state_names, where, "df/dx")
    check_finite_jacobian(B, system.state_names, system.input_names, where, "df/du")
    return A, B


def check_finite_jacobian(J: np.ndarray, rows, cols, where: str, what: str = "the Jacobian") -> None:
    """Raise :class:`NotLinearisable` when ``J`` (rows named by the states ``rows``, columns by
    ``cols``) has a NaN or infinite entry: the linearisation, its poles and every proof built on
    it would be meaningless there."""
    bad = ~np.isfinite(J)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise NotLinearisable(f"{what} at {where} is not finite (d(d{rows[i]}/dt)/d{cols[j]} = {J[i, j]}), so "
                              "the model cannot be linearised there")
