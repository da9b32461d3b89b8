"""Taylor models: a CasADi expression as polynomial plus a proven remainder on a box.

The expression's SX algorithm is replayed (as :mod:`casroa.poly.extract` replays it on
exact polynomials) on values ``p(w) + [lo, hi]``: ``p`` a polynomial of degree at most
``order`` with exact rational coefficients, and ``[lo, hi]`` an interval that contains
``g(w) - p(w)`` for every ``w`` of the box ``|w_i| <= b_i`` (Berz and Makino's Taylor
models).  Every rule is an inequality proven for all of the box:

- ``+ -`` and products by constants are exact;
- a product keeps its terms up to ``order``; the higher ones and the remainders' cross
  terms are bounded over the box, monomial by monomial;
- ``sin, cos, tanh, exp, log, sqrt, 1/x, atan, ...`` are expanded about the argument's
  constant term to ``order``, with the Lagrange remainder ``g^(order+1)(X) t^(order+1) /
  (order+1)!``; the derivatives are CasADi's, enclosed by the outward-rounded interval
  evaluator of :mod:`casroa.interval.evaluate` (coefficients too: the error of each is
  bounded and kept).  Where the plain range of ``g`` over the argument is narrower, that
  range (a constant polynomial) is used instead;
- coefficients are rounded to multiples of ``2^-bits`` and the rounding is kept in the
  remainder, so the rationals stay short.

Kinks split the box into *regions*: ``|a|`` where ``a`` takes both signs gives a region
with ``|a| = a`` and the constraint ``a >= 0``, and one with ``|a| = -a`` and ``a <= 0``;
``fmin`` and ``fmax`` likewise on the sign of ``a - b`` (so saturation is covered).  The
regions together cover the box.  A discontinuous operation (``sign``, comparisons,
``if_else``, ``floor``) is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.errors import CasroaError
from casroa.exact import Rational, rational
from casroa.interval.arithmetic import Interval, round_down, round_up
from casroa.interval.evaluate import IntervalFunction
from casroa.poly.polynomial import Polynomial

__all__ = ["TaylorModel", "TaylorModelError", "TaylorRegion", "taylor_models"]

_OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}

# Smooth univariate operations, each as a CasADi function of one symbol (differentiated by CasADi).
_SMOOTH = {
    ca.OP_SIN: ca.sin, ca.OP_COS: ca.cos, ca.OP_TAN: ca.tan, ca.OP_TANH: ca.tanh, ca.OP_EXP: ca.exp,
    ca.OP_LOG: ca.log, ca.OP_SQRT: ca.sqrt, ca.OP_INV: lambda z: 1 / z, ca.OP_ATAN: ca.atan, ca.OP_ERF: ca.erf,
}
_PIECES = 256  # pieces of an argument's range on which the derivatives are enclosed
# Ranges the functions cannot leave (a constant polynomial with this remainder is always valid).
_RANGE = {ca.OP_SIN: (-1, 1), ca.OP_COS: (-1, 1), ca.OP_TANH: (-1, 1), ca.OP_ERF: (-1, 1)}


class TaylorModelError(CasroaError, ValueError):
    """The expression has an operation no Taylor-model rule covers, or leaves its domain on the box."""


@dataclass(frozen=True)
class TaylorModel:
    """``g(w) in poly(w) + [lo, hi]`` for every ``w`` of the box."""

    poly: Polynomial
    lo: Rational
    hi: Rational

    @property
    def width(self) -> Rational:
        return self.hi - self.lo


@dataclass(frozen=True)
class TaylorRegion:
    """One region of the box: the choice made at each kink (instruction index, +1 or -1), the
    constraints ``c(w) >= 0`` that hold on it, and the Taylor models of the outputs there."""

    choices: tuple[tuple[int, int], ...]
    constraints: tuple[Polynomial, ...]
    outputs: tuple[TaylorModel, ...]


class _Undecided(Exception):
    def __init__(self, k: int):
        self.k = k


def _ivmul(a: tuple, b: tuple) -> tuple:
    p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    return min(p), max(p)


def _ivpow(a: tuple, k: int) -> tuple:
    lo, hi = a
    if k == 0:
        return rational(1), rational(1)
    if k % 2 == 1:
        return lo ** k, hi ** k
    m = max(abs(lo), abs(hi)) ** k
    return (rational(0) if lo <= 0 <= hi else min(abs(lo), abs(hi)) ** k), m


def _to_fraction_interval(lo: float, hi: float) -> tuple:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise TaylorModelError("an enclosure is not finite on the box (a function leaves its domain, or the box is "
                               "too large)")
    return rational(float(lo)), rational(float(hi))


class _Arithmetic:
    """Taylor-model operations on one box (``|w_i| <= box[i]``), truncated at ``order``."""

    def __init__(self, box: list[Rational], order: int, bits: int):
        self.n = len(box)
        self.box = box
        self.order = order
        self.grid = rational(1, 1 << bits)
        self._mono: dict = {}
        self._derivs: dict = {}

    # -- bounds ------------------------------------------------------------------------------
    def monomial_range(self, e) -> tuple:
        r = self._mono.get(e)
        if r is None:
            m = rational(1)
            for b, k in zip(self.box, e):
                if k:
                    m *= b ** k
            # The constant monomial is 1 exactly; other even monomials lie in [0, m], the rest in [-m, m].
            r = (m, m) if not any(e) else (rational(0), m) if all(k % 2 == 0 for k in e) else (-m, m)
            self._mono[e] = r
        return r

    def poly_range(self, p: Polynomial) -> tuple:
        lo = hi = rational(0)
        for e, c in p.terms.items():
            mlo, mhi = self.monomial_range(e)
            a, b = (c * mlo, c * mhi) if c >= 0 else (c * mhi, c * mlo)
            lo += a
            hi += b
        return lo, hi

    def range(self, t: TaylorModel) -> tuple:
        lo, hi = self.poly_range(t.poly)
        return lo + t.lo, hi + t.hi

    # -- construction --------------------------------------------------------------------------
    def constant(self, c) -> TaylorModel:
        c = rational(c)
        return self._rounded(Polynomial(self.n, {(0,) * self.n: c} if c else {}), rational(0), rational(0))

    def variable(self, i: int) -> TaylorModel:
        return TaylorModel(Polynomial.variable(self.n, i), rational(0), rational(0))

    def _rounded(self, p: Polynomial, lo: Rational, hi: Rational) -> TaylorModel:
        """Coefficients onto the ``2^-bits`` grid, the rounding moved into the remainder."""
        terms = {}
        for e, c in p.terms.items():
            r = rational(round(c / self.grid)) * self.grid
            if r != c:
                mlo, mhi = self.monomial_range(e)
                d = c - r
                a, b = (d * mlo, d * mhi) if d >= 0 else (d * mhi, d * mlo)
                lo += a
                hi += b
            if r:
                terms[e] = r
        return TaylorModel(Polynomial(self.n, terms), lo, hi)

    # -- arithmetic ----------------------------------------------------------------------------
    def add(self, a: TaylorModel, b: TaylorModel) -> TaylorModel:
        return TaylorModel(a.poly + b.poly, a.lo + b.lo, a.hi + b.hi)

    def neg(self, a: TaylorModel) -> TaylorModel:
        return TaylorModel(-a.poly, -a.hi, -a.lo)

    def scale(self, a: TaylorModel, c: Rational) -> TaylorModel:
        lo, hi = (a.lo * c, a.hi * c) if c >= 0 else (a.hi * c, a.lo * c)
        return self._rounded(a.poly.scale(c), lo, hi)

    def mul(self, a: TaylorModel, b: TaylorModel) -> TaylorModel:
        if a.poly.is_constant() and a.lo == a.hi == 0:
            return self.scale(b, rational(a.poly.terms.get((0,) * self.n, 0)))
        if b.poly.is_constant() and b.lo == b.hi == 0:
            return self.scale(a, rational(b.poly.terms.get((0,) * self.n, 0)))
        full = a.poly * b.poly
        keep = {e: c for e, c in full.terms.items() if sum(e) <= self.order}
        high = Polynomial(self.n, {e: c for e, c in full.terms.items() if sum(e) > self.order})
        lo, hi = self.poly_range(high)
        ra, rb = self.poly_range(a.poly), self.poly_range(b.poly)
        for x, y in ((ra, (b.lo, b.hi)), ((a.lo, a.hi), rb), ((a.lo, a.hi), (b.lo, b.hi))):
            p, q = _ivmul(x, y)
            lo += p
            hi += q
        return self._rounded(Polynomial(self.n, keep), lo, hi)

    def power(self, a: TaylorModel, k: int) -> TaylorModel:
        out = self.constant(1)
        for _ in range(k):
            out = self.mul(out, a)
        return out

    def _derivatives(self, op: int, g) -> IntervalFunction:
        key = (op, g if op == ca.OP_CONSTPOW else None)
        if key not in self._derivs:
            z = ca.SX.sym("z")
            expr = [_SMOOTH[op](z) if op != ca.OP_CONSTPOW else z ** g]
            for _ in range(self.order + 1):
                expr.append(ca.jacobian(expr[-1], z))
            # numpy's replay: 256 pieces of one variable gain little from the compiled one, and its
            # libm's last bits are those the remainders of the results already published rest on.
            self._derivs[key] = IntervalFunction(ca.Function("taylor_model_derivatives", [z], expr), engine="numpy")
        return self._derivs[key]

    def smooth(self, op: int, a: TaylorModel, exponent: float | None = None) -> TaylorModel:
        """``g(a)`` for a smooth univariate ``g`` (``z ** exponent`` for OP_CONSTPOW)."""
        derivs = self._derivatives(op, exponent)
        d = self.order
        c = a.poly.terms.get((0,) * self.n, rational(0))
        cf = rational(float(c))  # expand about a float, so the derivatives are evaluated at a point
        t = TaylorModel(a.poly - Polynomial(self.n, {(0,) * self.n: cf}), a.lo, a.hi)
        tlo, thi = self.range(t)
        # The Lagrange point lies between cf and cf + t: X must hold cf even when t's range does not hold 0
        # (a remainder interval away from zero).
        Xlo = round_down(float(cf + min(tlo, 0)))
        Xhi = round_up(float(cf + max(thi, 0)))
        at_c = derivs([Interval.point(np.array([float(cf)]))])
        # Over X, the hull of the enclosures on 256 pieces: the derivatives' natural interval extension is
        # loose on a wide X (CasADi's derivative of tanh repeats tanh), and one variable is cheap to split.
        edges = np.linspace(Xlo, Xhi, _PIECES + 1)
        pieces = derivs([Interval(round_down(edges[:-1]), round_up(edges[1:]))])
        over = [(float(np.min(p[0].lo)), float(np.max(p[0].hi))) for p in pieces]
        # The plain range of g over the argument: a valid model on its own.
        rlo, rhi = _to_fraction_interval(*over[0])
        if op in _RANGE:
            rlo, rhi = max(rlo, rational(_RANGE[op][0])), min(rhi, rational(_RANGE[op][1]))
        plain = TaylorModel(Polynomial(self.n, {}), rlo, rhi)
        out = TaylorModel(Polynomial(self.n, {}), rational(0), rational(0))
        M = max(abs(tlo), abs(thi))
        tk = self.constant(1)
        for k in range(d + 1):
            clo, chi = _to_fraction_interval(at_c[k][0].lo[0], at_c[k][0].hi[0])
            f = rational(math.factorial(k))
            q = (clo + chi) / 2 / f
            err = (chi - clo) / 2 / f * M ** k
            term = self.scale(tk, q)
            out = TaylorModel(out.poly + term.poly, out.lo + term.lo - err, out.hi + term.hi + err)
            if k < d:
                tk = self.mul(tk, t)
        glo, ghi = _to_fraction_interval(*over[d + 1])
        f = rational(math.factorial(d + 1))
        llo, lhi = _ivmul((glo / f, ghi / f), _ivpow((tlo, thi), d + 1))
        out = self._rounded(out.poly, out.lo + llo, out.hi + lhi)
        return out if out.width <= plain.width else plain


def _polynomial_exponent(p: TaylorModel, n: int) -> float:
    if not (p.poly.is_constant() and p.lo == p.hi == 0):
        raise TaylorModelError("a power with a non-constant exponent has no Taylor-model rule here")
    return float(p.poly.terms.get((0,) * n, 0))


def _replay(f: ca.Function, ar: _Arithmetic, choices: dict) -> tuple[list[Polynomial], list[TaylorModel]]:
    n = ar.n
    work: dict = {}
    out: list = [None] * f.nnz_out(0)
    constraints: list[Polynomial] = []

    def branch(k: int, diff: TaylorModel) -> int:
        """+1 if ``diff >= 0`` on this region, -1 if ``<= 0`` (a constraint is added when not known)."""
        lo, hi = ar.range(diff)
        if lo >= 0:
            return 1
        if hi <= 0:
            return -1
        if k not in choices:
            raise _Undecided(k)
        s = choices[k]
        # diff = p + r with r in [lo_r, hi_r]: diff >= 0 implies p + hi_r >= 0; diff <= 0 implies -p - lo_r >= 0.
        constraints.append(diff.poly + Polynomial(n, {(0,) * n: diff.hi} if diff.hi else {}) if s > 0 else
                           -diff.poly - Polynomial(n, {(0,) * n: diff.lo} if diff.lo else {}))
        return s

    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i = f.instruction_input(k)
        o = f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[o[0]] = ar.variable(i[1])
        elif op == ca.OP_OUTPUT:
            out[o[1]] = work[i[0]]
        elif op == ca.OP_CONST:
            v = float(f.instruction_constant(k))
            if not np.isfinite(v):
                raise TaylorModelError(f"the expression has a constant {v}")
            work[o[0]] = ar.constant(rational(v))
        elif op == ca.OP_ADD:
            work[o[0]] = ar.add(work[i[0]], work[i[1]])
        elif op == ca.OP_SUB:
            work[o[0]] = ar.add(work[i[0]], ar.neg(work[i[1]]))
        elif op == ca.OP_NEG:
            work[o[0]] = ar.neg(work[i[0]])
        elif op == ca.OP_MUL:
            work[o[0]] = ar.mul(work[i[0]], work[i[1]])
        elif op == ca.OP_TWICE:
            work[o[0]] = ar.scale(work[i[0]], rational(2))
        elif op == ca.OP_SQ:
            work[o[0]] = ar.mul(work[i[0]], work[i[0]])
        elif op == ca.OP_ASSIGN:
            work[o[0]] = work[i[0]]
        elif op == ca.OP_DIV:
            den = work[i[1]]
            if den.poly.is_constant() and den.lo == den.hi == 0 and den.poly.terms:
                work[o[0]] = ar.scale(work[i[0]], 1 / rational(den.poly.terms[(0,) * n]))
            else:
                work[o[0]] = ar.mul(work[i[0]], ar.smooth(ca.OP_INV, den))
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            v = _polynomial_exponent(work[i[1]], n)
            work[o[0]] = (ar.power(work[i[0]], int(v)) if v == int(v) and 0 <= v <= 64
                          else ar.smooth(ca.OP_CONSTPOW, work[i[0]], v))
        elif op in _SMOOTH:
            work[o[0]] = ar.smooth(op, work[i[0]])
        elif op == ca.OP_FABS:
            a = work[i[0]]
            work[o[0]] = a if branch(k, a) > 0 else ar.neg(a)
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            a, b = work[i[0]], work[i[1]]
            a_bigger = branch(k, ar.add(a, ar.neg(b))) > 0
            work[o[0]] = (b if a_bigger else a) if op == ca.OP_FMIN else (a if a_bigger else b)
        else:
            raise TaylorModelError(f"the operation '{_OP_NAMES.get(op, op)}' has no Taylor-model rule "
                                   "(discontinuous operations such as sign, comparisons and if_else are refused)")
    zero = TaylorModel(Polynomial(n, {}), rational(0), rational(0))
    return constraints, [zero if v is None else v for v in out]


def taylor_models(expr: ca.SX, variables: ca.SX, box, *, order: int = 3, bits: int = 60,
                  max_regions: int = 256) -> list[TaylorRegion]:
    """Taylor models of ``expr``'s entries in ``variables`` on ``|w_i| <= box[i]`` (``box``:
    rationals or floats, each taken exactly), one :class:`TaylorRegion` per combination of
    kink signs the box needs (one region for a smooth expression)."""
    box = [rational(b) for b in box]
    if len(box) != variables.numel() or min(box, default=1) <= 0:
        raise TaylorModelError(f"box: expected {variables.numel()} positive half-widths, got {len(box)}")
    f = ca.Function("taylor_model", [variables], [ca.densify(ca.SX(expr))])
    ar = _Arithmetic(box, order, bits)
    regions, pending = [], [{}]
    while pending:
        choices = pending.pop()
        try:
            constraints, outputs = _replay(f, ar, choices)
        except _Undecided as u:
            pending += [{**choices, u.k: 1}, {**choices, u.k: -1}]
            if len(regions) + len(pending) > max_regions:
                raise TaylorModelError(f"more than {max_regions} regions: the expression has too many kinks that "
                                       "change sign on the box") from None
            continue
        regions.append(TaylorRegion(choices=tuple(sorted(choices.items())), constraints=tuple(constraints),
                                    outputs=tuple(outputs)))
    return regions
