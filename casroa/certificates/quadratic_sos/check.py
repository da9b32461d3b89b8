"""Checking an SOS certificate without trusting the solver.

Rule: with ``z`` the Gram basis, the exact polynomial ``p`` (built again from the
model's own coefficients, symmetries not assumed) equals ``z^T Q z + r``.  Each
coefficient of the residual ``r`` is placed on one Gram entry whose monomials
multiply to it, giving ``E`` with ``z^T E z = r``; then ``p = z^T (Q + E) z`` and
``Q + E`` is PSD whenever ``lambda_min(Q) > ||E||_F`` (>= ``||E||_2``).  A
margin for the eigenvalue computation's own rounding is added.  If a residual
monomial cannot be placed, or the margin does not cover ``E``, the certificate
is reported unverified.

The SOS identity alone is not enough: ``lambda`` is free, so ``p`` SOS only says
that ``Vdot`` has no zero in ``{0 < V < rho}``, hence one sign there.  That the
sign is *negative* is the local precondition checked first: the quadratic part
of ``Vdot``, ``x^T (S J + J^T S) x`` with ``J`` the linear part of ``f``, must be
negative definite (then ``Vdot < 0`` near ``x*``, and so on the whole connected
set).  Each outcome is a :class:`CheckStatus`.
"""

from __future__ import annotations

import enum
import itertools
from dataclasses import dataclass

import numpy as np

from casroa.certificates.quadratic_sos.program import SosProgram
from casroa.poly.polynomial import Polynomial

__all__ = ["CertificateCheck", "CheckStatus", "check_certificate", "certified_polynomial",
           "local_decrease_rate"]


class CheckStatus(str, enum.Enum):
    VERIFIED = "verified"
    NOT_LOCALLY_DECREASING = "not_locally_decreasing"  # the precondition fails: Vdot > 0 near x*
    UNREPRESENTABLE_RESIDUAL = "unrepresentable_residual"
    NOT_PSD = "not_psd"  # lambda_min(Q) does not cover the residual


@dataclass(frozen=True, kw_only=True)
class CertificateCheck:
    status: CheckStatus
    local_rate: float
    min_eigenvalue: float
    residual_max: float
    residual_bound: float
    unplaced_monomials: int
    reason: str

    @property
    def verified(self) -> bool:
        return self.status is CheckStatus.VERIFIED


def local_decrease_rate(f: list[Polynomial], S: np.ndarray) -> float:
    """``-lambda_max(S J + J^T S)``, ``J`` the linear part of ``f`` at 0: positive iff ``V`` decreases
    near the equilibrium, less a margin for the eigenvalue's rounding; ``-inf`` when ``f(0) != 0``
    (0 is then no equilibrium of the polynomials checked)."""
    n = len(f)
    if any(c != 0 for p in f for e, c in p.terms.items() if sum(e) == 0):
        # f(0) != 0: Vdot has a linear term 2 x^T S f(0), which dominates near 0 with either sign.
        return -np.inf
    J = np.zeros((n, n))
    for i, p in enumerate(f):
        for e, c in p.terms.items():
            if sum(e) == 1:
                J[i, e.index(1)] = c
    M = S @ J + J.T @ S
    return float(-np.linalg.eigvalsh(M).max() - 10 * n * np.finfo(float).eps * np.abs(M).sum())


def _vdot_at_test_points(f: list[Polynomial], S: np.ndarray, rho: float) -> float:
    """The larger ``Vdot`` at ``+-t e_1`` with ``V(t e_1) = rho / 4`` (floating point)."""
    n = len(f)
    V = Polynomial.quadratic_form(np.asarray(S, dtype=float))
    Vdot = V.along(f)
    t = np.sqrt(rho / (4 * S[0, 0])) if rho > 0 else 0.0
    X = np.zeros((2, n))
    X[:, 0] = [t, -t]
    return float(Vdot(X).max()) if t > 0 else np.nan


def certified_polynomial(f: list[Polynomial], S: np.ndarray, prog: SosProgram, rho: float, lam: np.ndarray):
    """``(V - rho) (x^T x)^d - lambda Vdot`` from the exact model data."""
    n = len(f)
    V = Polynomial.quadratic_form(np.asarray(S, dtype=float))
    Vdot = V.along(f)
    lam_poly = Polynomial(n, {e: float(c) for e, c in zip(prog.lambda_basis, lam) if c != 0})
    r2 = Polynomial.quadratic_form(np.eye(n)) ** prog.d
    return (V - Polynomial.constant(n, rho)) * r2 - lam_poly * Vdot


def check_certificate(f: list[Polynomial], S: np.ndarray, prog: SosProgram, rho: float, lam: np.ndarray,
                      grams: list[np.ndarray]) -> CertificateCheck:
    """Apply the rule in the module docstring: the local precondition, then the SOS identity."""
    rate = local_decrease_rate(f, np.asarray(S, dtype=float))
    S = np.asarray(S, dtype=float)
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
    common = dict(local_rate=rate, min_eigenvalue=min_eig, residual_max=res_max, residual_bound=bound,
                  unplaced_monomials=unplaced)
    sign_at_point = np.nan
    if rate == 0 or (0 > rate > -np.inf and -rate < 1e-9 * np.abs(S).max()):
        # A degenerate linearisation (S J + J^T S only semidefinite): Vdot's sign on the connected set
        # {0 < V < rho}, where the identity leaves it no zero, is its sign at one point of the set.
        sign_at_point = _vdot_at_test_points(f, S, rho)
        if sign_at_point < 0:
            rate = 0.0
    if not (rate > 0 or sign_at_point < 0):
        why = ("f(0) != 0, so 0 is no equilibrium of these polynomials" if rate == -np.inf else
               f"lambda_max(S J + J^T S) = {-rate:.3g} >= 0")
        return CertificateCheck(status=CheckStatus.NOT_LOCALLY_DECREASING, **common,
                                reason=f"V does not decrease near x*: {why}, so the SOS identity (with a free lambda) "
                                       "certifies nothing")
    if unplaced:
        return CertificateCheck(status=CheckStatus.UNREPRESENTABLE_RESIDUAL, **common,
                                reason=f"{unplaced} residual monomials cannot be represented by the Gram basis")
    ok = min_eig - rounding > bound
    reason = (f"lambda_min(Q) = {min_eig:.3g} > ||E||_F = {bound:.3g} (+ rounding {rounding:.1g})" if ok else
              f"lambda_min(Q) = {min_eig:.3g} does not exceed ||E||_F = {bound:.3g} + rounding {rounding:.1g}")
    return CertificateCheck(status=CheckStatus.VERIFIED if ok else CheckStatus.NOT_PSD, **common,
                            reason=reason)
