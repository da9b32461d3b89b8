"""Sparse multivariate polynomials with float coefficients (exact monomial bookkeeping).

The arithmetic is generic: built from exact rational coefficients (:mod:`casroa.exact`), sums,
products, powers and derivatives stay exact (the exact SOS check relies on it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from casroa.poly.monomials import add_exponents

__all__ = ["Polynomial"]

Exponent = tuple[int, ...]


@dataclass(frozen=True, eq=False)
class Polynomial:
    """``sum_a c_a x^a`` in ``nvars`` variables; ``terms`` maps exponent tuples to coefficients."""

    nvars: int
    terms: Mapping[Exponent, float]

    @classmethod
    def constant(cls, nvars: int, c: float) -> "Polynomial":
        return cls(nvars, {(0,) * nvars: float(c)} if c != 0 else {})

    @classmethod
    def variable(cls, nvars: int, i: int) -> "Polynomial":
        e = [0] * nvars
        e[i] = 1
        return cls(nvars, {tuple(e): 1})  # an int: exact coefficients stay exact

    @classmethod
    def quadratic_form(cls, P, nvars: int | None = None) -> "Polynomial":
        """``x^T P x`` in the first ``len(P)`` of ``nvars`` variables (default: ``len(P)``); in floats
        for a numpy array, exact for a list of rows of exact (:mod:`casroa.exact`) entries."""
        rows = P.tolist() if isinstance(P, np.ndarray) else P
        n = len(rows)
        nv = n if nvars is None else nvars
        terms: dict = {}
        for i in range(n):
            for j in range(n):
                if rows[i][j] != 0:
                    e = [0] * nv
                    e[i] += 1
                    e[j] += 1
                    terms[tuple(e)] = terms.get(tuple(e), 0) + rows[i][j]
        return cls(nv, {k: v for k, v in terms.items() if v != 0})

    def quadratic_matrix(self) -> np.ndarray:
        """``H`` with ``x^T H x`` the quadratic part of this polynomial (floats): the inverse of
        :meth:`quadratic_form`."""
        n = self.nvars
        H = np.zeros((n, n))
        for e, c in self.terms.items():
            if sum(e) == 2:
                i, j = [k for k in range(n) for _ in range(e[k])]
                H[i, j] = H[j, i] = float(c) if i == j else float(c) / 2
        return H

    def is_constant(self) -> bool:
        return all(sum(e) == 0 for e in self.terms)

    def constant_value(self) -> float:
        return float(self.terms.get((0,) * self.nvars, 0.0))

    @property
    def degree(self) -> int:
        return max((sum(e) for e in self.terms), default=0)

    def __add__(self, other: "Polynomial") -> "Polynomial":
        out = dict(self.terms)
        for e, c in other.terms.items():
            v = out.get(e, 0) + c
            if v == 0:
                out.pop(e, None)
            else:
                out[e] = v
        return Polynomial(self.nvars, out)

    def __neg__(self) -> "Polynomial":
        return Polynomial(self.nvars, {e: -c for e, c in self.terms.items()})

    def __sub__(self, other: "Polynomial") -> "Polynomial":
        return self + (-other)

    def scale(self, a: float) -> "Polynomial":
        if a == 0:
            return Polynomial(self.nvars, {})
        return Polynomial(self.nvars, {e: a * c for e, c in self.terms.items()})

    def __mul__(self, other: "Polynomial") -> "Polynomial":
        # Each exponent packed into one integer (digits in a base above any exponent of the product),
        # so a product's exponent is one integer addition and its tuple is built once per monomial:
        # the Taylor models' products spent most of their time adding tuples.  Terms are met and
        # summed in the order of the plain double loop, so floats round as they did.
        if not self.terms or not other.terms:
            return Polynomial(self.nvars, {})
        base = self.degree + other.degree + 1
        powers = [base ** i for i in range(self.nvars)]

        def packed(terms):
            return [(sum(k * p for k, p in zip(e, powers)), e, c) for e, c in terms.items()]

        right = packed(other.terms)
        out: dict = {}
        exponents: dict = {}
        for k1, e1, c1 in packed(self.terms):
            for k2, e2, c2 in right:
                k = k1 + k2
                v = out.get(k)
                if v is None:
                    exponents[k] = add_exponents(e1, e2)
                    out[k] = 0 + c1 * c2
                else:
                    out[k] = v + c1 * c2
        return Polynomial(self.nvars, {exponents[k]: c for k, c in out.items() if c != 0})

    def __pow__(self, k: int) -> "Polynomial":
        out = Polynomial(self.nvars, {(0,) * self.nvars: 1})  # an int 1: exact coefficients stay exact
        base = self
        while k:
            if k & 1:
                out = out * base
            base = base * base
            k >>= 1
        return out

    def derivative(self, i: int) -> "Polynomial":
        out = {}
        for e, c in self.terms.items():
            if e[i]:
                d = list(e)
                d[i] -= 1
                out[tuple(d)] = c * e[i]
        return Polynomial(self.nvars, out)

    def along(self, f: "list[Polynomial]") -> "Polynomial":
        """The derivative along the vector field ``f``: ``sum_i d(self)/dx_i f_i`` (``Vdot``)."""
        out = Polynomial(self.nvars, {})
        for i, fi in enumerate(f):
            out = out + self.derivative(i) * fi
        return out

    def __call__(self, X) -> np.ndarray:
        """Evaluate at the rows of ``X`` (shape (N, nvars)), in floating point (exact coefficients are
        rounded to floats first: an object array of Fractions is 100x slower)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if not self.terms:
            return np.zeros(X.shape[0])
        E = np.array(list(self.terms), dtype=float)
        c = np.array([float(v) for v in self.terms.values()])
        return np.prod(X[:, None, :] ** E[None, :, :], axis=2) @ c

    def exponents(self) -> list[Exponent]:
        return sorted(self.terms)
