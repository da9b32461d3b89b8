"""Runge-Kutta steps as CasADi expressions."""

from __future__ import annotations

import casadi as ca

__all__ = ["rk4_step"]


def rk4_step(f: ca.Function, x, dt: float):
    """One classical RK4 step of ``xdot = f(x)``."""
    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
