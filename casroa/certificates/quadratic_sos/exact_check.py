"""An SOS certificate proven in exact rational arithmetic (Peyrl and Parrilo 2008).

The floating-point rule of :mod:`casroa.certificates.quadratic_sos.check` is a fast filter; this module makes
``verified`` mean proven:

1. every number of the certificate becomes a rational: the model's coefficients, ``S``,
   ``rho`` and the multiplier ``lambda`` exactly as the floats they are, the Gram matrices
   rounded to a grid of ``2^-bits``;
2. ``p = (V - rho)(x^T x)^d - lambda Vdot`` is computed exactly;
3. the Gram matrices are projected exactly onto ``z^T Q z = p``: for each monomial, its
   residual is spread evenly over the Gram entries that multiply to it (the orthogonal
   projection onto that affine set, since each entry belongs to one monomial);
4. each projected block is shown positive semidefinite by an exact ``L D L^T``;
5. the sign: the identity leaves ``Vdot`` no zero on the connected set ``{0 < V < rho}``, so
   ``Vdot`` is negative there if it is negative at one point of it, evaluated exactly (this also
   covers closed loops whose linearisation is degenerate, like Drake's star example).

Then ``p`` is exactly a sum of squares and ``{V < rho}`` lies in the ROA of the polynomial
closed loop checked.  What is *not* covered is said in ``not_covered``: a model whose
computed equilibrium leaves a residual ``f(x*) != 0`` was checked with that constant
dropped, so its certificate is exact for ``f - f(x*)``, not for ``f``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from casroa.certificates.quadratic_sos.program import SosProgram
from casroa.exact import is_rational, rational
from casroa.poly.polynomial import Polynomial
from casroa.sdp.rational import (
    dyadic_sqrt_above,
    exact,
    is_positive_definite_integer,
    is_positive_semidefinite,
    monomial_value,
    rounded_to_grid,
)

__all__ = ["ExactCheck", "exact_check"]


@dataclass(frozen=True, kw_only=True)
class ExactCheck:
    """``proven``: the SOS identity, the PSD of every Gram block and the local precondition hold
    exactly; ``reason`` says which failed otherwise."""

    proven: bool
    reason: str
    bits: int
    min_pivot: float
    max_correction: float
    not_covered: str
    time_s: float


def exact_check(f: list[Polynomial], S: np.ndarray, prog: SosProgram, rho: float, lam: np.ndarray,
                grams: list[np.ndarray], *, scale=None, bits: int = 40, equilibrium_residual: float = 0.0) -> ExactCheck:
    """Prove the certificate ``(rho, lam, grams)`` of ``prog`` exactly for the closed loop ``f`` in
    ``w = D^-1 (x - x*)`` (``D = diag(scale)``, the identity if None) and ``V = w^T (D S D) w``, with
    ``D S D`` formed exactly, so the certificate is for ``V = (x-x*)^T S (x-x*)`` itself.  ``f``'s
    coefficients are taken as exact (give :class:`~casroa.exact.Rational` ones from ``to_polynomials(exact=True)``).
    A constant term of ``f`` (``f(x*) != 0``) is dropped and reported in ``not_covered``, as is a
    nonzero ``equilibrium_residual`` the caller measured before dropping it itself."""
    t0 = time.perf_counter()
    n = len(f)
    D = [rational(1)] * n if scale is None else [exact(v) for v in scale]
    fq = [Polynomial(n, {e: c if is_rational(c) else exact(c) for e, c in p.terms.items()}) for p in f]
    # f(x*) != 0 exactly (the root-finder's x* is a float): the constant is dropped, and said to be.
    constant = max((abs(q.terms.get((0,) * n, 0)) for q in fq), default=0)
    fq = [Polynomial(n, {e: c for e, c in q.terms.items() if sum(e) > 0}) for q in fq]
    # V uses every entry of S, so its symmetric part is what V is (taken exactly).
    Sq = [[(exact(S[i, j]) + exact(S[j, i])) / 2 * D[i] * D[j] for j in range(n)] for i in range(n)]
    V = Polynomial.quadratic_form(Sq)
    Vdot = V.along(fq)
    lam_poly = Polynomial(n, {e: exact(c) for e, c in zip(prog.lambda_basis, lam) if c != 0})
    r2 = Polynomial(n, {tuple(2 if k == i else 0 for k in range(n)): 1 for i in range(n)}) ** prog.d
    rho_q = exact(rho)
    p = (V - Polynomial(n, {(0,) * n: rho_q})) * r2 - lam_poly * Vdot
    residual = max(float(constant), float(equilibrium_residual))
    not_covered = ("" if constant == 0 and equilibrium_residual == 0 else  # exactly zero, not zero as a float
                   f"the equilibrium residual f(x*) (largest entry {residual:.2g}) was dropped from the "
                   "model: the certificate is exact for f - f(x*)")

    def result(proven, reason, min_pivot=float("nan"), corr=float("nan")):
        return ExactCheck(proven=proven, reason=reason, bits=bits, min_pivot=min_pivot, max_correction=corr,
                          not_covered=not_covered, time_s=time.perf_counter() - t0)

    # Which sign: the identity leaves Vdot no zero on {0 < V < rho}, which is connected for n >= 2
    # (two intervals for n = 1), so Vdot has one sign there: the sign at the points +-t e_1, evaluated
    # exactly.  (This also covers a degenerate linearisation, where S J + J^T S is only semidefinite.)
    if not rho_q > 0:
        return result(False, f"rho = {float(rho_q):.3g} is not positive: no set to certify")
    if not is_positive_semidefinite(Sq, strict=True)[0]:  # {V < rho}: a bounded ellipsoid, connected minus 0
        return result(False, "S is not positive definite (exact L D L^T): {V < rho} is no bounded neighbourhood")
    t = rational(1)
    while t * t * Sq[0][0] * 4 >= rho_q:  # V(t e_1) = t^2 S_11 <= rho / 4
        t /= 2
    for sign in (1, -1):
        x0 = [sign * t] + [rational(0)] * (n - 1)
        value = sum(c * monomial_value(x0, e) for e, c in Vdot.terms.items())
        if not value < 0:
            return result(False, f"Vdot = {float(value):.3g} >= 0 at {[float(v) for v in x0]} inside the set: V does "
                                 "not decrease there, so the identity (with a free lambda) certifies nothing")
    # The Gram matrices on the 2^-bits grid, assembled into one matrix over the whole basis: the
    # model's exact coefficients may break the symmetry the blocks rest on by a rounding error, and
    # the projection then needs the entries between blocks (zero before it).
    basis = [e for blk in prog.blocks for e in blk]
    N = len(basis)
    Q = [[rational(0)] * N for _ in range(N)]
    start = 0
    for blk, G in zip(prog.blocks, grams):
        G = 0.5 * (np.asarray(G, dtype=float) + np.asarray(G, dtype=float).T)
        for i in range(len(blk)):
            for j in range(len(blk)):
                Q[start + i][start + j] = rounded_to_grid(G[i, j], bits)
        start += len(blk)
    where: dict = {}
    for i, a in enumerate(basis):
        for j, b in enumerate(basis):
            where.setdefault(tuple(x + y for x, y in zip(a, b)), []).append((i, j))
    residual = dict(p.terms)
    for e, entries in where.items():
        residual[e] = residual.get(e, 0) - sum(Q[i][j] for i, j in entries)
    unplaced = [e for e, r in residual.items() if r != 0 and e not in where]
    if unplaced:
        return result(False, f"{len(unplaced)} monomials of p cannot be represented by the Gram basis")
    biggest = rational(0)
    for e, r in residual.items():
        if r == 0:
            continue
        entries = where[e]
        share = r / len(entries)  # ordered entries: (i, j) and (j, i) both get it, so Q stays symmetric
        biggest = max(biggest, abs(share))
        for i, j in entries:
            Q[i][j] += share
    # Q = B + C, B the symmetry blocks, C the (tiny) entries between them: Q is positive definite if
    # every block of B - t I is, for a rational t >= ||C||_F >= ||C||_2.  The blocks are much cheaper
    # to eliminate than the whole matrix.
    ranges, start = [], 0
    for blk in prog.blocks:
        ranges.append(range(start, start + len(blk)))
        start += len(blk)
    block_of = [k for k, r in enumerate(ranges) for _ in r]
    off = sum(Q[i][j] ** 2 for i in range(N) for j in range(N) if block_of[i] != block_of[j])
    t = rational(0) if off == 0 else dyadic_sqrt_above(off)
    smallest = None
    for k, r in enumerate(ranges):
        B = [[Q[i][j] - (t if i == j else 0) for j in r] for i in r]
        ok, piv = is_positive_definite_integer(B)
        smallest = piv if smallest is None or piv < smallest else smallest
        if not ok:
            return result(False, f"Gram block {k} ({len(r)} x {len(r)}) less ||between-block entries||_F = "
                                 f"{float(t):.2g} is not positive definite after the exact projection (a pivot of "
                                 f"its exact L D L^T is {float(piv):.3g})", float(piv), float(biggest))
    return result(True, f"exact: p = z^T Q z with Q positive definite by exact L D L^T of its symmetry blocks "
                        f"(between-block entries bounded by {float(t):.2g}; smallest pivot "
                        f"{float(smallest):.3g}; projection moved entries by at most {float(biggest):.2g}), and "
                        "Vdot < 0 at a point of the set", float(smallest), float(biggest))
