"""A proven ROA ``{V <= level}`` for a polynomial ``V`` and the closed loop itself.

``V`` is a polynomial in ``w = D^-1 (x - x*)`` (``D`` a diagonal scaling), rounded to exact
rationals first; what is proven is about that rounded ``V``.  The proof has four parts, each
exact rational arithmetic (SOS identities, :func:`casroa.sdp.positivity.prove_nonnegative`) but
for the contraction step and the Taylor-model remainders, which are outward-rounded interval
arithmetic:

1. **Near x*: interval contraction** of the quadratic ``q(w) = w^T H w`` (``H`` from ``V``'s
   quadratic part): ``{q <= c_q}`` lies in the set the contraction proof shows forward invariant
   and attracted to the equilibrium (:func:`casroa.interval.level.prove_level`, contraction only;
   ``c_q`` is its level less a relative 1e-9).
2. **Inner set**: ``{V <= c_0} ⊂ {q <= c_q}``: ``c_q - q >= 0`` on ``{c_0 - V >= 0}``.
3. **Box**: ``{V <= level} ⊂ {|w_i| <= b_i}``: ``b_i^2 - w_i^2 >= 0`` on ``{level - V >= 0}``.
4. **Shell** ``c_0 <= V <= level``: on that box the loop is a set of Taylor models, and
   ``Vdot <= -delta`` is proven for each (:func:`casroa.certificates.shell.prove_shell`).

A trajectory from ``{V <= level}`` cannot leave it (``Vdot < 0`` on its boundary), loses at least
``delta`` of ``V`` per second while in the shell, so it enters ``{V <= c_0}``, which lies in the
contraction set, and converges.  A level that fails is retried lower, down to ``min_fraction``
of the candidate's.
"""

from __future__ import annotations

import fractions
import logging
import time
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from casroa.certificates.lyapunov.search import sample_near
from casroa.certificates.shell import prove_shell
from casroa.errors import CasroaError, InvalidSetting
from casroa.exact import Rational, rational
from casroa.interrupts import check as check_interrupt
from casroa.interval.level import LevelProofSettings, prove_level
from casroa.poly.polynomial import Polynomial
from casroa.poly.taylor_model import TaylorModelError, taylor_models
from casroa.progress import step as report_step
from casroa.sdp.positivity import prove_nonnegative
from casroa.sdp.rational import rounded_to_grid

__all__ = ["PolynomialLevelProof", "PolynomialProofSettings", "exact_polynomial", "prove_polynomial_level"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PolynomialProofSettings:
    """``order``: degree of the Taylor models; ``multiplier_degree``: the degree of the shell's
    multipliers on ``V`` (the identity's degree is ``deg V + multiplier_degree`` at least);
    ``decrease``: ``delta`` as a fraction of the level; ``pieces``: the box is cut into this many
    pieces per state, each with Taylor models of its own about its centre (smaller remainders for a
    loop that is not polynomial; the piece enters the S-procedure as ``r_i^2 - u_i^2 >= 0``); levels ``1, 1 - step, 1 - 2 step, ...``
    (fractions of the candidate's) are tried down to ``min_fraction``."""

    order: int = 5
    multiplier_degree: int = 4
    decrease: float = 1e-6
    step: float = 0.02
    min_fraction: float = 0.5
    solver: str = "CLARABEL"
    bits: int = 40
    pieces: int = 1
    n_box_samples: int = 200_000
    time_budget_s: float | None = None  # a time limit: no further level is tried past it (time_limited)
    seed: int = 0

    def __post_init__(self):
        # delta <= 0 would let the shell's identity allow Vdot >= 0.
        if not 0 < self.decrease < 1:
            raise InvalidSetting("decrease", "in (0, 1)", self.decrease)
        if not 0 < self.step < 0.5:
            raise InvalidSetting("step", "in (0, 0.5)", self.step)
        if not 0 < self.min_fraction <= 1:
            raise InvalidSetting("min_fraction", "in (0, 1]", self.min_fraction)
        if self.pieces not in (1, 2, 4, 8):
            raise InvalidSetting("pieces", "1, 2, 4 or 8 (the pieces' centres are then exact floats)", self.pieces)


@dataclass(frozen=True, kw_only=True)
class PolynomialLevelProof:
    """What was proven (``level``, or 0 with ``failures`` saying why) and how."""

    level: float
    candidate_level: float
    inner_level: float
    local_level: float
    box: tuple[float, ...]
    regions: int
    remainder: dict
    basis_size: int
    order: int
    identity_degree: int
    time_s: float
    failures: tuple[str, ...] = field(default=())
    time_limited: bool = False  # the levels stopped at ``time_budget_s``, not at ``min_fraction``

    @property
    def method(self) -> str:
        if not self.level > 0:
            return "not proven: " + (self.failures[-1] if self.failures else "no level tried")
        worst = ", ".join(f"|e_{k}| <= {v:.3g}" for k, v in self.remainder.items() if v > 1e-12) or "none above 1e-12"
        return (f"polynomial V: interval contraction on q <= {self.local_level:.6g}, V <= {self.inner_level:.6g} "
                f"inside it, V <= {self.level:.6g} inside the box |w| <= ({', '.join(f'{b:.4g}' for b in self.box)}), "
                f"Vdot < 0 on the shell by SOS robust to the proven Taylor-model remainder (degree {self.order}, "
                f"{self.regions} region(s); {worst}), every identity exact (degree {self.identity_degree}, "
                f"Gram basis {self.basis_size})")

    def summary(self) -> dict:
        return {**asdict(self), "method": self.method}


def exact_polynomial(V: Polynomial, bits: int) -> Polynomial:
    """``V`` with every coefficient rounded to a multiple of ``2^-bits`` relative to the largest."""
    big = max(abs(float(c)) for c in V.terms.values())
    e = int(np.floor(np.log2(big)))
    grid = bits - e  # coefficients keep about ``bits`` significant bits below the largest
    out = {k: rounded_to_grid(float(c), grid) for k, c in V.terms.items()}
    return Polynomial(V.nvars, {k: c for k, c in out.items() if c != 0})


def _bound_on_box(p: Polynomial, box: list[Rational]) -> Rational:
    """``sum |c_a| b^a``: an upper bound of ``|p|`` on the box."""
    out = rational(0)
    for e, c in p.terms.items():
        m = rational(abs(c))
        for bi, k in zip(box, e):
            m *= bi ** k
        out += m
    return out


def _translate(p: Polynomial, c: list[Rational]) -> Polynomial:
    """``p(c + u)``, exactly."""
    n = p.nvars
    lin = [Polynomial(n, {(0,) * n: c[i], tuple(int(j == i) for j in range(n)): 1} if c[i] else
                      {tuple(int(j == i) for j in range(n)): 1}) for i in range(n)]
    out = Polynomial(n, {})
    for e, coef in p.terms.items():
        term = Polynomial(n, {(0,) * n: coef})
        for i, k in enumerate(e):
            if k:
                term = term * lin[i] ** k
        out = out + term
    return out


def _pieces(box: list[Rational], k: int, cut: list[bool]):
    """Centres and half-widths of the pieces of the box ``|w_i| <= b_i``: ``k`` along each state
    with ``cut``, one along the others."""
    import itertools

    for idx in itertools.product(*[range(k if c else 1) for c in cut]):
        yield ([-b + (2 * j + 1) * b / (k if c else 1) for b, j, c in zip(box, idx, cut)],
               [b / (k if c else 1) for b, c in zip(box, cut)])


def _worth_cutting(rhs, w, box: list[Rational], order: int) -> list[bool]:
    """The states along which halving the box shrinks the Taylor models' remainders by more than 2x
    (the power system's sine depends on one angle: cutting the speed axis too would give 16 pieces
    instead of 4, for nothing)."""
    def width(b):
        return sum(float(tm.hi - tm.lo) for reg in taylor_models(rhs, w, b, order=order) for tm in reg.outputs)

    full = width(box)
    if full == 0:
        return [False] * len(box)
    return [width([b / 2 if j == i else b for j, b in enumerate(box)]) < full / 2 for i in range(len(box))]


def prove_polynomial_level(closed_loop, x_star, D, V: Polynomial, settings: PolynomialProofSettings, *,
                           search_box, local_settings: LevelProofSettings | None = None) -> tuple[Polynomial,
                                                                                                   PolynomialLevelProof]:
    """Prove the largest level of ``V`` (float coefficients, in ``w``; candidate level 1) that the
    chain of the module docstring reaches.  ``search_box``: half-widths in ``w`` where ``V``'s set is
    looked for by sampling (to choose the box the proof then checks).  Returns the exact ``V``
    the proof is about, and the proof."""
    t0 = time.perf_counter()
    st = settings
    n = closed_loop.nx
    x_star = np.asarray(x_star, dtype=float)
    D = np.asarray(D, dtype=float)
    Vq = exact_polynomial(V, st.bits)
    Dq = [rational(float(d)) for d in D]
    failures: list[str] = []

    limited = False

    def result(level, inner=0.0, local=0.0, box=(), regions=0, rem=None, basis=0, deg=0):
        return Vq, PolynomialLevelProof(level=level, candidate_level=1.0, inner_level=inner, local_level=local,
                                        box=tuple(float(b) for b in box), regions=regions, remainder=rem or {},
                                        basis_size=basis, order=st.order, identity_degree=deg,
                                        time_s=time.perf_counter() - t0, failures=tuple(failures[-5:]),
                                        time_limited=limited)

    # 1. Contraction of q = w^T H w, i.e. (x - x*)^T P (x - x*) with P = D^-1 H D^-1.
    H = Vq.quadratic_matrix()
    P = H / np.outer(D, D)
    try:
        np.linalg.cholesky(P)
        local = prove_level(closed_loop.rhs, closed_loop.x, x_star, P,
                            local_settings or LevelProofSettings(max_annuli=0, max_level=1e6))
    except (np.linalg.LinAlgError, CasroaError) as exc:
        failures.append(f"the quadratic part of V admits no contraction level: {exc}")
        return result(0.0)
    # q in w, exactly as the interval proof's V: (x - x*)^T P (x - x*) with x - x* = D w.
    qw = Polynomial.quadratic_form([[rational(float(P[i, j])) * Dq[i] * Dq[j] for j in range(n)] for i in range(n)])
    c_q = rational(local.local_level) * (1 - rational(1, 10 ** 9))
    one = Polynomial(n, {(0,) * n: 1})
    # 2. The inner level: below V's smallest value on the ellipsoid's boundary, then proven.
    rng = np.random.default_rng(st.seed)
    U = rng.normal(size=(20_000, n))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    L = np.linalg.cholesky(qw.quadratic_matrix())
    Wb = np.linalg.solve(L.T, np.sqrt(float(c_q)) * U.T).T
    c0 = 0.5 * float(np.min(Vq(Wb)))
    if not c0 > 0:  # V is not positive on the contraction set's boundary: no inner set of this form
        failures.append(f"V takes the value {2 * c0:.3g} <= 0 on the boundary of the contraction set")
        return result(0.0, local=float(c_q))
    inner_ok = False
    for _ in range(6):
        c0q = rational(c0)
        # Degree deg V + 2: a quadratic multiplier (a constant one needs V's top form positive definite).
        cert = prove_nonnegative((one.scale(c_q) - qw).scale(1 / c_q), [(one.scale(c0q) - Vq).scale(1 / c0q)],
                                 degree=Vq.degree + 2, solver=st.solver, bits=st.bits)
        if cert.proven:
            inner_ok = True
            break
        failures.append(f"inner level {c0:.3g}: {cert.reason}")
        c0 /= 4
    if not inner_ok:
        return result(0.0, local=float(c_q))
    # 3-4. Box and shell, for levels 1, 1 - step, ...
    search_box = np.asarray(search_box, dtype=float)
    Wsamp = sample_near(Vq, search_box, st.n_box_samples, rng, reach=3.0)
    Vs = Vq(Wsamp)
    w = ca.SX.sym("w", n)
    rhs = ca.substitute(closed_loop.rhs, closed_loop.x, ca.DM(x_star) + ca.DM(D) * w)
    grad = [Vq.derivative(i).scale(1 / Dq[i]) for i in range(n)]  # dV/dx_i = dV/dw_i / D_i
    names = tuple(closed_loop.state_names)
    k = 0
    while True:
        check_interrupt()
        report_step("polynomial V level: next try")
        frac = 1 - k * st.step
        k += 1
        if frac < st.min_fraction - 1e-12:
            break
        if st.time_budget_s is not None and time.perf_counter() - t0 > st.time_budget_s:
            failures.append(f"time limit ({st.time_budget_s:g} s) reached")
            limited = True
            break
        level = rational(fractions.Fraction(frac).limit_denominator(1000))  # mpq has no limit_denominator
        if level <= rational(c0):
            break
        inside = Wsamp[Vs <= float(level)]
        if inside.shape[0] == 0:
            failures.append(f"level {float(level):.4g}: no sample of the search box inside")
            continue
        # Dyadic half-widths: the pieces' centres are then exact floats, as the Taylor models need.
        box = [rational(int(np.ceil(b * 2 ** 20)), 2 ** 20) for b in 1.05 * np.abs(inside).max(axis=0)]
        box_ok = True
        for i in range(n):
            for _ in range(4):
                e = [0] * n
                e[i] = 2
                cert = prove_nonnegative(one - Polynomial(n, {tuple(e): 1 / box[i] ** 2}),
                                         [(one.scale(level) - Vq).scale(1 / level)], degree=Vq.degree + 2,
                                         solver=st.solver, bits=st.bits)
                if cert.proven:
                    break
                box[i] *= rational(5, 4)  # stays dyadic
            else:
                failures.append(f"level {float(level):.4g}: the box in w_{i} is not proven: {cert.reason}")
                box_ok = False
                break
        if not box_ok:
            continue
        degree = max(Vq.degree + st.multiplier_degree, Vq.degree - 1 + st.order)
        degree += degree % 2
        proof, regions, remainder = None, 0, {}
        try:
            cut = _worth_cutting(rhs, w, box, st.order) if st.pieces > 1 else [False] * n
        except TaylorModelError as exc:
            failures.append(f"Taylor model: {exc}")
            return result(0.0, inner=c0, local=float(c_q))
        for centre, half in _pieces(box, st.pieces, cut):
            check_interrupt()
            report_step("polynomial V level: a Taylor-model piece")
            if any(rational(float(c)) != c for c in centre):  # the models' expansion point must be V's, exactly
                raise CasroaError(f"pieces = {st.pieces}: the pieces' centres are not exact floats")
            u = ca.SX.sym("u", n)
            try:
                models = taylor_models(ca.substitute(rhs, w, ca.DM([float(c) for c in centre]) + u), u, half,
                                       order=st.order)
            except TaylorModelError as exc:
                failures.append(f"Taylor model: {exc}")
                return result(0.0, inner=c0, local=float(c_q))
            Vc = _translate(Vq, centre) if any(cut) else Vq
            gc = [_translate(g, centre) for g in grad] if any(cut) else grad
            piece = [one - Polynomial(n, {tuple(2 * int(j == i) for j in range(n)): 1 / half[i] ** 2})
                     for i in range(n) if cut[i]]
            proof = prove_shell(models, Vc, gc, rational(c0), level, s=rational(1),
                                delta=rational(st.decrease) * level, grad_bound=[_bound_on_box(g, half) for g in gc],
                                degree=degree, names=names, solver=st.solver, bits=st.bits, constraints=piece)
            regions += proof.regions
            for key, v in proof.remainder.items():
                remainder[key] = max(remainder.get(key, 0.0), v)
            if not proof.proven:
                break
        if proof.proven:
            log.info("polynomial V: level %.4g proven (%.1f s)", float(level), time.perf_counter() - t0)
            return result(float(level), inner=c0, local=float(c_q), box=box, regions=regions, rem=remainder,
                          basis=proof.basis_size, deg=degree)
        failures.append(proof.reason)
        log.info("polynomial V: %s", proof.reason)
    return result(0.0, inner=c0, local=float(c_q))
