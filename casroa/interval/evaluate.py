"""A CasADi SX function evaluated on intervals, by replaying its algorithm.

As ``casroa/poly`` replays the instructions on monomials and ``casroa/compiled``
on C statements, :class:`IntervalFunction` replays them on
:class:`~casroa.interval.arithmetic.Interval` values, vectorised over boxes: each
input entry is an interval array of shape ``(N,)`` and each output entry comes
back as one.  The result encloses the range of the function over each box (the
natural interval extension; it can be wide, never wrong).  An operation without
an interval rule raises :class:`UnsupportedIntervalOperation` naming it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.special

from casroa.errors import CasroaError
from casroa.interval.arithmetic import Interval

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
    ``floor``, ``ceil``), from the operations of ``f``'s algorithm."""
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
}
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
    """Enclosures of ``f``'s outputs over boxes (see the module docstring)."""

    def __init__(self, f: ca.Function):
        if not f.is_a("SXFunction"):
            raise UnsupportedIntervalOperation(f"'{f.name()}' is not an SX function")
        self.name = f.name()
        self.n_in = [f.nnz_in(i) for i in range(f.n_in())]
        self.n_out = [f.nnz_out(i) for i in range(f.n_out())]
        self._program = []
        for k in range(f.n_instructions()):
            op = f.instruction_id(k)
            if op not in (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_POW, ca.OP_CONSTPOW) \
                    and op not in _BINARY and op not in _UNARY:
                raise UnsupportedIntervalOperation(
                    f"'{self.name}' uses the operation '{_OP_NAMES.get(op, op)}', which has no interval rule")
            const = float(f.instruction_constant(k)) if op == ca.OP_CONST else None
            self._program.append((op, f.instruction_input(k), f.instruction_output(k), const))

    def __call__(self, *inputs: list[Interval]) -> list[list[Interval]]:
        """``inputs[i][j]``: the interval of nonzero ``j`` of input ``i``; returns the same shape."""
        shape = np.broadcast_shapes(*[np.shape(b) for arg in inputs for iv in arg for b in (iv.lo, iv.hi)])
        zero = Interval.point(np.zeros(shape))
        work: dict[int, Interval] = {}
        out = [[zero] * n for n in self.n_out]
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
                work[o[0]] = _BINARY[op](work[i[0]], work[i[1]])
            else:
                work[o[0]] = _UNARY[op](work[i[0]])
        return out

    def boxes(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For a function of one vector input: ``lo, hi`` of shape ``(N, n_in)`` -> ``(N, n_out)``."""
        lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
        res = self([Interval(lo[:, j], hi[:, j]) for j in range(lo.shape[1])])[0]
        return np.column_stack([r.lo for r in res]), np.column_stack([r.hi for r in res])
