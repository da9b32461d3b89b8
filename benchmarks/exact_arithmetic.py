"""Exact arithmetic in the proofs: gmpy2 (what casroa uses) against python-flint, in one run.

Issue 23 asks whether python-flint's exact rationals could replace ``fractions.Fraction`` and the
hand-written Bareiss elimination of the exact SOS checks where they are faster.  Measured here, on
this machine, in this run:

- a scalar ``a * b + a`` on the rationals the checks meet (double floats taken exactly: dyadic
  rationals with 53-bit numerators):
  ``fractions.Fraction``, ``gmpy2.mpq`` (casroa's :mod:`casroa.exact`), ``flint.fmpq``;
- positive definiteness of a Gram matrix rounded to the 2^-40 grid of the checks
  (:func:`casroa.sdp.rational.is_positive_definite_integer`, Bareiss on the lower triangle in
  Python integers) against flint's fraction-free LU (``fmpz_mat.fflu``, the same elimination in C,
  whose ``U`` diagonal holds the leading minors) and against the characteristic polynomial with
  Descartes' rule (``fmpz_mat.charpoly``: a symmetric matrix is positive definite iff the
  coefficients of ``det(t I - M)`` alternate strictly in sign), each verdict compared, on a
  positive definite matrix and on an indefinite one (one negative eigenvalue) of each size.

Ratios are against casroa's own choice, measured in the same run.  Writes
results/exact_arithmetic.md.  Not a test.

    python benchmarks/exact_arithmetic.py
"""

from __future__ import annotations

import fractions
import time
import timeit
from pathlib import Path

import numpy as np

from casroa.atomic import write_text_atomic
from casroa.exact import rational
from casroa.sdp.rational import is_positive_definite_integer, rounded_to_grid

ROOT = Path(__file__).resolve().parent.parent
SIZES = (10, 28, 45, 84, 120)  # Gram bases: 28 is 6 states to degree 2, 45 two states to degree 8, 84 six to degree 3


def scalar_rows() -> list[str]:
    import flint
    import gmpy2

    a, b = 0.1234567891234, -3.21987654321
    fa, fb = fractions.Fraction(a), fractions.Fraction(b)
    kinds = {"fractions.Fraction": (fa, fb), "gmpy2.mpq (casroa)": (gmpy2.mpq(a), gmpy2.mpq(b)),
             "flint.fmpq": (flint.fmpq(*fa.as_integer_ratio()), flint.fmpq(*fb.as_integer_ratio()))}
    times = {}
    for name, (x, y) in kinds.items():
        n = 100_000
        times[name] = min(timeit.repeat(lambda: x * y + x, number=n, repeat=3)) / n
    base = times["gmpy2.mpq (casroa)"]
    return [f"| {name} | {t * 1e6:.3f} | {t / base:.2f} |" for name, t in times.items()]


def _integer_matrix(M):
    den = max(int(v.denominator) for row in M for v in row)  # every denominator is a power of two
    return [[int(v.numerator) * (den // int(v.denominator)) for v in row] for row in M]


def _fflu_positive_definite(A) -> bool:
    n = A.nrows()
    P, _, _, U = A.fflu()
    identity = all(int(P[i, j]) == int(i == j) for i in range(n) for j in range(n))
    return identity and all(int(U[k, k]) > 0 for k in range(n))  # no pivoting: U's diagonal is the minors


def _charpoly_positive_definite(A) -> bool:
    c = [int(v) for v in A.charpoly().coeffs()]  # constant term first, leading 1 last
    n = len(c) - 1
    return all(v != 0 and (v > 0) == ((n - k) % 2 == 0) for k, v in enumerate(c))


def matrix_rows() -> list[str]:
    import flint

    rng = np.random.default_rng(0)
    rows = []
    for n in SIZES:
        B = rng.standard_normal((n, n))
        G = B @ B.T / n + 0.05 * np.eye(n)
        w, U = np.linalg.eigh(G)
        w[n // 2] = -0.05  # one negative eigenvalue: every verdict must say no
        H = (U * w) @ U.T
        M = [[rounded_to_grid(H[i, j], 40) for j in range(n)] for i in range(n)]
        if not is_positive_definite_integer(M)[0] == _fflu_positive_definite(flint.fmpz_mat(_integer_matrix(M))) \
                == _charpoly_positive_definite(flint.fmpz_mat(_integer_matrix(M))) == False:  # noqa: E712
            raise AssertionError(f"an indefinite matrix was not refused by every method at n = {n}")
        M = [[rounded_to_grid(G[i, j], 40) for j in range(n)] for i in range(n)]
        t = time.perf_counter()
        ok_bareiss, _ = is_positive_definite_integer(M)
        t_bareiss = time.perf_counter() - t
        t = time.perf_counter()
        A = flint.fmpz_mat(_integer_matrix(M))
        ok_fflu = _fflu_positive_definite(A)
        t_fflu = time.perf_counter() - t
        t = time.perf_counter()
        ok_charpoly = _charpoly_positive_definite(flint.fmpz_mat(_integer_matrix(M)))
        t_charpoly = time.perf_counter() - t
        if not ok_bareiss == ok_fflu == ok_charpoly:
            raise AssertionError(f"verdicts differ at n = {n}: {ok_bareiss}, {ok_fflu}, {ok_charpoly}")
        rows.append(f"| {n} | {t_bareiss * 1e3:.1f} | {t_fflu * 1e3:.1f} ({t_fflu / t_bareiss:.2f}x) | "
                    f"{t_charpoly * 1e3:.1f} ({t_charpoly / t_bareiss:.2f}x) |")
    return rows


def main() -> None:
    import flint

    assert rational(0.5) == fractions.Fraction(1, 2)
    lines = ["# Exact arithmetic: gmpy2 (casroa) against python-flint", "",
             f"Written by `python benchmarks/exact_arithmetic.py` (python-flint {flint.__version__}); "
             "times on this machine in one run, ratios against casroa's choice in the same run.", "",
             "`a * b + a` on doubles taken as exact rationals:", "",
             "| type | us per operation | ratio to gmpy2.mpq |", "|---|---|---|", *scalar_rows(), "",
             "Positive definiteness of an n x n Gram matrix on the 2^-40 grid (the exact checks' test; "
             "the three verdicts agree on every matrix, and refuse an indefinite one of each size):", "",
             "| n | Bareiss, Python integers (casroa), ms | flint fmpz_mat.fflu, ms | flint charpoly + Descartes, ms |",
             "|---|---|---|---|", *matrix_rows(), "",
             "A ratio above 1 is slower than what casroa does now."]
    out = ROOT / "results" / "exact_arithmetic.md"
    write_text_atomic(out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
