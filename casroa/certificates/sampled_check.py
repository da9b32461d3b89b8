"""The sampled cross-check of a quadratic certificate (not a proof: a proof it contradicts is a bug)."""

from __future__ import annotations

import numpy as np

__all__ = ["sample_check"]


def sample_check(closed_loop, x_star, S, rho: float, n: int, seed: int) -> int:
    """How many of ``n`` uniform points of ``{V <= rho}`` have ``Vdot >= 0`` (nonlinear model): an
    independent sampled cross-check of a certificate, not a proof."""
    if not rho > 0 or n <= 0:
        return 0
    rng = np.random.default_rng(seed)
    nx = len(x_star)
    d = rng.normal(size=(n, nx))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(size=(n, 1)) ** (1 / nx)
    L = np.linalg.cholesky(S)
    Z = np.linalg.solve(L.T, (np.sqrt(rho) * r * d).T).T
    F = np.asarray(closed_loop.function().map(n)((x_star + Z).T)).T
    vdot = 2 * np.einsum("ni,ij,nj->n", Z, S, F)
    return int(np.sum(vdot >= 0))
