"""Gram matrices: ``z^T Q z`` for a monomial basis ``z``, as a linear map of ``vec(Q)`` and as a polynomial."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from casroa.poly.monomials import add_exponents
from casroa.poly.polynomial import Polynomial

__all__ = ["gram_map", "gram_polynomial"]


def gram_map(basis, index: dict, m: int) -> sp.csr_matrix:
    """The matrix taking ``vec(Q)`` (column-major) of a Gram matrix on ``basis`` to the coefficients of
    ``z^T Q z`` on the ``m`` monomials numbered by ``index``."""
    k = len(basis)
    rows, cols = [], []
    for j, b in enumerate(basis):
        for i, a in enumerate(basis):
            rows.append(index[add_exponents(a, b)])
            cols.append(i + j * k)
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, k * k))


def gram_polynomial(n: int, basis, Q) -> Polynomial:
    """``z^T Q z`` in ``n`` variables, ``z`` the monomials ``basis``; exact when ``Q``'s entries are
    (a list of rows of exact rationals, :mod:`casroa.exact`), in floats for a numpy array."""
    if isinstance(Q, np.ndarray):
        Q = Q.tolist()  # Python floats: the same sums as numpy's, bit for bit
    terms: dict = {}
    for i, a in enumerate(basis):
        for j, b in enumerate(basis):
            if Q[i][j]:
                e = add_exponents(a, b)
                terms[e] = terms.get(e, 0) + Q[i][j]
    return Polynomial(n, {e: c for e, c in terms.items() if c != 0})
