"""Second-order Lohner sets: the set carries the flow's curvature over it, not only its linear part.

A first-order Lohner set ``c + A u + Q v`` (:mod:`casroa.interval.flow`) follows the flow's linear
part exactly; what the flow bends, ``1/2 D^2 phi[A u, A u]``, goes into the box remainder ``rho`` at
every step, and that box is then stretched by the flow like a full-dimensional set, while the true
image is a thin, curved sheet.  Far from x* (the planar quadrotor's cells past about 180 m) this
remainder outgrows the cell within 2-6 s of flow.  The sets here are

    X = {c + A u + 1/2 B[u, u] + Q v : |u|_inf <= 1, |v| <= rho},   B[u, u]_i = sum_kl B_ikl u_k u_l,

and one step of length ``h`` expands the flow about the centre to second order,

    phi_h(c + d) = phi_h(c) + D phi_h(c) d + 1/2 D^2 phi_h(c)[d, d] + 1/6 D^3 phi_h(xi)[d, d, d],

with ``d = A u + 1/2 B[u, u] + Q v``: the new set keeps ``A' = M A`` and
``B' = M B + A^T N A`` (``M``, ``N`` the midpoints of the enclosures of ``D phi_h(c)`` and
``D^2 phi_h(c)``), and its remainder takes only what is of third order in the set's size (the
cross terms of ``A u`` with ``1/2 B[u, u] + Q v``, the cubic term) and the enclosures' radii.  This
is the C^2 idea of CAPD's Lohner algorithms, written for the stacks of sets this package integrates.

The enclosures, every bound rounded outward:

- ``D^2 phi_h(c)``: the series ``sum_k h^k/k! D^2 f^[k](c)``, thin, plus the Lagrange remainder
  ``h^(p+1)/(p+1)! (D^2 f^[p+1](B_c)[V, V] + D f^[p+1](B_c) W)`` over the centre's a priori box
  ``B_c``, with ``|V - I| <= e^(h L) - 1`` entrywise (Gronwall, ``L`` the row norm of ``[J](B_c)``)
  and ``|W| <= h e^(3 h L) |[H](B_c)|`` (the second variational equation
  ``W' = J W + H[V, V]``, ``W(0) = 0``);
- ``D^3 phi_h`` over the set's a priori box ``B``, on the directions of the set only: with
  ``|V| <= V1`` entrywise over ``[0, h]`` (Picard iterates of ``V = I + int J V`` from the Gronwall
  bound) and ``y = V1 w`` (``w`` the set's half-widths), ``|W[a, b]| <= h V1 |H|[y, y]`` and
  ``|D^3 phi_h[a, b, c]| <= h V1 (3 |H|[|W|, y] + |T|[y, y, y])`` for ``|a|, |b|, |c| <= w``
  (the third variational equation, whose forcing is ``3 H[W, V] + T[V, V, V]``).

Only where the loop is smooth over the step's boxes is this step taken (a kink's second derivative
does not exist); across a kink the set takes a linear step that maps ``B`` along
(:meth:`casroa.interval.flow.ValidatedFlow._kinked_terms`).  The
targets and the sizes the integrator tests see the set through :func:`flatten`: the quadratic part
as a centre shift and a box of extra generators, a sound outer set of the first-order kind.
"""

from __future__ import annotations

import numpy as np

from casroa.interval.arithmetic import round_up

__all__ = ["SparseTensor", "flatten", "halve", "quadratic_bounds", "second_order_terms", "third_order_bound",
           "widths"]

_EPS = np.finfo(float).eps


def _up(x, k: int):
    """A nonnegative float sum or product of ``k`` terms of nonnegative numbers, rounded up past its error."""
    return round_up(np.asarray(x) * (1 + 4 * (k + 2) * _EPS))


def quadratic_bounds(B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Of ``1/2 B[u, u]`` over ``|u|_inf <= 1`` (stacks ``(N, n, m, m)``, ``B`` need not be symmetric):
    a centre ``1/4 sum_k B_kk`` and a half-width ``1/4 sum_k |B_kk| + 1/2 sum_(k != l) |B_kl|``, the
    half-width rounded up past both sums' errors (``u_k^2`` ranges over ``[0, 1]``, a product
    ``u_k u_l`` over ``[-1, 1]``)."""
    m = B.shape[-1]
    diag = np.diagonal(B, axis1=2, axis2=3)
    shift = 0.25 * diag.sum(axis=2)
    off = np.abs(B).sum(axis=(2, 3)) - np.abs(diag).sum(axis=2)
    half = 0.25 * np.abs(diag).sum(axis=2) + 0.5 * np.maximum(off, 0.0)
    err = m * m * _EPS * (np.abs(B).sum(axis=(2, 3)))  # both sums' rounding, and the shift's
    return shift, _up(half + 2 * err, m * m)


def widths(A, B, Q, rho) -> np.ndarray:
    """Half-widths of ``A u + 1/2 B[u, u] + Q v`` about zero (the step's ``d``), rounded up."""
    n, m = A.shape[1], A.shape[2]
    s = np.abs(A).sum(axis=2) + 0.5 * np.abs(B).sum(axis=(2, 3)) + (np.abs(Q) @ rho[..., None])[..., 0]
    return _up(s, m * m + n + 2)


def flatten(c, A, B, Q, rho):
    """The set as a first-order Lohner set holding it: ``c + 1/4 sum_k B_kk`` as centre, the
    quadratic part's half-widths (and the shift's rounding) as ``n`` more generators, ``Q`` and ``rho``
    as they are."""
    n = c.shape[1]
    shift, half = quadratic_bounds(B)
    c_f = c + shift
    half = round_up(half + 2 * _EPS * (np.abs(c) + np.abs(shift)))
    box = np.zeros(c.shape + (n,))
    idx = np.arange(n)
    box[:, idx, idx] = half
    return c_f, np.concatenate([A, box], axis=2)


def halve(c, A, B, col: np.ndarray, sign: float):
    """The half of each set where ``u_col`` lies on the side ``sign`` (+1: ``[0, 1]``, -1:
    ``[-1, 0]``), in its own coordinate ``u_col = (sign + u') / 2``: centre, generators and quadratic
    part of the half, and a box (componentwise) holding their rounding, to add to the remainder."""
    N = c.shape[0]
    rows = np.arange(N)
    A, B = A.copy(), B.copy()
    Ak = A[rows, :, col]  # (N, n)
    Bkk = B[rows, :, col, col]
    Bk_ = B[rows, :, col, :]  # (N, n, m): B_{i, col, l}
    B_k = B[rows, :, :, col]  # B_{i, l, col}
    c_new = c + sign * 0.5 * Ak + 0.125 * Bkk
    err = 2 * _EPS * (np.abs(c) + 0.5 * np.abs(Ak) + 0.125 * np.abs(Bkk))
    # u_l's generators gain sign (B_kl + B_lk) / 4 (l != k); u_k's is A_k / 2 + sign B_kk / 4.
    gain = sign * 0.25 * (Bk_ + B_k)
    gain[rows, :, col] = sign * 0.25 * Bkk  # (B_kk + B_kk) / 4 counted once: the square's own term
    A_new = A + gain
    A_new[rows, :, col] = 0.5 * Ak + sign * 0.25 * Bkk
    err = err + 2 * _EPS * (np.abs(A) + np.abs(gain)).sum(axis=2)
    # B's row and column col are halved, its (col, col) entry quartered (exact: powers of two).
    B[rows, :, col, :] *= 0.5
    B[rows, :, :, col] *= 0.5
    return c_new, A_new, B, round_up(err * (1 + 4 * _EPS))


class SparseTensor:
    """The structural nonzeros of a derivative tensor ``[r, c, i, ...]`` of a loop (its pattern
    ``index``, ``(nnz, k + 1)``), whose values come as rows ``(N, nnz)``: the planar quadrotor's ``D^3 f``
    has 32 of 1,296 entries, its ``D^2 f`` 22 of 216."""

    def __init__(self, index: np.ndarray, n: int):
        index = np.asarray(index, dtype=np.int64)
        self.index = index if index.ndim == 2 else index.reshape(-1, 1)  # (0, k + 1) where there is no nonzero
        self.n = n
        self.rows = np.zeros((self.index.shape[0], n))  # nonzero -> its output row, a 0/1 matrix
        self.rows[np.arange(self.index.shape[0]), self.index[:, 0]] = 1.0

    def contract(self, values: np.ndarray, *vectors: np.ndarray) -> np.ndarray:
        """``sum_(c, i, ...) T_r c i ... x_c y_i ...`` for nonnegative ``values`` and vectors, rounded up."""
        terms = values
        for k, v in enumerate(vectors, start=1):
            terms = terms * v[:, self.index[:, k]]
        return _up(terms @ self.rows, self.index.shape[0] + len(vectors))

    def contract_signed(self, values: np.ndarray, *generators: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``T[G_k, G_l, ...]`` for every choice of generators (``(N, n, g)`` each): ``(N, n, g, g, ...)``, with
        a bound of its rounding."""
        N, g = values.shape[0], generators[0].shape[2]
        terms, absolute = values, np.abs(values)
        for k, G in enumerate(generators, start=1):
            Gk = G[:, self.index[:, k], :]  # (N, nnz, g)
            shape = (N, self.index.shape[0]) + (1,) * (k - 1) + (g,)
            terms = terms[..., None] * Gk.reshape(shape)
            absolute = absolute[..., None] * np.abs(Gk).reshape(shape)
        flat = terms.reshape(N, self.index.shape[0], g ** len(generators))
        out = np.einsum("nep,er->nrp", flat, self.rows).reshape((N, self.n) + (g,) * len(generators))
        err = np.einsum("nep,er->nrp", absolute.reshape(flat.shape), self.rows).sum(axis=2)
        return out, _up(err * (self.index.shape[0] + len(generators) + 2) * 2 * _EPS, 1)


def _contract(T: np.ndarray, *vectors: np.ndarray) -> np.ndarray:
    """``sum T_i a b ... x_a y_b ...`` over a stack of tensors ``(N, n, n, ...)`` and vectors ``(N, n)``: the
    last index first, each as one stacked matrix-vector product."""
    out = T
    for v in reversed(vectors):
        N, n = v.shape
        out = (out.reshape(N, -1, n) @ v[:, :, None]).reshape(out.shape[:-1])
    return out


def third_order_bound(h, A, rest, J_abs, H: SparseTensor, H_abs, T: SparseTensor, T_mid, T_rad, L, *,
                      thin: int = 2) -> np.ndarray:
    """A componentwise bound of ``1/6 |D^3 phi_h(xi)[d, d, d]|`` for ``d = A_g u + r`` (``A_g`` the first
    ``thin`` generators, ``|r| <= rest``), over starts ``xi`` whose solutions stay in the a priori box
    where ``|J| <= J_abs``, ``|H| <= H_abs`` (``H_ijk = d^2 f_i / dx_j dx_k``, the nonzeros of ``H``)
    and ``T`` lies in ``T_mid +- T_rad`` (the nonzeros of ``T``); ``L`` bounds the row norm of ``J_abs``.

    ``D^3 phi_h[a, b, c] = int_0^h Phi(h, s) (T[V a, V b, V c] + H[V c, W[a, b]] + H[W[a, c], V b] + H[V a, W[b, c]]) ds``
    (the third variational equation), with ``|Phi|, |V| <= V1`` entrywise and ``|W[a, b]| <= h V1 |H|[V1 a, V1 b]``.
    On the set's own generators the cubic term is contracted with signs, ``T_mid[A_k, A_l, A_m]``: a box
    about the thin set would sum every direction's curvature (a thrust ``-K x`` over a box ranges over
    ``sum |K_i| w_i``, along the set hardly at all).  What ``V - I`` and ``T``'s radius add, and the
    terms with ``r``, are bounded on boxes (module docstring)."""
    N, n = rest.shape
    V1, E1 = _transition_bound(h, J_abs, L)
    Ag = A[:, :, :thin]
    g = Ag.shape[2]
    wa = _up(np.abs(Ag).sum(axis=2), g)
    hh = h[:, None]
    T_abs = np.abs(T_mid) + T_rad

    def y_of(v):
        return _up((V1 @ v[..., None])[..., 0], n)

    def W_of(p, q):  # |D^2 phi_s[a, b]| for s <= h, |a| <= p, |b| <= q
        return _up(hh * _up((V1 @ H.contract(H_abs, y_of(p), y_of(q))[..., None])[..., 0], n), 1)

    def H_terms(p, q, s):
        yp, yq, ys = y_of(p), y_of(q), y_of(s)
        return _up(H.contract(H_abs, ys, W_of(p, q)) + H.contract(H_abs, W_of(p, s), yq)
                   + H.contract(H_abs, yp, W_of(q, s)), 3)

    def boxed(p, q, s):  # the forcing's bound on boxes |a| <= p, |b| <= q, |c| <= s
        return _up(T.contract(T_abs, y_of(p), y_of(q), y_of(s)) + H_terms(p, q, s), 2)

    # The thin part: T_mid[A_k, A_l, A_m] with signs, its rounding, T's radius, and V - I's share
    # (y y y - a a a = e y y + a e y + a a e, with y = a + e, e = E1 |a|).
    S, S_err = T.contract_signed(T_mid, Ag, Ag, Ag)
    a = wa
    e = _up((E1 @ a[..., None])[..., 0], n)
    y = _up(a + e, 1)
    thin_part = (np.abs(S).sum(axis=(2, 3, 4)) + S_err + T.contract(T_rad, a, a, a)
                 + T.contract(T_abs, e, y, y) + T.contract(T_abs, a, e, y) + T.contract(T_abs, a, a, e))
    G = _up(thin_part, g ** 3 + 6) + H_terms(a, a, a)
    if (rest > 0).any():  # 3 D^3[a, a, r] + 3 D^3[a, r, r] + D^3[r, r, r]
        G = G + _up(3 * boxed(a, a, rest) + 3 * boxed(a, rest, rest) + boxed(rest, rest, rest), 3)
    return _up(hh * _up((V1 @ _up(G, 4)[..., None])[..., 0], n) / 6.0, 2)


def _transition_bound(h, J_abs, L, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Entrywise ``|Phi(t, s)| <= V1 = I + E`` and ``|Phi(t, s) - I| <= E`` for ``0 <= t - s <= h`` along
    solutions where ``|J| <= J_abs``: Gronwall's ``|Phi - I| <= e^(h L) - 1`` in every entry, then
    Picard's ``E <- h J_abs (I + E)`` (each iterate a bound again, as ``Phi - I = int J Phi``), which
    keeps the matrix's pattern."""
    N, n, _ = J_abs.shape
    eye = np.eye(n)
    # expm1 widened by 8 ulps: the same assumption on the C library as the interval rules' (ELEMENTARY_ULPS);
    # no bound where e^(h L) overflows (the step is then refused: its remainder is not finite).
    with np.errstate(over="ignore", invalid="ignore"):
        b = np.where(h * L <= 700.0, round_up(np.expm1(np.minimum(h * L, 700.0)) * (1 + 8 * _EPS)), np.inf)
    E = np.broadcast_to(b[:, None, None], (N, n, n)).copy()
    hJ = _up(h[:, None, None] * J_abs, 1)
    for _ in range(iterations):
        E = np.minimum(E, _up(hJ @ round_up(eye + E), n))
    return round_up(eye + E), E


def second_order_terms(A, B, Q, rho, M, N_mid, N_rad, D_rad, w):
    """The new set's ``A' = M A`` and ``B' = M B + A^T N A`` (per output row ``i``: ``A^T N_i A``), and a
    componentwise bound of everything of the step's expansion they leave out (module docstring)
    except the centre's enclosure and the cubic term: ``|[D phi] - M| w``, ``1/2 |[D^2 phi] - N|[w, w]``,
    the cross terms ``1/2 |N|[w_a, w_q] + ...`` of ``a = A u`` with ``q = 1/2 B[u, u] + Q v`` and
    ``1/2 |N|[w_q, w_q]``, and the rounding of ``M A``, ``M B`` and ``A^T N A``.  ``M Q v`` is the
    caller's (the QR step)."""
    Nn, n, m = A.shape
    absA = np.abs(A)
    wa = _up(absA.sum(axis=2), m)
    wq = _up(0.5 * np.abs(B).sum(axis=(2, 3)) + (np.abs(Q) @ rho[..., None])[..., 0], m * m + n)
    A_new = M @ A
    NA = N_mid @ A[:, None]  # (N, n, n, m): N_i A
    B_new = M @ B.reshape(Nn, n, m * m)
    B_new = B_new.reshape(Nn, n, m, m) + np.swapaxes(A, 1, 2)[:, None] @ NA
    absN = np.abs(N_mid) + N_rad
    z = _up((D_rad @ w[..., None])[..., 0], n)
    z = z + _up(0.5 * _contract(N_rad, w, w), n * n)
    # The cross terms N[A u, q] + N[q, A u] in the set's generators (N_i A_l, not |N| |A|: the curvature
    # along the thin set, where a box of it would sum every direction's), N's radius apart.
    gamma = (n + 2) * _EPS * 2
    absNA = np.abs(N_mid) @ absA[:, None]
    along_q = np.abs(NA).sum(axis=3) + gamma * absNA.sum(axis=3)  # N[q, A u]: [i, j] multiplies q_j
    NtA = np.swapaxes(N_mid, 2, 3) @ A[:, None]
    along_a = np.abs(NtA).sum(axis=3) + gamma * (np.abs(np.swapaxes(N_mid, 2, 3)) @ absA[:, None]).sum(axis=3)
    cross = ((along_q + along_a) @ wq[..., None])[..., 0] + _contract(N_rad, wa, wq) + _contract(N_rad, wq, wa)
    z = z + _up(0.5 * cross, 2 * n * m + 4)
    z = z + _up(0.5 * _contract(absN, wq, wq), n * n)
    # Rounding: M A (n terms), M B (n terms), A^T N_i A (n terms, then n), the sum B' (one), each at
    # most gamma |.||.| entrywise; the quadratic part's errors count at u_k u_l <= 1 with the 1/2.
    absM = np.abs(M)
    z = z + (n + 2) * _EPS * 2 * (absM @ absA).sum(axis=2)
    eB = (absM @ np.abs(B).reshape(Nn, n, m * m)).sum(axis=2) \
        + (np.swapaxes(absA, 1, 2)[:, None] @ (np.abs(N_mid) @ absA[:, None])).sum(axis=(2, 3)) \
        + np.abs(B_new).sum(axis=(2, 3))
    z = z + 0.5 * (2 * n + m + 4) * _EPS * 2 * eB
    return A_new, B_new, _up(z, 8)
