"""Monomials as exponent tuples: listing them, multiplying them, counting them."""

from __future__ import annotations

import itertools
from math import comb

__all__ = ["add_exponents", "monomial_count", "monomials"]


def monomials(n: int, max_degree: int, min_degree: int = 0) -> list[tuple[int, ...]]:
    """Exponent tuples of the monomials in ``n`` variables of degree ``min_degree..max_degree``,
    by degree, then lexicographically from the last variable."""
    out = []
    for deg in range(min_degree, max_degree + 1):
        for combo in itertools.combinations_with_replacement(range(n), deg):
            e = [0] * n
            for i in combo:
                e[i] += 1
            out.append(tuple(e))
    return out


def add_exponents(a, b) -> tuple[int, ...]:
    """The exponent of the product of the monomials ``a`` and ``b``."""
    return tuple(x + y for x, y in zip(a, b))


def monomial_count(n: int, max_degree: int) -> int:
    """How many monomials ``n`` variables have up to ``max_degree``."""
    return comb(n + max_degree, max_degree)
