"""The classical Runge-Kutta step, for CasADi expressions and numpy arrays alike."""

from __future__ import annotations

from typing import Callable

__all__ = ["rk4_step"]


def rk4_step(f: Callable, x, dt):
    """One classical RK4 step of ``xdot = f(x)``: plain arithmetic, so ``f`` may be a CasADi
    Function on SX (``dt`` a number or a symbol) or a numpy function on arrays."""
    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
