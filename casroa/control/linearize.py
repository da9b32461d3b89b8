"""Exact linearisation by CasADi Jacobians."""

from __future__ import annotations

import casadi as ca
import numpy as np

from casroa.errors import ModelError
from casroa.systems.base import ControlSystem

__all__ = ["linearize", "as_vector"]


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
    return np.asarray(A, dtype=float).reshape(system.nx, system.nx), np.asarray(B, dtype=float).reshape(system.nx, system.nu)
