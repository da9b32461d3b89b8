"""An SOS certificate proven in exact rational arithmetic (Peyrl and Parrilo 2008).

The floating-point rule of :mod:`casroa.sos.check` is a fast filter; this module makes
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
from fractions import Fraction

import numpy as np

from casroa.poly.polynomial import Polynomial
from casroa.sos.program import SosProgram

__all__ = ["ExactCheck", "dyadic_sqrt_above", "exact_check", "is_positive_definite_integer", "is_positive_semidefinite",
           "rounded_to_grid"]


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


def _fraction(v) -> Fraction:
    return Fraction(float(v))  # a float is a dyadic rational: this is exact


def dyadic_sqrt_above(v: Fraction) -> Fraction:
    """A dyadic rational ``t`` with ``t^2 >= v`` (within a factor 1 + 2^-30 of ``sqrt(v)``)."""
    import math

    k = max(0, 60 - (v.numerator.bit_length() - v.denominator.bit_length()) // 2)
    t = Fraction(math.isqrt(v.numerator * 4 ** k // v.denominator) + 1, 2 ** k)
    assert t * t >= v
    return t


def _monomial(x: list[Fraction], e) -> Fraction:
    out = Fraction(1)
    for v, k in zip(x, e):
        if k:
            out *= v ** k
    return out


def rounded_to_grid(v: float, bits: int) -> Fraction:
    """``v`` rounded to the nearest multiple of ``2^-bits``, as an exact rational."""
    return Fraction(round(float(v) * (1 << bits)), 1 << bits)


def is_positive_semidefinite(M: list[list[Fraction]], *, strict: bool = False) -> tuple[bool, Fraction | None]:
    """Exact symmetric Gaussian elimination (``L D L^T``): PSD iff no pivot is negative and a zero
    pivot has a zero column below it; ``strict``: every pivot positive (positive definite).
    Returns the verdict and the smallest pivot met."""
    A = [row[:] for row in M]
    n = len(A)
    smallest = None
    for k in range(n):
        piv = A[k][k]
        smallest = piv if smallest is None or piv < smallest else smallest
        if piv < 0 or (strict and piv == 0):
            return False, piv
        if piv == 0:
            if any(A[i][k] != 0 for i in range(k + 1, n)):
                return False, piv
            continue
        col = [A[i][k] for i in range(n)]
        for i in range(k + 1, n):
            if col[i] == 0:
                continue
            factor = col[i] / piv
            row_i, row_k = A[i], A[k]
            for j in range(k + 1, n):
                if row_k[j] != 0:
                    row_i[j] -= factor * row_k[j]
    return True, smallest


def is_positive_definite_integer(M: list[list[Fraction]]) -> tuple[bool, Fraction]:
    """Positive definiteness of a rational symmetric matrix by fraction-free (Bareiss) elimination
    on its integer multiple: ``M`` is positive definite iff every leading principal minor is
    positive, and Bareiss' k-th pivot *is* the k-th leading minor.  Python integers only (no gcd
    per operation, unlike :class:`Fraction`), lower triangle only.  Returns the verdict and the
    smallest pivot of the equivalent ``L D L^T`` of ``M`` (a ratio of minors)."""
    import math

    n = len(M)
    D = 1
    for row in M:
        for v in row:
            D = D * v.denominator // math.gcd(D, v.denominator)
    A = [[M[i][j].numerator * (D // M[i][j].denominator) for j in range(i + 1)] for i in range(n)]
    prev = 1
    smallest = None
    for k in range(n):
        minor = A[k][k]
        piv = Fraction(minor, prev * D)  # the L D L^T pivot of M: ratio of successive leading minors
        smallest = piv if smallest is None or piv < smallest else smallest
        if minor <= 0:
            return False, piv
        for i in range(k + 1, n):
            row_i = A[i]
            a_ik = row_i[k]
            for j in range(k + 1, i + 1):
                row_i[j] = (minor * row_i[j] - a_ik * A[j][k]) // prev  # A[k][j] = A[j][k]: symmetric
        prev = minor
    return True, smallest


def exact_check(f: list[Polynomial], S: np.ndarray, prog: SosProgram, rho: float, lam: np.ndarray,
                grams: list[np.ndarray], *, scale=None, bits: int = 40, equilibrium_residual: float = 0.0) -> ExactCheck:
    """Prove the certificate ``(rho, lam, grams)`` of ``prog`` exactly for the closed loop ``f`` in
    ``w = D^-1 (x - x*)`` (``D = diag(scale)``, the identity if None) and ``V = w^T (D S D) w``, with
    ``D S D`` formed exactly, so the certificate is for ``V = (x-x*)^T S (x-x*)`` itself.  ``f``'s
    coefficients are taken as exact (give :class:`Fraction` ones from ``to_polynomials(exact=True)``).
    A constant term of ``f`` (``f(x*) != 0``) is dropped and reported in ``not_covered``, as is a
    nonzero ``equilibrium_residual`` the caller measured before dropping it itself."""
    t0 = time.perf_counter()
    n = len(f)
    D = [Fraction(1)] * n if scale is None else [_fraction(v) for v in scale]
    fq = [Polynomial(n, {e: c if isinstance(c, Fraction) else _fraction(c) for e, c in p.terms.items()}) for p in f]
    # f(x*) != 0 exactly (the root-finder's x* is a float): the constant is dropped, and said to be.
    constant = max((abs(q.terms.get((0,) * n, 0)) for q in fq), default=0)
    fq = [Polynomial(n, {e: c for e, c in q.terms.items() if sum(e) > 0}) for q in fq]
    # V uses every entry of S, so its symmetric part is what V is (taken exactly).
    Sq = [[(_fraction(S[i, j]) + _fraction(S[j, i])) / 2 * D[i] * D[j] for j in range(n)] for i in range(n)]
    V = Polynomial(n, {})
    for i in range(n):
        for j in range(n):
            if Sq[i][j] != 0:
                e = [0] * n
                e[i] += 1
                e[j] += 1
                V = V + Polynomial(n, {tuple(e): Sq[i][j]})
    Vdot = V.along(fq)
    lam_poly = Polynomial(n, {e: _fraction(c) for e, c in zip(prog.lambda_basis, lam) if c != 0})
    r2 = Polynomial(n, {tuple(2 if k == i else 0 for k in range(n)): 1 for i in range(n)}) ** prog.d
    rho_q = _fraction(rho)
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
    t = Fraction(1)
    while t * t * Sq[0][0] * 4 >= rho_q:  # V(t e_1) = t^2 S_11 <= rho / 4
        t /= 2
    for sign in (1, -1):
        x0 = [sign * t] + [Fraction(0)] * (n - 1)
        value = sum(c * _monomial(x0, e) for e, c in Vdot.terms.items())
        if not value < 0:
            return result(False, f"Vdot = {float(value):.3g} >= 0 at {[float(v) for v in x0]} inside the set: V does "
                                 "not decrease there, so the identity (with a free lambda) certifies nothing")
    # The Gram matrices on the 2^-bits grid, assembled into one matrix over the whole basis: the
    # model's exact coefficients may break the symmetry the blocks rest on by a rounding error, and
    # the projection then needs the entries between blocks (zero before it).
    basis = [e for blk in prog.blocks for e in blk]
    N = len(basis)
    Q = [[Fraction(0)] * N for _ in range(N)]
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
    biggest = Fraction(0)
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
    t = Fraction(0) if off == 0 else dyadic_sqrt_above(off)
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
