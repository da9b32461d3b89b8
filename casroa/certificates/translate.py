"""A proof reused, not proven again, on a closed loop that is an exact translate of a proven one.

Two linear state feedbacks ``u = u_eq - K (x - x_des)`` (the same ``K`` and saturation, to the bit)
around one plant whose right-hand side does not depend on some states (the quadrotor's position:
nothing in its dynamics depends on where it is) give closed loops with

    f_b(x) = f_a(x - d)    for every real x,

for a shift ``d`` in those states with ``K d = (u_eq_b - u_eq_a) + K (x_des_b - x_des_a)``: then
``u_b(x) = u_a(x - d)`` and the plant does not see ``d``.  ``d`` is solved in exact rationals from
the floats the loops are built with, so the identity holds for the real functions the proofs are
about (the compensated loop of the paper is the nominal one moved 21.4 m in y).

A set proven in the ROA of ``f_a`` (about its equilibrium ``e``), moved by ``d``, is in the ROA of
``f_b`` (about ``e + d``): the proof is the same proof.  A quadratic certificate
``{(x - c_a)^T P (x - c_a) <= L}`` is stated for ``f_b`` about its own computed equilibrium
``c_b``, which differs from ``c_a + d`` by rounding (``delta``, about 1e-15 m): its level is
lowered to ``(sqrt(L) - sqrt(delta^T P delta))^2``, computed exactly and rounded down, so the
stated set lies inside the moved one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from casroa.certificates.certificate import Certificate, CertificateStatus, QuadraticV, cross_checked
from casroa.certificates.sampled_check import sample_check
from casroa.control import ClosedLoop, LinearStateFeedback
from casroa.exact import Rational, rational

__all__ = ["MovedProof", "Translation", "exact_translation", "move_certificate"]


@dataclass(frozen=True, kw_only=True)
class Translation:
    """``f_target(x) = f_source(x - shift)`` exactly; ``shift`` is nonzero only in ``states``, the
    states the plant does not depend on."""

    source: str
    shift: tuple[Rational, ...]
    states: tuple[str, ...]

    def describe(self, state_names) -> str:
        moved = ", ".join(f"{n} {float(d):+.6g}" for n, d in zip(state_names, self.shift) if d) or "nothing"
        return (f"the '{self.source}' loop moved by {moved} (exact: the plant does not depend on "
                f"{', '.join(self.states)}, and the trims differ by K times the shift)")

    def record(self, state_names) -> dict:
        return {"variant": self.source, "shift": [float(d) for d in self.shift], "state_order": list(state_names),
                "shift_exact": [str(d) for d in self.shift], "invariant_states": list(self.states)}


def _solve_exact(A: list[list[Rational]], b: list[Rational]) -> list[Rational] | None:
    """One exact solution of ``A z = b`` (free unknowns 0), or None if there is none."""
    rows, cols = len(A), len(A[0]) if A else 0
    M = [list(r) + [v] for r, v in zip(A, b)]
    pivots, r = [], 0
    for c in range(cols):
        p = next((i for i in range(r, rows) if M[i][c] != 0), None)
        if p is None:
            continue
        M[r], M[p] = M[p], M[r]
        for i in range(rows):
            if i != r and M[i][c] != 0:
                f = M[i][c] / M[r][c]
                M[i] = [x - f * y for x, y in zip(M[i], M[r])]
        pivots.append(c)
        r += 1
    if any(M[i][cols] != 0 for i in range(r, rows)):
        return None
    z = [rational(0)] * cols
    for i, c in enumerate(pivots):
        z[c] = M[i][cols] / M[i][c]
    return z


def _same(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def exact_translation(source: ClosedLoop, target: ClosedLoop, source_name: str) -> Translation | None:
    """The :class:`Translation` taking ``source`` to ``target`` (module docstring), or None where
    they are not linear state feedbacks with the same gain around the same plant, or the plant
    depends on every state the trims would need to move."""
    a, b = source.controller, target.controller
    if source.system is not target.system or not (isinstance(a, LinearStateFeedback) and
                                                   isinstance(b, LinearStateFeedback)):
        return None
    if not (np.array_equal(a.K, b.K) and _same(a.u_min, b.u_min) and _same(a.u_max, b.u_max)):
        return None
    system = source.system
    free = [i for i in range(system.nx) if not ca.depends_on(system.rhs, system.x[i])]
    if not free:
        return None
    K = [[rational(float(v)) for v in row] for row in a.K]
    q = rational
    rhs = [q(float(ub)) - q(float(ua)) + sum(K[j][i] * (q(float(b.x_des[i])) - q(float(a.x_des[i])))
                                             for i in range(system.nx))
           for j, (ua, ub) in enumerate(zip(a.u_eq, b.u_eq))]
    z = _solve_exact([[K[j][i] for i in free] for j in range(len(K))], rhs)
    if z is None:
        return None
    shift = [rational(0)] * system.nx
    for i, v in zip(free, z):
        shift[i] = v
    return Translation(source=source_name, shift=tuple(shift), states=tuple(system.state_names[i] for i in free))


def _isqrt_bounds(v: Rational, bits: int = 120) -> tuple[Rational, Rational]:
    """Dyadic ``lo <= sqrt(v) <= hi``, ``hi - lo = 2^-bits`` (``v >= 0``)."""
    k = 2 ** bits
    s = math.isqrt(v.numerator * k * k // v.denominator)
    return rational(s, k), rational(s + 1, k)


def moved_level(level: float, P: np.ndarray, delta: list[Rational]) -> float:
    """The largest float ``L'`` (rounded down) with ``{(x-c)^T P (x-c) <= L'}`` inside
    ``{(x-c-delta)^T P (x-c-delta) <= level}``: ``(sqrt(level) - sqrt(delta^T P delta))^2``."""
    if not any(delta):
        return level
    n = len(delta)
    Pq = [[rational(float(P[i, j])) for j in range(n)] for i in range(n)]
    q = sum(delta[i] * Pq[i][j] * delta[j] for i in range(n) for j in range(n))
    root_lo, _ = _isqrt_bounds(rational(level))
    _, lost = _isqrt_bounds(q)
    if root_lo <= lost:
        return 0.0
    exact = (root_lo - lost) ** 2
    out = float(exact)
    return out if rational(out) <= exact else float(np.nextafter(out, 0.0))


@dataclass(frozen=True, kw_only=True)
class MovedProof:
    """A certificate's producer record (``details``), reused on a translate, and where it came from."""

    details: object
    moved_from: dict

    def summary(self) -> dict:
        inner = self.details.summary() if self.details is not None else {}
        return {**inner, "moved_from": self.moved_from}


def move_certificate(certificate: Certificate, translation: Translation, closed_loop: ClosedLoop,
                     x_star: np.ndarray, *, n_check_points: int, seed: int) -> Certificate:
    """``certificate`` (a quadratic one, proven for the translation's source loop) stated for
    ``closed_loop`` about its equilibrium ``x_star`` (module docstring), with the sampled
    cross-check made again on ``closed_loop`` itself."""
    t0 = time.perf_counter()
    V = certificate.V
    x_star = np.asarray(x_star, dtype=float)
    names = certificate.state_names
    moved = QuadraticV(centre=x_star, P=V.P)
    delta = [rational(float(c)) - rational(float(s)) - d for c, s, d in zip(x_star, V.centre, translation.shift)]
    record = {**translation.record(names), "level_before": certificate.level,
              "centre_offset": [float(v) for v in delta]}
    out = replace(certificate, V=moved, details=MovedProof(details=certificate.details, moved_from=record))
    if not certificate.certified:
        return replace(out, message=f"{translation.describe(names)}: {certificate.message}".rstrip(": "),
                       wall_time=time.perf_counter() - t0)
    level = moved_level(certificate.level, V.P, delta)
    if not level > 0:
        return replace(out, level=0.0, status=CertificateStatus.NO_LEVEL, wall_time=time.perf_counter() - t0,
                       message=f"{translation.describe(names)}, but x* is farther from the moved centre than the set "
                               f"is wide (offset {max(abs(float(v)) for v in delta):.3g})")
    out = replace(out, level=level, method=f"{translation.describe(names)}, so its proof: {certificate.method}")
    bad = sample_check(closed_loop, x_star, V.P, level, n_check_points, seed)
    return replace(cross_checked(out, bad, n_check_points), wall_time=time.perf_counter() - t0)
