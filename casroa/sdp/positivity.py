"""``h >= 0`` on ``{g_1 >= 0, ..., g_m >= 0}``, by SOS multipliers, proven in exact arithmetic.

The certificate is the S-procedure (Putinar) identity ``h - sum_j s_j g_j = s_0`` with every
``s_j`` a sum of squares: at a point where each ``g_j >= 0`` it gives ``h >= s_0 >= 0``.  The
solver finds the Gram matrices in floating point (cvxpy + Clarabel, the smallest eigenvalue
of every Gram matrix maximised so that rounding cannot break them); the proof is then exact,
as in :mod:`casroa.certificates.quadratic_sos.exact_check`: each multiplier's Gram matrix is rounded to a ``2^-bits``
grid and shown positive definite by exact elimination, the multipliers are expanded in
rationals, and ``s_0``'s Gram matrix is projected exactly onto ``h - sum_j s_j g_j`` and
shown positive definite.  ``h`` and the ``g_j`` are taken with exact (rational) coefficients.

The Gram matrices may instead be sought in inner approximations of the semidefinite cone that
scale to larger bases (``cone``: scaled diagonally dominant, an SOCP, or diagonally dominant, an
LP; Ahmadi and Majumdar 2019), after a change of basis on the degree-1 monomials; the exact
check is the same, on the Gram matrices in the original basis.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from casroa.exact import rational
from casroa.poly.monomials import add_exponents, monomials
from casroa.poly.polynomial import Polynomial
from casroa.sdp.gram import gram_map, gram_polynomial
from casroa.sdp.rational import dyadic_sqrt_above, is_positive_definite_integer, rounded_to_grid
from casroa.sdp.size import SdpSize, SdpTooLarge, require_fits
from casroa.sdp.solve import SOLVED, solve

__all__ = ["PositivityCertificate", "prove_nonnegative"]


@dataclass(frozen=True, kw_only=True)
class PositivityCertificate:
    """``proven``: the identity holds exactly with every Gram matrix positive definite.
    ``margin``: the solver's smallest Gram eigenvalue (after scaling ``h`` to a largest
    coefficient of 1); ``reason`` says what failed otherwise."""

    proven: bool
    reason: str
    margin: float
    basis_size: int
    multiplier_sizes: tuple[int, ...]
    n_constraints: int
    solve_time_s: float
    check_time_s: float


# The Gram matrices' cones, and how a certificate's method names what they proved.
CONES = {"sos": "SOS", "sdsos": "SDSOS (scaled diagonally dominant Gram matrices)",
         "dsos": "DSOS (diagonally dominant Gram matrices)"}


def _pairs_gram(k: int, cone: str):
    """A ``k x k`` Gram matrix minus ``t I`` in the inner approximation ``cone`` (Ahmadi and Majumdar
    2019): a sum of one non-negative diagonal and of ``k (k-1) / 2`` matrices each nonzero on one
    pair ``(i, j)`` only, ``[[a, b], [b, c]]``, that is positive semidefinite (``sdsos``: a rotated
    second-order cone) or diagonally dominant (``dsos``: ``a, c >= |b|``, linear).  Their sum is
    then scaled diagonally dominant (diagonally dominant), so positive semidefinite.  Returns
    ``vec(Q - t I)`` (column-major) as a cvxpy expression, and its constraints."""
    import cvxpy as cp

    d = cp.Variable(k, nonneg=True)
    rows_d = [i + i * k for i in range(k)]
    vec = sp.csr_matrix((np.ones(k), (rows_d, range(k))), shape=(k * k, k)) @ d
    cons = []
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k)]
    if pairs:
        a, b, c = cp.Variable(len(pairs)), cp.Variable(len(pairs)), cp.Variable(len(pairs))
        ii = [i + i * k for i, _ in pairs]
        jj = [j + j * k for _, j in pairs]
        ij = [i + j * k for i, j in pairs]
        ji = [j + i * k for i, j in pairs]

        def take(rows):  # the pairs' variable into the entries ``rows`` of vec(Q)
            return sp.csr_matrix((np.ones(len(pairs)), (rows, range(len(pairs)))), shape=(k * k, len(pairs)))

        vec = vec + take(ii) @ a + take(jj) @ c + (take(ij) + take(ji)) @ b
        if cone == "sdsos":
            cons.append(cp.SOC(a + c, cp.vstack([2 * b, a - c]), axis=0))
        else:
            cons += [a >= cp.abs(b), c >= cp.abs(b)]
    return vec, cons


def prove_nonnegative(h: Polynomial, constraints: list[Polynomial], *, degree: int | None = None, solver: str = "CLARABEL",
                      bits: int = 40, max_memory_gb: float = 0.0, cone: str = "sos") -> PositivityCertificate:
    """Prove ``h >= 0`` wherever every constraint is ``>= 0`` (module docstring).  ``degree``:
    the even degree of the identity (default: ``h``'s degree rounded up to even, at least 2).  A
    program whose solve would need more than ``max_memory_gb`` (:mod:`casroa.sdp.size`; 0: half this
    machine's memory) is not solved: the result says so, with its size.  ``cone``: the Gram
    matrices minus ``t I`` positive semidefinite (``"sos"``, an SDP), or in the inner
    approximations ``"sdsos"`` (an SOCP) or ``"dsos"`` (an LP) that scale to larger bases, at
    the price of proving less; the exact check is the same for all three."""
    if cone not in CONES:
        raise ValueError(f"cone: expected one of {list(CONES)}, got {cone!r}")
    import cvxpy as cp

    t0 = time.perf_counter()
    n = h.nvars
    scale = max((abs(c) for c in h.terms.values()), default=rational(1))
    h = h.scale(1 / rational(scale))
    if degree is None:
        degree = max(2, h.degree + h.degree % 2)
    half = degree // 2
    main_basis = monomials(n, half)
    mult_bases = [monomials(n, (degree - g.degree) // 2) for g in constraints]
    used = [(g, b) for g, b in zip(constraints, mult_bases) if g.degree <= degree]
    support = set(h.terms)
    for a, b in itertools.combinations_with_replacement(main_basis, 2):
        support.add(add_exponents(a, b))
    gq = []
    for g, basis in used:
        products = set()
        for a, b in itertools.combinations_with_replacement(basis, 2):
            products.add(add_exponents(a, b))
        prod_terms = set()
        for e in products:
            for eg in g.terms:
                prod_terms.add(add_exponents(e, eg))
        support |= prod_terms
        gq.append((g, basis))
    support = sorted(support)
    index = {e: i for i, e in enumerate(support)}
    m = len(support)
    try:
        if cone == "sos":  # the inner approximations' programs are sparse: no dense scaling blocks
            require_fits(SdpSize(n_vars=n, degree=degree, blocks=(len(main_basis), *(len(b) for _, b in gq)),
                                 n_equations=m), max_memory_gb)
    except SdpTooLarge as exc:
        return _fail(str(exc), t0, t0, main_basis, gq, m)

    def vec(p: Polynomial) -> np.ndarray:
        v = np.zeros(m)
        for e, c in p.terms.items():
            v[index[e]] = float(c)
        return v

    A0 = gram_map(main_basis, index, m)
    maps = []
    for g, basis in gq:
        k = len(basis)
        rows, cols, vals = [], [], []
        for j, b in enumerate(basis):
            for i, a in enumerate(basis):
                ab = add_exponents(a, b)
                for eg, c in g.terms.items():
                    rows.append(index[add_exponents(ab, eg)])
                    cols.append(i + j * k)
                    vals.append(float(c))
        maps.append(sp.csr_matrix((vals, (rows, cols)), shape=(m, k * k)))
    t = cp.Variable()
    if cone == "sos":
        Q0 = cp.Variable((len(main_basis), len(main_basis)), symmetric=True)
        Qs = [cp.Variable((len(b), len(b)), symmetric=True) for _, b in gq]
        lhs = A0 @ cp.vec(Q0, order="F") + sum((M @ cp.vec(Q, order="F") for M, Q in zip(maps, Qs)), start=0)
        cons = [lhs == vec(h), t <= 1e-3]
        cons += [Q - t * np.eye(Q.shape[0]) >> 0 for Q in [Q0, *Qs]]
    else:
        cons = [t <= 1e-3]
        vecs = []
        for k in [len(main_basis), *(len(b) for _, b in gq)]:
            v, c = _pairs_gram(k, cone)
            vecs.append(v + t * np.eye(k).ravel(order="F"))
            cons += c
        K = _basis_change(h, main_basis)  # the main Gram matrix is B^T Q' B, Q' in the cone
        cons.append((A0 @ K) @ vecs[0] + sum((M @ v for M, v in zip(maps, vecs[1:])), start=0) == vec(h))
        Q0, *Qs = [_Reshaped(vecs[0], len(main_basis), K)] + [_Reshaped(v, len(b)) for v, (_, b) in zip(vecs[1:], gq)]
    problem = cp.Problem(cp.Maximize(t), cons)
    opts = {"direct_solve_method": "faer"} if solver == "CLARABEL" else {}
    status = solve(problem, solver, **opts)  # "may be inaccurate": the exact check below is what decides
    if status.startswith("solver error"):
        return _fail(status, t0, t0, main_basis, gq, m)
    t1 = time.perf_counter()
    if status not in SOLVED or t.value is None:
        return _fail(f"solver status '{status}'", t0, t1, main_basis, gq, m)
    margin = float(t.value)
    if not all(np.all(np.isfinite(Q.value)) for Q in [Q0, *Qs]):
        return _fail("the solver returned non-finite Gram matrices", t0, t1, main_basis, gq, m, margin)
    if not margin > 0:
        return _fail(f"no strictly positive Gram matrices (smallest eigenvalue {margin:.3g})", t0, t1, main_basis, gq, m,
                     margin)
    # Exact: multipliers rounded and shown positive definite, then s_0 projected onto the rest.
    residual = h
    for (g, basis), Q in zip(gq, Qs):
        G = 0.5 * (Q.value + Q.value.T)
        Qr = [[rounded_to_grid(G[i, j], bits) for j in range(len(basis))] for i in range(len(basis))]
        ok, piv = is_positive_definite_integer(Qr)
        if not ok:
            return _fail(f"a multiplier's rounded Gram matrix is not positive definite (pivot {float(piv):.3g})", t0, t1,
                         main_basis, gq, m, margin)
        residual = residual - gram_polynomial(n, basis, Qr) * g
    G = 0.5 * (Q0.value + Q0.value.T)
    N = len(main_basis)
    Q = [[rounded_to_grid(G[i, j], bits) for j in range(N)] for i in range(N)]
    where: dict = {}
    for i, a in enumerate(main_basis):
        for j, b in enumerate(main_basis):
            where.setdefault(add_exponents(a, b), []).append((i, j))
    diff = dict(residual.terms)
    for e, entries in where.items():
        diff[e] = diff.get(e, 0) - sum(Q[i][j] for i, j in entries)
    if any(r != 0 and e not in where for e, r in diff.items()):
        return _fail("the identity has monomials the Gram basis cannot represent", t0, t1, main_basis, gq, m, margin)
    # Q = Q_r + C, Q_r on the 2^-bits grid and C the exact projection (tiny, with long denominators):
    # Q is positive definite if Q_r - t I is, for a dyadic t >= ||C||_F >= ||C||_2.  Eliminating Q_r - t I
    # is fast (short integers); eliminating Q itself took seconds per 45 x 45 matrix.
    c2 = rational(0)
    for e, r in diff.items():
        if r:
            c2 += len(where[e]) * (r / len(where[e])) ** 2
    t_bound = dyadic_sqrt_above(c2) if c2 else rational(0)
    ok, piv = is_positive_definite_integer([[Q[i][j] - (t_bound if i == j else 0) for j in range(N)]
                                            for i in range(N)])
    if not ok:
        return _fail(f"the projected Gram matrix is not shown positive definite (pivot {float(piv):.3g} after "
                     f"subtracting ||projection||_F = {float(t_bound):.3g})", t0, t1, main_basis, gq, m, margin)
    return PositivityCertificate(proven=True, reason=f"exact: identity with positive definite Gram matrices (smallest "
                                 f"pivot {float(piv):.3g}, solver margin {margin:.3g})", margin=margin,
                                 basis_size=N, multiplier_sizes=tuple(len(b) for _, b in gq), n_constraints=m,
                                 solve_time_s=t1 - t0, check_time_s=time.perf_counter() - t1)


def _basis_change(h: Polynomial, basis) -> sp.csr_matrix:
    """``vec(Q') -> vec(B^T Q' B)`` (column-major) for the inner approximations: ``B`` is the
    identity but on the degree-1 monomials, where ``B^T B`` is ``h``'s quadratic part, up to a
    scale.  A (scaled) diagonally dominant ``Q'`` is then asked of a Gram matrix whose dominant
    block is already the identity, instead of ``h``'s own coupling, which is rarely dominant
    (Ahmadi and Hall's change of basis, in one step).  Any invertible ``B`` spans the same
    polynomials; the exact check reads ``Q = B^T Q' B``."""
    N = len(basis)
    linear = [k for k, e in enumerate(basis) if sum(e) == 1]
    n = h.nvars
    H = h.quadratic_matrix()
    # On the variables h is quadratic in (the remainder variables of a shell are not): B^T B is that
    # block's own matrix, its eigenvalues floored at a hundredth of the largest and scaled so the
    # smallest is 1 (then Q >= t I as Q' >= t I, and the exact check keeps the solver's margin).
    Bl = np.eye(n)
    sub = [i for i in range(n) if H[i, i] > 0]
    if sub:
        lam, U = np.linalg.eigh(H[np.ix_(sub, sub)])
        mag = np.maximum(np.abs(lam), 1e-2 * np.abs(lam).max())
        block = np.sqrt(mag / mag.min())[:, None] * U.T
        Bl[np.ix_(sub, sub)] = block
    var = [basis[k].index(1) for k in linear]  # which variable each degree-1 monomial is
    B = sp.lil_matrix((N, N))
    for k in set(range(N)) - set(linear):
        B[k, k] = 1.0
    for a, ka in enumerate(linear):
        for b, kb in enumerate(linear):
            B[ka, kb] = Bl[a, var[b]]  # new basis element a (an eigen-direction) on variable var[b]
    B = B.tocsr()
    return sp.kron(B.T, B.T, format="csr")


class _Reshaped:
    """A Gram matrix's ``value`` from its column-major ``vec`` expression (the inner approximations),
    through the change of basis ``K`` where there is one."""

    def __init__(self, vec, k: int, K=None):
        self.vec, self.k, self.K = vec, k, K

    @property
    def value(self):
        v = self.vec.value
        if v is None:
            return None
        v = np.asarray(v) if self.K is None else self.K @ np.asarray(v)
        return v.reshape((self.k, self.k), order="F")


def _fail(reason, t0, t1, main_basis, gq, m, margin=float("nan")) -> PositivityCertificate:
    return PositivityCertificate(proven=False, reason=reason, margin=margin, basis_size=len(main_basis),
                                 multiplier_sizes=tuple(len(b) for _, b in gq), n_constraints=m,
                                 solve_time_s=t1 - t0, check_time_s=time.perf_counter() - t1)
