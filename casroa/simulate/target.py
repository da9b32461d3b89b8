"""The neighbourhood of x* in which a trajectory is known to have converged.

SPEC.md: a sublevel set ``{(x-x*)^T P (x-x*) <= c}`` of the local quadratic
Lyapunov function of the linearisation at ``x*``.  ``P`` solves
``J^T P + P J = -I``.  ``c`` is the largest level (found by bisection) on
whose sampled surface the *nonlinear* ``Vdot`` is negative, divided by a
safety factor (default 10): not a certificate, but a conservatively small set
deep inside the region where the quadratic model is accurate.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from casroa.control.controllers import ClosedLoop
from casroa.control.equilibrium import Equilibrium
from casroa.errors import ModelError

__all__ = ["TargetSet", "local_target"]


@dataclass(frozen=True, kw_only=True, eq=False)
class TargetSet:
    """``{x : (x - centre)^T P (x - centre) <= level}``."""

    centre: np.ndarray
    P: np.ndarray
    level: float
    how: str = ""

    def contains(self, X) -> np.ndarray:
        D = np.atleast_2d(X) - self.centre
        return np.einsum("ni,ij,nj->n", D, self.P, D) <= self.level

    def expression(self, x: ca.SX) -> ca.SX:
        d = x - ca.DM(self.centre)
        return ca.bilin(ca.DM(self.P), d, d)

    def describe(self) -> dict:
        return {"centre": self.centre.tolist(), "P": self.P.tolist(), "level": self.level, "how": self.how}


def _unit_directions(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    D = rng.standard_normal((count, n))
    D = np.vstack([D, np.eye(n), -np.eye(n)])
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def local_target(closed_loop: ClosedLoop, equilibrium: Equilibrium, *, safety_factor: float = 10.0,
                 n_directions: int = 4000, seed: int = 0) -> TargetSet:
    """Build the converged-neighbourhood of ``equilibrium`` (see module docstring)."""
    if not equilibrium.stable:
        raise ModelError(f"the equilibrium {equilibrium.x_star.tolist()} is not locally stable "
                         f"(poles {equilibrium.poles.tolist()}): it has no region of attraction")
    n = closed_loop.nx
    J = equilibrium.jacobian
    P = scipy.linalg.solve_continuous_lyapunov(J.T, -np.eye(n))
    P = 0.5 * (P + P.T)
    # Points on the surface V = level are x* + sqrt(level) * L^-T d for unit d (P = L L^T).
    L = np.linalg.cholesky(P)
    dirs = _unit_directions(n, n_directions, np.random.default_rng(seed))
    shape = np.linalg.solve(L.T, dirs.T).T
    f = closed_loop.function().map(shape.shape[0])
    xs = equilibrium.x_star

    def decreasing(level: float) -> bool:
        X = xs + np.sqrt(level) * shape
        F = np.asarray(f(X.T)).T
        vdot = 2 * np.einsum("ni,ij,nj->n", X - xs, P, F)
        return bool(np.all(vdot < 0))

    # Bracket the largest sampled-decreasing level by decades, then bisect geometrically.
    lo = 1.0
    if decreasing(lo):
        while decreasing(lo * 10) and lo < 1e12:
            lo *= 10
    else:
        while not decreasing(lo):
            lo /= 10
            if lo < 1e-16:
                raise ModelError("no neighbourhood of x* with decreasing V was found; "
                                 "the linearisation may be degenerate")
    hi = lo * 10
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if decreasing(mid) else (lo, mid)
        if hi / lo < 1.01:
            break
    return TargetSet(centre=xs.copy(), P=P, level=lo / safety_factor,
                     how=f"sampled Vdot<0 on {shape.shape[0]} surface points up to level {lo:.4g}, "
                         f"divided by safety factor {safety_factor:g}")
