"""A CasADi SX function evaluated on intervals, by replaying its algorithm.

As ``casroa/poly`` replays the instructions on monomials and ``casroa/compiled``
on C statements, :class:`IntervalFunction` replays them on
:class:`~casroa.interval.arithmetic.Interval` values, vectorised over boxes: each
input entry is an interval array of shape ``(N,)`` and each output entry comes
back as one.  The result encloses the range of the function over each box (the
natural interval extension; it can be wide, never wrong).  An operation without
an interval rule raises :class:`UnsupportedIntervalOperation` naming it.

``atan2`` is smooth except on its cut ``{x <= 0, y = 0}``, where it jumps by 2 pi: its
enclosure there is the whole ``[-pi, pi]``, but a Jacobian CasADi builds for it misses the jump,
so a proof that rests on derivatives must keep to boxes :meth:`IntervalFunction.off_cuts` accepts.
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np
import scipy.special

from casroa.errors import CasroaError
from casroa.interval.arithmetic import Interval
from casroa.interval.compiled import compile_program
from casroa.interval.levels import LevelPlan, run_levels

__all__ = ["DISCONTINUOUS", "IntervalFunction", "NONSMOOTH", "UnsupportedIntervalOperation", "smoothness"]

_OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}


# What the proofs may assume of an expression (CasADi differentiates these as if they were smooth:
# sign' = 0, |x|' = sign(x) with no kink, if_else' ignores the jump).
DISCONTINUOUS = frozenset({ca.OP_SIGN, ca.OP_FLOOR, ca.OP_CEIL, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_NOT,
                           ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO})
NONSMOOTH = frozenset({ca.OP_FABS, ca.OP_FMIN, ca.OP_FMAX}) | DISCONTINUOUS  # Lipschitz at best


def smoothness(f: ca.Function) -> str:
    """``"smooth"`` (every operation infinitely differentiable where defined), ``"lipschitz"``
    (kinks: ``|x|``, ``fmin``, ``fmax``) or ``"discontinuous"`` (``sign``, comparisons, ``if_else``,
    ``floor``, ``ceil``), from the operations of ``f``'s algorithm.  ``atan2`` counts as smooth:
    it is, off its cut (see :meth:`IntervalFunction.off_cuts`)."""
    ops = {f.instruction_id(k) for k in range(f.n_instructions())}
    if ops & DISCONTINUOUS:
        return "discontinuous"
    return "lipschitz" if ops & NONSMOOTH else "smooth"


class UnsupportedIntervalOperation(CasroaError, ValueError):
    """The expression uses an operation that has no interval rule here."""


_BINARY = {
    ca.OP_ADD: lambda a, b: a + b,
    ca.OP_SUB: lambda a, b: a - b,
    ca.OP_MUL: lambda a, b: a * b,
    ca.OP_DIV: lambda a, b: a / b,
    ca.OP_FMIN: Interval.fmin,
    ca.OP_FMAX: Interval.fmax,
    ca.OP_LT: Interval.lt,
    ca.OP_LE: Interval.le,
    ca.OP_EQ: Interval.eq,
    ca.OP_NE: lambda a, b: a.eq(b).logical_not(),
    ca.OP_AND: lambda a, b: a.logical_not().logical_not() * b.logical_not().logical_not(),
    ca.OP_OR: lambda a, b: (a.logical_not() * b.logical_not()).logical_not(),
    ca.OP_IF_ELSE_ZERO: Interval.if_else_zero,
    ca.OP_ATAN2: Interval.atan2,
}


def _atan2_cut(y: Interval, x: Interval):
    """The box meets atan2's cut, or has no enclosure to tell (a NaN bound)."""
    nan = np.isnan(y.lo) | np.isnan(y.hi) | np.isnan(x.lo) | np.isnan(x.hi)
    return y.atan2_cut(x) | nan


# Operations smooth except across a cut, and the test of whether their arguments' box meets it.
_CUTS = {ca.OP_ATAN2: _atan2_cut}
_UNARY = {
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_NEG: Interval.__neg__,
    ca.OP_TWICE: Interval.twice,
    ca.OP_SQ: Interval.sq,
    ca.OP_INV: Interval.inv,
    ca.OP_SQRT: Interval.sqrt,
    ca.OP_FABS: Interval.abs,
    ca.OP_SIGN: Interval.sign,
    ca.OP_NOT: Interval.logical_not,
    ca.OP_EXP: Interval.exp,
    ca.OP_LOG: Interval.log,
    ca.OP_SIN: Interval.sin,
    ca.OP_COS: Interval.cos,
    ca.OP_TAN: Interval.tan,
    ca.OP_TANH: Interval.tanh,
    ca.OP_ATAN: Interval.atan,
    ca.OP_ERF: lambda a: a.monotone(scipy.special.erf, clip=(-1.0, 1.0)),
    ca.OP_ERFINV: lambda a: a.monotone(scipy.special.erfinv),
    ca.OP_FLOOR: lambda a: Interval(np.floor(a.lo), np.floor(a.hi)),
    ca.OP_CEIL: lambda a: Interval(np.ceil(a.lo), np.ceil(a.hi)),
}


def _power(base: Interval, e: Interval) -> Interval:
    """``base ** e`` for a constant exponent: integer powers by squaring, others as exp(e log base)."""
    if np.all(e.lo == e.hi):
        v = float(np.ravel(e.lo)[0])
        if np.all(e.lo == v):
            if v == int(v) and 0 <= v <= 64:
                return base.power(int(v))
            if v == 0.5:
                return base.sqrt()
    return (e * base.log()).exp()


class IntervalFunction:
    """Enclosures of ``f``'s outputs over boxes (see the module docstring).  ``engine``: rows of
    boxes run in the compiled interpreter where it can (``"auto"``) or always in numpy (``"numpy"``)."""

    def __init__(self, f: ca.Function, *, engine: str = "auto"):
        if engine not in ("auto", "numpy"):
            raise ValueError(f"engine: expected 'auto' or 'numpy', got {engine!r}")
        self.engine = engine
        if not f.is_a("SXFunction"):
            raise UnsupportedIntervalOperation(f"'{f.name()}' is not an SX function")
        # Identical subexpressions built apart share one node (the validated flow's Lie derivatives
        # and their Jacobians repeat f' f: 5,778 instructions become 2,102 on the planar quadrotor).
        # Sound as any rewrite that is exactly equal is; merging identical nodes also keeps the bits.
        sx_in = f.sx_in()
        f = ca.Function(f.name(), sx_in, ca.cse(f.call(sx_in)), f.name_in(), f.name_out())
        self.name = f.name()
        self.n_in = [f.nnz_in(i) for i in range(f.n_in())]
        self.n_out = [f.nnz_out(i) for i in range(f.n_out())]
        self._program = []
        self._plan = None  # built on the first call on a row of boxes
        self._compiled = False  # the C interpreter's form (casroa.interval.compiled), None if it has none
        self.has_cuts = False  # an operation with a cut (atan2): see off_cuts
        for k in range(f.n_instructions()):
            op = f.instruction_id(k)
            if op not in (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_POW, ca.OP_CONSTPOW) \
                    and op not in _BINARY and op not in _UNARY:
                raise UnsupportedIntervalOperation(
                    f"'{self.name}' uses the operation '{_OP_NAMES.get(op, op)}', which has no interval rule")
            self.has_cuts |= op in _CUTS
            const = float(f.instruction_constant(k)) if op == ca.OP_CONST else None
            self._program.append((op, f.instruction_input(k), f.instruction_output(k), const))

    def __call__(self, *inputs: list[Interval]) -> list[list[Interval]]:
        """``inputs[i][j]``: the interval of nonzero ``j`` of input ``i``; returns the same shape."""
        return self._run(inputs)[0]

    def _run(self, inputs) -> tuple[list[list[Interval]], np.ndarray]:
        """The outputs, and where (per box) some operation's arguments met its cut."""
        shape = np.broadcast_shapes(*[np.shape(b) for arg in inputs for iv in arg for b in (iv.lo, iv.hi)])
        if len(shape) == 1 and shape[0] > 0 and self.compiled:  # boxes in a row, in C (casroa.interval.compiled)
            return self._compiled(inputs, shape[0]), np.zeros(shape[0], dtype=bool)
        if len(shape) == 1 and shape[0] > 0:  # boxes in a row: the same rules, level by level (casroa.interval.levels)
            if self._plan is None:
                self._plan = LevelPlan.of(self._program, binary=frozenset(_BINARY) | {ca.OP_POW, ca.OP_CONSTPOW})
            return run_levels(self._plan, inputs, shape[0], _BINARY, _UNARY, _power, _CUTS, self.n_out)
        # Any other shape (a point, boxes in a grid): the reference replay, one instruction at a time.
        return self._run_instructions(inputs, shape)

    @property
    def n_instructions(self) -> int:
        """The instructions every box runs through (after merging identical subexpressions): what a
        box costs."""
        return len(self._program)

    @property
    def compiled(self) -> bool:
        """Whether rows of boxes run in the compiled interpreter: every operation has a C rule there,
        a C compiler was found, and neither ``engine`` nor ``$CASROA_INTERVAL_ENGINE`` is ``numpy``."""
        if self._compiled is False:
            use = self.engine != "numpy" and os.environ.get("CASROA_INTERVAL_ENGINE", "auto") != "numpy"
            self._compiled = compile_program(self._program, self.n_in, self.n_out) if use else None
        return self._compiled is not None

    def _run_instructions(self, inputs, shape) -> tuple[list[list[Interval]], np.ndarray]:
        zero = Interval.point(np.zeros(shape))
        work: dict[int, Interval] = {}
        out = [[zero] * n for n in self.n_out]
        cut = np.zeros(shape, dtype=bool)
        for op, i, o, const in self._program:
            if op == ca.OP_INPUT:
                work[o[0]] = inputs[i[0]][i[1]]
            elif op == ca.OP_OUTPUT:
                out[o[0]][o[1]] = work[i[0]]
            elif op == ca.OP_CONST:
                work[o[0]] = Interval.point(np.full(shape, const))
            elif op in (ca.OP_POW, ca.OP_CONSTPOW):
                work[o[0]] = _power(work[i[0]], work[i[1]])
            elif op in _BINARY:
                if op in _CUTS:
                    cut = cut | _CUTS[op](work[i[0]], work[i[1]])
                work[o[0]] = _BINARY[op](work[i[0]], work[i[1]])
            else:
                work[o[0]] = _UNARY[op](work[i[0]])
        return out, cut

    def off_cuts(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """For a function of one vector input: per box (rows of ``lo``, ``hi``), True when no
        operation with a cut (atan2) may meet it there, so the function is smooth over the box
        wherever its other operations are; False also where a bound is NaN."""
        lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
        nan = np.isnan(lo).any(axis=1) | np.isnan(hi).any(axis=1)
        if not self.has_cuts:
            return ~nan
        _, cut = self._run([[Interval(lo[:, j], hi[:, j]) for j in range(lo.shape[1])]])
        return ~(np.broadcast_to(cut, nan.shape) | nan)

    def boxes(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For a function of one vector input: ``lo, hi`` of shape ``(N, n_in)`` -> ``(N, n_out)``."""
        lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
        a, b = self.stacked(lo, hi)
        return a[:, :self.n_out[0]], b[:, :self.n_out[0]]

    def stacked(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Boxes of every input side by side: ``lo, hi`` of shape ``(N, sum(n_in))`` (input 0's nonzeros
        first) -> ``(N, sum(n_out))``, the outputs side by side."""
        if lo.shape[0] > 0 and self.compiled:  # straight into the interpreter's layout
            a, b = self._compiled.rows_of_boxes(lo.T, hi.T)
            total = sum(self.n_out)
            return a[:total].T, b[:total].T
        offsets = np.concatenate([[0], np.cumsum(self.n_in)]).astype(int)
        res = self(*[[Interval(lo[:, j], hi[:, j]) for j in range(offsets[k], offsets[k + 1])]
                     for k in range(len(self.n_in))])
        flat = [r for out in res for r in out]
        return np.column_stack([r.lo for r in flat]), np.column_stack([r.hi for r in flat])
