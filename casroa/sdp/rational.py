"""Exact rational arithmetic for proofs: floats as the rationals they are, dyadic grids and square
roots, exact positive (semi)definiteness, exact inverses.  Every function is exact: no float enters
a verdict."""

from __future__ import annotations

import math

from casroa.exact import Rational, rational

__all__ = ["dyadic_sqrt_above", "exact", "inverse", "is_positive_definite_integer", "is_positive_semidefinite",
           "monomial_value", "rounded_to_grid"]


def exact(v) -> Rational:
    """The float ``v`` as the rational it is (a float is a dyadic rational: this is exact)."""
    return rational(float(v))


def dyadic_sqrt_above(v: Rational) -> Rational:
    """A dyadic rational ``t`` with ``t^2 >= v`` (within a factor 1 + 2^-30 of ``sqrt(v)``)."""
    k = max(0, 60 - (v.numerator.bit_length() - v.denominator.bit_length()) // 2)
    t = rational(math.isqrt(v.numerator * 4 ** k // v.denominator) + 1, 2 ** k)
    assert t * t >= v
    return t


def monomial_value(x: list[Rational], e) -> Rational:
    """``prod_i x_i ** e_i``, exactly."""
    out = rational(1)
    for v, k in zip(x, e):
        if k:
            out *= v ** k
    return out


def rounded_to_grid(v: float, bits: int) -> Rational:
    """``v`` rounded to the nearest multiple of ``2^-bits``, as an exact rational."""
    return rational(round(float(v) * (1 << bits)), 1 << bits)


def is_positive_semidefinite(M: list[list[Rational]], *, strict: bool = False) -> tuple[bool, Rational | None]:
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


def is_positive_definite_integer(M: list[list[Rational]]) -> tuple[bool, Rational]:
    """Positive definiteness of a rational symmetric matrix by fraction-free (Bareiss) elimination
    on its integer multiple: ``M`` is positive definite iff every leading principal minor is
    positive, and Bareiss' k-th pivot *is* the k-th leading minor.  Python integers only (no gcd
    per operation, unlike rational entries), lower triangle only.  Returns the verdict and the
    smallest pivot of the equivalent ``L D L^T`` of ``M`` (a ratio of minors)."""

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
        piv = rational(minor, prev * D)  # the L D L^T pivot of M: ratio of successive leading minors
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


def inverse(A: list[list[Rational]]) -> list[list[Rational]]:
    """The inverse of a nonsingular rational matrix, by exact Gauss-Jordan elimination."""
    n = len(A)
    M = [row[:] + [rational(int(i == j)) for j in range(n)] for i, row in enumerate(A)]
    for k in range(n):
        p = next(i for i in range(k, n) if M[i][k] != 0)
        M[k], M[p] = M[p], M[k]
        piv = M[k][k]
        M[k] = [v / piv for v in M[k]]
        for i in range(n):
            if i != k and M[i][k] != 0:
                f = M[i][k]
                M[i] = [a - f * b for a, b in zip(M[i], M[k])]
    return [row[n:] for row in M]
