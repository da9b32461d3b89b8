"""Sign symmetries of a polynomial vector field and quadratic form, detected exactly.

A sign vector ``s`` is a symmetry when ``f(s*x) = s*f(x)`` and ``V(s*x) = V(x)``;
on monomials that means ``s^a = s_i`` for every monomial ``x^a`` of ``f_i`` and
``s_i s_j = 1`` wherever ``P_ij != 0``.  Checked on the coefficients, so nothing
about the model is assumed.  Coefficients below ``tol`` relative to their row
(e.g. the 1e-17 asymmetry the Riccati solver leaves in K) do not break a
symmetry; :func:`symmetrize` removes them, and the certificate check runs on
the exact, unsymmetrized polynomials, so they are accounted for there.
"""

from __future__ import annotations

import itertools

import numpy as np

from casroa.poly.polynomial import Polynomial

__all__ = ["sign_symmetries", "character", "symmetrize"]


def _parity(s: np.ndarray, e) -> int:
    return int(np.prod(np.where(np.asarray(e) % 2 == 1, s, 1)))


def _small(c: float, scale: float, tol: float) -> bool:
    return abs(c) <= tol * scale


def sign_symmetries(f: list[Polynomial], P: np.ndarray, *, tol: float = 1e-12, max_vars: int = 16) -> list[np.ndarray]:
    """Independent generators of the group of sign symmetries (empty: none besides identity)."""
    n = len(f)
    if n > max_vars:
        return []
    pscale = np.abs(P).max()
    fscale = [max((abs(c) for c in fi.terms.values()), default=0.0) for fi in f]
    group = []
    for signs in itertools.product((1, -1), repeat=n):
        s = np.array(signs)
        if np.all(s == 1):
            continue
        if any(s[i] * s[j] != 1 and not _small(P[i, j], pscale, tol) for i in range(n) for j in range(n)):
            continue
        if all(_parity(s, e) == s[i] or _small(c, fscale[i], tol) for i, fi in enumerate(f) for e, c in fi.terms.items()):
            group.append(s)
    # Keep generators: each one not a product of those already kept.
    gens: list[np.ndarray] = []
    span = {tuple(np.ones(n, int))}
    for s in group:
        if tuple(s) in span:
            continue
        gens.append(s)
        span |= {tuple(np.array(g) * s) for g in span}
    return gens


def symmetrize(f: list[Polynomial], P: np.ndarray, generators: list[np.ndarray]) -> tuple[list[Polynomial], np.ndarray, float]:
    """Drop the terms that break the symmetries; returns ``(f, P, largest relative term dropped)``."""
    dropped = 0.0
    out = []
    for i, fi in enumerate(f):
        scale = max((abs(c) for c in fi.terms.values()), default=1.0)
        keep = {}
        for e, c in fi.terms.items():
            if all(_parity(s, e) == s[i] for s in generators):
                keep[e] = c
            else:
                dropped = max(dropped, abs(c) / scale)
        out.append(Polynomial(fi.nvars, keep))
    P = np.array(P, dtype=float)
    pscale = np.abs(P).max()
    for s in generators:
        mask = np.outer(s, s) != 1
        if mask.any():
            dropped = max(dropped, float(np.abs(P[mask]).max() / pscale))
        P[mask] = 0.0
    return out, P, dropped


def character(e, generators: list[np.ndarray]) -> tuple[int, ...]:
    """How the monomial ``x^e`` transforms under each generator (+1 or -1)."""
    return tuple(_parity(s, e) for s in generators)
