"""Checking an SOS certificate without trusting the solver.

Rule: with ``z`` the Gram basis, the exact polynomial ``p`` (built again from the
model's own coefficients, symmetries not assumed) equals ``z^T Q z + r``.  Each
coefficient of the residual ``r`` is placed on one Gram entry whose monomials
multiply to it, giving ``E`` with ``z^T E z = r``; then ``p = z^T (Q + E) z`` and
``Q + E`` is PSD whenever ``lambda_min(Q) > ||E||_F`` (>= ``||E||_2``).  A
margin for the eigenvalue computation's own rounding is added.  If a residual
monomial cannot be placed, or the margin does not cover ``E``, the certificate
is reported unverified.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from casroa.poly.polynomial import Polynomial
from casroa.sos.program import SosProgram

__all__ = ["CertificateCheck", "check_certificate", "certified_polynomial"]


@dataclass(frozen=True, kw_only=True)
class CertificateCheck:
    verified: bool
    min_eigenvalue: float
    residual_max: float
    residual_bound: float
    unplaced_monomials: int
    reason: str


def certified_polynomial(f: list[Polynomial], S: np.ndarray, prog: SosProgram, rho: float, lam: np.ndarray):
    """``(V - rho) (x^T x)^d - lambda Vdot`` from the exact model data."""
    n = len(f)
    V = Polynomial.quadratic_form(np.asarray(S, dtype=float))
    Vdot = Polynomial(n, {})
    for i in range(n):
        Vdot = Vdot + V.derivative(i) * f[i]
    lam_poly = Polynomial(n, {e: float(c) for e, c in zip(prog.lambda_basis, lam) if c != 0})
    r2 = Polynomial.quadratic_form(np.eye(n)) ** prog.d
    return (V - Polynomial.constant(n, rho)) * r2 - lam_poly * Vdot


def check_certificate(f: list[Polynomial], S: np.ndarray, prog: SosProgram, rho: float, lam: np.ndarray,
                      grams: list[np.ndarray]) -> CertificateCheck:
    """Apply the rule in the module docstring."""
    p = certified_polynomial(f, S, prog, rho, lam)
    gram_terms: dict = {}
    min_eig = np.inf
    rounding = 0.0
    for blk, G in zip(prog.blocks, grams):
        G = 0.5 * (G + G.T)
        ev = np.linalg.eigvalsh(G)
        min_eig = min(min_eig, float(ev[0]))
        rounding = max(rounding, 10 * G.shape[0] * np.finfo(float).eps * float(np.abs(ev).max()))
        for (i, a), (j, b) in itertools.product(enumerate(blk), repeat=2):
            e = tuple(x + y for x, y in zip(a, b))
            gram_terms[e] = gram_terms.get(e, 0.0) + G[i, j]
    residual = dict(p.terms)
    for e, c in gram_terms.items():
        residual[e] = residual.get(e, 0.0) - c
    basis = [e for blk in prog.blocks for e in blk]
    pairs: dict = {}
    for a, b in itertools.combinations_with_replacement(basis, 2):
        e = tuple(x + y for x, y in zip(a, b))
        if e not in pairs or a == b:
            pairs[e] = (a, b)
    E: dict = {}
    unplaced = 0
    for e, r in residual.items():
        if r == 0:
            continue
        if e not in pairs:
            unplaced += 1
            continue
        a, b = pairs[e]
        if a == b:
            E[(a, a)] = E.get((a, a), 0.0) + r
        else:
            E[(a, b)] = E.get((a, b), 0.0) + r / 2
            E[(b, a)] = E.get((b, a), 0.0) + r / 2
    bound = float(np.sqrt(sum(v * v for v in E.values())))
    res_max = float(max((abs(v) for v in residual.values()), default=0.0))
    if unplaced:
        return CertificateCheck(verified=False, min_eigenvalue=min_eig, residual_max=res_max, residual_bound=bound,
                                unplaced_monomials=unplaced,
                                reason=f"{unplaced} residual monomials cannot be represented by the Gram basis")
    ok = min_eig - rounding > bound
    reason = (f"lambda_min(Q) = {min_eig:.3g} > ||E||_F = {bound:.3g} (+ rounding {rounding:.1g})" if ok else
              f"lambda_min(Q) = {min_eig:.3g} does not exceed ||E||_F = {bound:.3g} + rounding {rounding:.1g}")
    return CertificateCheck(verified=bool(ok), min_eigenvalue=min_eig, residual_max=res_max, residual_bound=bound,
                            unplaced_monomials=0, reason=reason)
