"""A polynomial Lyapunov function whose certified level set covers most of the simulated ROA.

Floating-point search only: it returns a *candidate*; :mod:`casroa.certificates.polynomial_level` proves it
(or not) for the closed loop itself.  In scaled coordinates ``w`` (``x = x* + D w``), for a
polynomial model ``f`` of the loop with ``f(0) = 0``, the certificate sought is ``V`` of even
degree, no constant or linear terms, with

    V - eps |w|^2                              a sum of squares   (V positive definite)
    -dV/dw f - eps |w|^2 - s (gamma - V)       a sum of squares   (V decreasing on {V <= gamma})

``s`` a sum of squares vanishing at 0.  The second condition is bilinear in ``(V, s, gamma)``;
three convex programs take turns:

- **level step** (``V`` fixed): the largest ``gamma``, by bisection on a cvxpy parameter below a
  sampled bound (a point with ``Vdot + eps |w|^2 >= 0``);
- **shape step** (``s`` fixed, ``gamma = 1``; Jarvis-Wloszek et al. 2003, Tan and Packard 2008):
  a new ``V`` satisfying both conditions that makes ``{V <= 1}`` cover more of the simulated
  ROA: the mean of ``max(V(w_k) - 1, 0)`` over converged samples ``w_k`` is minimised (the
  shape function is the simulated ROA itself, through its samples);
- **fit** (simulation-guided, as Topcu, Packard and Seiler 2008): ``V`` with ``V <= 1`` on the
  converged samples and ``Vdot + eps |w|^2 <= 0`` on them (both as penalties), ``V >= 1`` on
  points simulated to diverge, the quadratic part a Lyapunov matrix of the linearisation, and
  ``V - eps |w|^2`` SOS.  Its level step then finds where the proof fails; those points
  (counterexamples) are simulated and added, as decrease points if they converge and as
  outside points if not, and the fit is repeated.

The search starts from the better (by coverage at its level) of the quadratic ``V0`` and the
fitted ``V``, then alternates level and shape steps while the coverage grows.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from casroa.errors import ModelError
from casroa.interrupts import check as check_interrupt
from casroa.poly.monomials import add_exponents, monomial_count, monomials
from casroa.poly.polynomial import Polynomial
from casroa.progress import step as report_step
from casroa.sdp.gram import gram_polynomial
from casroa.sdp.size import SdpSize, require_fits
from casroa.sdp.solve import SOLVED, solve

__all__ = ["SearchIteration", "SearchResult", "sample_near", "search_lyapunov"]

log = logging.getLogger(__name__)


class _Support:
    """Monomials numbered as they are first seen, and sparse maps onto them."""

    def __init__(self):
        self.index: dict = {}

    def id(self, e) -> int:
        if e not in self.index:
            self.index[e] = len(self.index)
        return self.index[e]

    def polynomial(self, p: Polynomial) -> list:
        return [(self.id(e), float(c)) for e, c in p.terms.items()]

    def gram(self, basis, multiplier: Polynomial | None = None) -> list:
        """Triplets of the map ``vec(Q) -> coefficients of g z^T Q z`` (``g = 1`` if None)."""
        k = len(basis)
        g = {(0,) * len(basis[0]): 1.0} if multiplier is None else multiplier.terms
        out = []
        for j, b in enumerate(basis):
            for i, a in enumerate(basis):
                ab = add_exponents(a, b)
                out += [(self.id(add_exponents(ab, eg)), i + j * k, float(c)) for eg, c in g.items()]
        return out

    def columns(self, polys: list[Polynomial]) -> list:
        return [(self.id(e), j, float(c)) for j, p in enumerate(polys) for e, c in p.terms.items()]

    def matrix(self, triplets: list, ncols: int) -> sp.csr_matrix:
        if not triplets:
            return sp.csr_matrix((len(self.index), ncols))
        r, c, v = zip(*triplets)
        return sp.csr_matrix((v, (r, c)), shape=(len(self.index), ncols))

    def vector(self, pairs: list) -> np.ndarray:
        v = np.zeros(len(self.index))
        for i, c in pairs:
            v[i] += c
        return v


@dataclass(frozen=True, kw_only=True)
class SearchIteration:
    """One step: ``fit``, ``level`` or ``shape``; the level found (1 after a shape or a fit: its
    level is found by the next level step); the fraction of the converged samples inside the
    candidate set at that level; the time."""

    step: str
    level: float
    covered: float
    time_s: float
    note: str = ""


@dataclass(frozen=True, kw_only=True, eq=False)
class SearchResult:
    """``V`` (float coefficients, in ``w``, scaled so that its largest level found is 1); ``path``:
    what produced it; ``covered``: the fraction of the search's converged samples in ``{V <= 1}``."""

    V: Polynomial
    degree: int
    multiplier_degree: int
    iterations: tuple[SearchIteration, ...]
    path: str
    covered: float
    eps: float
    time_s: float
    stopped: str
    time_limited: bool = False  # stopped by ``time_budget_s``, not by the work it was given


def _ok(status) -> bool:
    return status in SOLVED


class _Programs:
    """The convex programs for one model ``f``, degree of ``V`` and degree of ``s``."""

    def __init__(self, f: list[Polynomial], degree: int, multiplier_degree: int, eps: float, max_memory_gb: float = 0.0):
        n = len(f)
        self.n, self.f, self.eps = n, f, eps
        self.degree, self.mdeg = degree, multiplier_degree
        self.v_basis = monomials(n, degree, 2)
        self.s_basis = monomials(n, multiplier_degree // 2, 1)
        self.q_basis = monomials(n, degree // 2, 1)
        self.l = Polynomial(n, {tuple(2 * int(i == j) for j in range(n)): eps for i in range(n)})
        self.mono = [Polynomial(n, {e: 1.0}) for e in self.v_basis]
        self.vdot_mono = [m.along(f) for m in self.mono]
        # The level program is the largest (its identity holds Vdot and s V): one that cannot be solved in
        # memory is refused here, with its size, before any is built (the learned quadrotor loop's search
        # model of degree 5 asked for a 210 x 210 Gram block in 6 states, and Clarabel then took all 24 GB).
        total = max(degree + max(p.degree for p in f) - 1, degree + multiplier_degree)
        require_fits(SdpSize(n_vars=n, degree=total, blocks=(len(self.s0_basis(total)), len(self.s_basis)),
                             n_equations=monomial_count(n, total)), max_memory_gb)
        self.A = self._jacobian()
        self.kappa = 0.5 * float(-np.linalg.eigvals(self.A).real.max())

    def _jacobian(self) -> np.ndarray:
        A = np.zeros((self.n, self.n))
        for i, fi in enumerate(self.f):
            for e, c in fi.terms.items():
                if sum(e) == 1:
                    A[i, e.index(1)] = float(c)
        return A

    def s0_basis(self, total: int):
        return monomials(self.n, (total + 1) // 2, 1)

    def features(self, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``V(W)`` and ``Vdot(W)`` as matrices acting on the coefficients."""
        return (np.column_stack([m(W) for m in self.mono]), np.column_stack([m(W) for m in self.vdot_mono]))

    def _positive(self, c):
        """Constraints: ``V(c) - eps |w|^2`` SOS, and the quadratic part a Lyapunov matrix of ``A``."""
        import cvxpy as cp

        sup = _Support()
        for e in self.v_basis:
            sup.id(e)
        trip = sup.gram(self.q_basis)
        k = len(self.q_basis)
        C = sup.matrix([(sup.index[e], j, 1.0) for j, e in enumerate(self.v_basis)], len(self.v_basis))
        M = sup.matrix(trip, k * k)
        Q = cp.Variable((k, k), symmetric=True)
        cons = [C @ c - sup.vector(sup.polynomial(self.l)) == M @ cp.vec(Q, order="F"), Q >> 0]
        n = self.n
        H = [[None] * n for _ in range(n)]  # V's quadratic part w^T H w
        for j, e in enumerate(self.v_basis):
            if sum(e) == 2:
                idx = [i for i in range(n) for _ in range(e[i])]
                a, b = idx
                if a == b:
                    H[a][a] = c[j]
                else:
                    H[a][b] = H[b][a] = c[j] / 2
        Hm = cp.bmat(H)
        # The quadratic part decays at a quarter of the linearisation's slowest rate: near 0, Vdot + eps |w|^2 is
        # then negative by a margin the higher terms cannot undo at once (with a margin of eps only, fitted V had
        # points with Vdot >= 0 at |w| ~ 0.005).
        cons.append(-(self.A.T @ Hm + Hm @ self.A) - self.kappa * Hm - self.eps * np.eye(n) >> 0)
        return cons

    def level_step(self, V: Polynomial, gamma_hi: float, *, rel_tol: float = 2e-3, max_iter: int = 18,
                   backoff: float = 0.0):
        """``(gamma, gamma_used, s)``: the largest level found, and the level (``gamma`` backed off)
        at which ``s`` has room; ``s`` is None if no level was found."""
        import cvxpy as cp

        sup = _Support()
        Vdot = V.along(self.f)
        h = -Vdot - self.l
        total = max(Vdot.degree, V.degree + self.mdeg)
        s0_basis = self.s0_basis(total)
        k0, ks = len(s0_basis), len(self.s_basis)
        t0, ts, tsv = sup.gram(s0_basis), sup.gram(self.s_basis), sup.gram(self.s_basis, V)
        hv = sup.polynomial(h)
        M0, Ms, MsV = sup.matrix(t0, k0 * k0), sup.matrix(ts, ks * ks), sup.matrix(tsv, ks * ks)
        Q0 = cp.Variable((k0, k0), symmetric=True)
        Qs = cp.Variable((ks, ks), symmetric=True)
        gamma = cp.Parameter(nonneg=True)
        t = cp.Variable()
        qs = cp.vec(Qs, order="F")
        # h - s (gamma - V) = s0, with the smallest eigenvalue of s0's Gram matrix maximised (room).
        lhs = M0 @ cp.vec(Q0, order="F") + gamma * (Ms @ qs) - MsV @ qs
        cons = [lhs == sup.vector(hv), Q0 - t * np.eye(k0) >> 0, Qs >> 0, t <= 1e-3]
        prob = cp.Problem(cp.Maximize(t), cons)

        def feasible(g) -> bool:
            gamma.value = g
            return _ok(solve(prob)) and t.value is not None and t.value > -1e-9

        lo, hi, best = 0.0, gamma_hi, None
        for _ in range(max_iter):
            check_interrupt()
            report_step("level bisection")
            if hi - lo <= rel_tol * hi:
                break
            g = 0.5 * (lo + hi)
            if feasible(g):
                lo, best = g, Qs.value.copy()
            else:
                hi = g
        if best is None:
            return 0.0, 0.0, None
        used = lo
        if backoff > 0 and feasible(lo * (1 - backoff)):
            best, used = Qs.value.copy(), lo * (1 - backoff)  # an s with room: the shape step can move V
        return lo, used, gram_polynomial(self.n, self.s_basis, best)

    def shape_step(self, s: Polynomial, samples: np.ndarray):
        """A ``V`` with both conditions at level 1 for this ``s``, covering the most of ``samples``."""
        import cvxpy as cp

        nv = len(self.v_basis)
        c = cp.Variable(nv)
        sup = _Support()
        # -Vdot(c) - eps |w|^2 - s (1 - V(c)) = s0: the columns are -dm/dw f + s m.
        cols = [-vd + s * m for vd, m in zip(self.vdot_mono, self.mono)]
        total = max(max(p.degree for p in cols), s.degree)
        s0_basis = self.s0_basis(total)
        k0 = len(s0_basis)
        C = sup.matrix(sup.columns(cols), nv)
        const = sup.polynomial(-self.l - s)
        M0 = sup.matrix(sup.gram(s0_basis), k0 * k0)
        C = sp.vstack([C, sp.csr_matrix((len(sup.index) - C.shape[0], nv))]) if C.shape[0] < len(sup.index) else C
        Q0 = cp.Variable((k0, k0), symmetric=True)
        cons = [C @ c + sup.vector(const) == M0 @ cp.vec(Q0, order="F"), Q0 >> 0] + self._positive(c)
        Phi, _ = self.features(samples)
        problem = cp.Problem(cp.Minimize(cp.sum(cp.pos(Phi @ c - 1)) / samples.shape[0]), cons)
        status = solve(problem)
        if not _ok(status) or c.value is None:
            return None, status
        return Polynomial(self.n, {e: float(v) for e, v in zip(self.v_basis, c.value) if v != 0}), status

    def fit(self, inside: np.ndarray, decrease: np.ndarray, outside: np.ndarray, weight: float = 100.0):
        """The simulation-guided candidate (module docstring)."""
        import cvxpy as cp

        c = cp.Variable(len(self.v_basis))
        Phi, _ = self.features(inside)
        _, Dphi = self.features(decrease)
        obj = cp.sum(cp.pos(Phi @ c - 1)) / inside.shape[0]
        obj += weight * cp.sum(cp.pos(Dphi @ c + self.l(decrease))) / decrease.shape[0]
        if outside.shape[0]:
            Pout, _ = self.features(outside)
            obj += 10 * cp.sum(cp.pos(1.05 - Pout @ c)) / inside.shape[0]
        problem = cp.Problem(cp.Minimize(obj), self._positive(c))
        status = solve(problem)
        if not _ok(status) or c.value is None:
            return None, status
        return Polynomial(self.n, {e: float(v) for e, v in zip(self.v_basis, c.value) if v != 0}), status


def sample_near(V: Polynomial, box: np.ndarray, n: int, rng, reach: float = 1.5) -> np.ndarray:
    """``n`` points: half uniform in ``box``, half uniform in the ellipsoid ``{q <= reach}`` of ``V``'s
    quadratic part ``q`` (in 6 states a level set of ``V`` fills a tiny part of the box)."""
    W = rng.uniform(-1, 1, size=(n - n // 2, len(box))) * box
    H = V.quadratic_matrix()
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return W
    U = rng.normal(size=(n // 2, len(box)))
    U *= (rng.uniform(size=(n // 2, 1)) ** (1 / len(box))) / np.linalg.norm(U, axis=1, keepdims=True)
    return np.vstack([W, np.linalg.solve(L.T, np.sqrt(reach) * U.T).T])


def _violations(V: Polynomial, f, l: Polynomial, box: np.ndarray, n: int, rng) -> tuple[np.ndarray, float]:
    """Sampled points (:func:`sample_near`) where ``Vdot + eps |w|^2 >= 0``, and the smallest ``V``
    among them (no level of ``V`` can be certified past it)."""
    W = sample_near(V, box, n, rng)
    bad = W[V.along(f)(W) + l(W) >= 0]
    vals = V(bad)
    return bad[np.argsort(vals)], float(vals.min()) if vals.size else float(np.max(V(W)))


def search_lyapunov(f: list[Polynomial], V0: Polynomial, *, degree: int, converged: np.ndarray,
                    diverged: np.ndarray, label: Callable[[np.ndarray], np.ndarray] | None, box: np.ndarray,
                    multiplier_degree: int | None = None, eps: float = 1e-3, fit_rounds: int = 4,
                    max_iterations: int = 40, min_gain: float = 1e-4, time_budget_s: float | None = None,
                    max_memory_gb: float = 0.0, n_objective: int = 3000, n_violation_points: int = 40_000,
                    seed: int = 0) -> SearchResult:
    """The search of the module docstring.  ``converged``, ``diverged``: simulated samples (rows, in
    ``w``) that converge and that do not;
    ``label(W)``: True where the points ``W`` (in ``w``) converge (simulated; None: no fit);
    ``box``: half-widths in ``w`` of the region where violations are looked for."""
    t_start = time.perf_counter()
    n = len(f)
    if degree < 2 or degree % 2:
        raise ModelError(f"degree must be an even integer >= 2, got {degree!r}")
    df = max(p.degree for p in f)
    # The smallest even degree >= deg f: on the reversed Van der Pol (deg f = 3), degree 2 left the fitted V at
    # levels 10x below those of degree 4.
    mdeg = multiplier_degree if multiplier_degree is not None else max(2, df + df % 2)
    progs = _Programs(f, degree, mdeg, eps, max_memory_gb)
    rng = np.random.default_rng(seed)
    pick = rng.choice(converged.shape[0], min(n_objective, converged.shape[0]), replace=False)
    objective_points = converged[pick]
    iterations: list[SearchIteration] = []

    def coverage(V, level) -> float:
        return float(np.mean(V(converged) <= level))

    def level_of(V, backoff=0.0):
        _, hi = _violations(V, f, progs.l, box, n_violation_points, rng)
        return progs.level_step(V, max(hi, 1e-9), backoff=backoff)

    limited = False

    def over_budget() -> bool:  # only where a time limit is asked for: the result then depends on the machine
        nonlocal limited
        limited = limited or (time_budget_s is not None and time.perf_counter() - t_start > time_budget_s)
        return limited

    # Start 1: the quadratic.
    t1 = time.perf_counter()
    g, _, _ = level_of(V0)
    starts = [(coverage(V0, g), V0.scale(1 / g) if g > 0 else None, "the quadratic V0")]
    iterations.append(SearchIteration(step="level", level=g, covered=starts[0][0], time_s=time.perf_counter() - t1,
                                      note="quadratic V0"))
    # Starts 2 and 3: fitted to the simulations, refined by simulated counterexamples; the diverged
    # samples kept out of {V <= 1} from the start (3), or only the counterexamples that diverge (2).
    # Neither is better on every benchmark (reversed Van der Pol: 2 for mu = 1, 3 for mu = 3).
    if label is not None:
        kept_out = diverged[rng.choice(diverged.shape[0], min(n_objective, diverged.shape[0]), replace=False)]
        variants = [("counterexamples kept out", np.zeros((0, n)))]
        if kept_out.shape[0]:
            variants.append(("diverged samples kept out", kept_out))
        for variant, outside0 in variants:
            decrease = converged[rng.choice(converged.shape[0], min(4000, converged.shape[0]), replace=False)]
            outside = outside0
            for k in range(fit_rounds):
                check_interrupt()
                report_step(f"{variant}: fit round {k + 1}")
                if over_budget():
                    break
                t1 = time.perf_counter()
                V, status = progs.fit(objective_points, decrease, outside)
                if V is None:
                    iterations.append(SearchIteration(step="fit", level=float("nan"), covered=float("nan"),
                                                      time_s=time.perf_counter() - t1, note=f"solver status {status}"))
                    break
                g, _, _ = level_of(V)
                cov = coverage(V, g)
                iterations.append(SearchIteration(step="fit", level=g, covered=cov, time_s=time.perf_counter() - t1,
                                                  note=f"{variant}, round {k + 1}: {decrease.shape[0]} decrease, "
                                                       f"{outside.shape[0]} outside points"))
                log.info("fit (%s) round %d: level %.4g, %.2f %% of the converged samples inside", variant, k + 1, g,
                         100 * cov)
                if g > 0:
                    starts.append((cov, V.scale(1 / g), f"fitted to the simulations ({variant}, round {k + 1})"))
                bad, _ = _violations(V, f, progs.l, box, n_violation_points, rng)
                bad = bad[V(bad) <= 1][:300]  # where the fit's own set {V <= 1} is not decreasing
                if bad.shape[0] == 0:
                    break
                ok = np.asarray(label(bad), dtype=bool)
                decrease = np.vstack([decrease, bad[ok]])
                outside = np.vstack([outside, bad[~ok]])
    starts = [s for s in starts if s[1] is not None]
    if not starts:
        return SearchResult(V=V0, degree=degree, multiplier_degree=mdeg, iterations=tuple(iterations),
                            path="none: no level found", covered=0.0, eps=eps, time_s=time.perf_counter() - t_start,
                            stopped="no start has a positive level", time_limited=limited)
    best_cov, best, path = max(starts, key=lambda s: s[0])
    V = best
    shapes = 0
    stopped = f"{max_iterations} shape steps"
    for _ in range(max_iterations):
        check_interrupt()
        report_step("shape step")
        if over_budget():
            stopped = f"time limit ({time_budget_s:g} s) reached"
            break
        t1 = time.perf_counter()
        g, used, s = level_of(V, backoff=0.02)
        if s is None:
            stopped = "level step found no level"
            break
        cov = coverage(V, g)
        iterations.append(SearchIteration(step="level", level=g, covered=cov, time_s=time.perf_counter() - t1))
        before = best_cov
        if cov > best_cov:
            best_cov, best = cov, V.scale(1 / g)
        if shapes and cov < before + min_gain:
            stopped = f"coverage gained less than {min_gain:g}"
            break
        t1 = time.perf_counter()
        # s (gamma_used - V) = s' (1 - V'), V' = V / gamma_used, s' = gamma_used s: s' is feasible at level 1.
        V_new, status = progs.shape_step(s.scale(used), objective_points)
        if V_new is None:
            stopped = f"shape step: solver status {status}"
            break
        shapes += 1
        V = V_new
        iterations.append(SearchIteration(step="shape", level=1.0, covered=coverage(V, 1.0),
                                          time_s=time.perf_counter() - t1))
    if shapes:
        path += f", then {shapes} alternations"
    return SearchResult(V=best, degree=degree, multiplier_degree=mdeg, iterations=tuple(iterations), path=path,
                        covered=best_cov, eps=eps, time_s=time.perf_counter() - t_start, stopped=stopped,
                        time_limited=limited)
