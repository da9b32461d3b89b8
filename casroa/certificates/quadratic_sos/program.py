"""The SOS program for the largest certified sublevel set of ``V = x^T S x``.

Maximise ``rho`` such that ``p = (V - rho) (x^T x)^d - lambda(x) Vdot(x)`` is a sum
of squares, ``lambda`` a free polynomial (the equality-constrained form of Drake's
RegionOfAttraction and the underactuated-robotics notes).  If ``p`` is SOS, no
``x != 0`` with ``Vdot(x) = 0`` has ``V(x) < rho``, so ``Vdot < 0`` on
``{0 < V < rho}`` and that set lies in the ROA.

Built as build -> solve -> check: :func:`build_program` returns the cvxpy problem
with what is needed to read the answer back; shrinking is exact (sign
symmetries detected from the coefficients, and pruning of Gram monomials whose
diagonal entry is forced to zero).
"""

from __future__ import annotations

import itertools
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from casroa.errors import ModelError
from casroa.poly.monomials import add_exponents, monomial_count, monomials
from casroa.poly.polynomial import Polynomial
from casroa.sdp.gram import gram_map
from casroa.sdp.size import SdpSize, require_fits
from casroa.sdp.symmetry import character, sign_symmetries, symmetrize

__all__ = ["SosProgram", "build_program"]


@dataclass(frozen=True, kw_only=True, eq=False)
class SosProgram:
    """The parts of the SOS program, in a form a solver and a checker can both use.

    ``coef0 + coef_rho * rho + coef_lam @ lam`` are ``p``'s coefficients on
    ``support``; block ``k`` has Gram basis ``blocks[k]`` and ``gram_maps[k]`` maps
    its ``vec(Q)`` (column-major) to the same coefficients.
    """

    n: int
    d: int
    lambda_degree: int
    V: Polynomial
    Vdot: Polynomial
    lambda_basis: list
    support: list
    coef0: np.ndarray
    coef_rho: np.ndarray
    coef_lam: sp.csr_matrix
    blocks: list
    gram_maps: list
    generators: list
    symmetry_dropped: float
    n_basis_full: int
    build_time: float

    @property
    def basis_size(self) -> int:
        return sum(len(b) for b in self.blocks)

    def coefficients(self, rho: float, lam: np.ndarray) -> np.ndarray:
        return self.coef0 + rho * self.coef_rho + self.coef_lam @ lam

    def gram_coefficients(self, grams: list[np.ndarray]) -> np.ndarray:
        return sum(A @ G.reshape(-1, order="F") for A, G in zip(self.gram_maps, grams))


def build_program(f: list[Polynomial], S: np.ndarray, *, lambda_degree: int = 1, d: int | None = None,
                  use_symmetry: bool = True, max_memory_gb: float = 0.0) -> SosProgram:
    """Assemble the coefficient-matching data of the SOS program (no solver involved); a program
    whose Gram blocks (before pruning) need more than ``max_memory_gb`` is refused
    (:class:`~casroa.sdp.size.SdpTooLarge`, with its size) before the pruning, itself quadratic in them."""
    t0 = time.perf_counter()
    n = len(f)
    S = np.asarray(S, dtype=float)
    if S.shape != (n, n):
        raise ModelError(f"S: expected ({n}, {n}), got {S.shape}")
    if lambda_degree < 0:
        raise ModelError(f"lambda_degree must be >= 0, got {lambda_degree}")
    gens = sign_symmetries(f, S) if use_symmetry else []
    f, S, dropped = symmetrize(f, S, gens)
    V = Polynomial.quadratic_form(S)
    Vdot = V.along(f)
    deg_rhs = lambda_degree + Vdot.degree
    if d is None:
        d = max(0, -(-(deg_rhs - 2) // 2))  # smallest d with 2 + 2d >= deg(lambda Vdot)
    total = max(2 + 2 * d, deg_rhs)
    if total % 2:
        total += 1
    half = total // 2
    # lambda multiplies Vdot, which is invariant, so only invariant monomials can help.
    lam_basis = [e for e in monomials(n, lambda_degree) if all(c == 1 for c in character(e, gens))]
    r2 = Polynomial.quadratic_form(np.eye(n)) ** d
    parts = [V * r2, -r2] + [-(Polynomial(n, {e: 1.0}) * Vdot) for e in lam_basis]
    support_set = set()
    for p in parts:
        support_set |= set(p.terms)
    # Gram basis: monomials up to half the degree, minus those whose diagonal is forced to zero.
    basis = [e for e in monomials(n, half) if all(c == 1 for c in character(add_exponents(e, e), gens))]
    classes = Counter(character(e, gens) for e in basis)
    require_fits(SdpSize(n_vars=n, degree=total, blocks=tuple(classes.values()),
                         n_equations=monomial_count(n, total), upper_bound=True), max_memory_gb)
    changed = True
    while changed:
        changed = False
        pair_count: dict = {}
        for a, b in itertools.combinations(basis, 2):
            s = add_exponents(a, b)
            pair_count[s] = pair_count.get(s, 0) + 1
        keep = [e for e in basis if add_exponents(e, e) in support_set or pair_count.get(add_exponents(e, e), 0) > 0]
        if len(keep) < len(basis):
            basis, changed = keep, True
    n_full = len(monomials(n, half))
    groups: dict = {}
    for e in basis:
        groups.setdefault(character(e, gens), []).append(e)
    blocks = [groups[k] for k in sorted(groups)]
    all_mono = set(support_set)
    for blk in blocks:
        for a in blk:
            for b in blk:
                all_mono.add(add_exponents(a, b))
    support = sorted(all_mono)
    index = {e: i for i, e in enumerate(support)}
    m = len(support)

    def vec(p: Polynomial) -> np.ndarray:
        v = np.zeros(m)
        for e, c in p.terms.items():
            v[index[e]] = c
        return v

    coef0, coef_rho = vec(parts[0]), vec(parts[1])
    coef_lam = sp.csr_matrix(np.column_stack([vec(p) for p in parts[2:]]) if lam_basis else np.zeros((m, 0)))
    maps = [gram_map(blk, index, m) for blk in blocks]
    return SosProgram(n=n, d=d, lambda_degree=lambda_degree, V=V, Vdot=Vdot, lambda_basis=lam_basis,
                      support=support, coef0=coef0, coef_rho=coef_rho, coef_lam=coef_lam, blocks=blocks,
                      gram_maps=maps, generators=gens, symmetry_dropped=dropped, n_basis_full=n_full, build_time=time.perf_counter() - t0)
