"""Kinks written so that CasADi's derivatives of them enclose Clarke's generalised gradient.

CasADi differentiates ``fmin(a, b)`` as ``(a <= b) / ((a <= b) + (b <= a))`` times ``a'`` (and the
mirror for ``b``): right at every point, but over a box that meets the kink, interval arithmetic
divides ``[0, 1]`` by ``[0, 2]`` and returns no enclosure.  ``fmin(a, b) = (a + b - |a - b|) / 2``
and ``fmax(a, b) = (a + b + |a - b|) / 2`` are the same real functions, and the derivative CasADi
builds for ``|v|``, ``sign(v) v'``, evaluated on a box about the kink gives ``[-1, 1] v'``: an
interval Jacobian of the rewritten expression encloses the generalised one, as the proofs of
:mod:`casroa.interval.flow` need.  Everything else is replayed as it is.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["with_abs_kinks"]


def with_abs_kinks(expr: ca.SX, x: ca.SX) -> ca.SX:
    """``expr`` (a function of ``x``) with every ``fmin``/``fmax`` written with ``|.|``."""
    f = ca.Function("kinks", [x], [expr])
    ops = {f.instruction_id(k) for k in range(f.n_instructions())}
    if not ops & {ca.OP_FMIN, ca.OP_FMAX}:
        return expr
    work: dict[int, ca.SX] = {}
    out = [ca.SX(0)] * expr.numel()
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[o[0]] = x[i[1]]
        elif op == ca.OP_OUTPUT:
            out[o[1]] = work[i[0]]
        elif op == ca.OP_CONST:
            work[o[0]] = ca.SX(f.instruction_constant(k))
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            a, b = work[i[0]], work[i[1]]
            gap = ca.fabs(a - b)
            work[o[0]] = 0.5 * (a + b - gap) if op == ca.OP_FMIN else 0.5 * (a + b + gap)
        elif len(i) == 2:  # a binary operation (a unary one has one input)
            work[o[0]] = ca.SX.binary(op, work[i[0]], work[i[1]])
        else:
            work[o[0]] = ca.SX.unary(op, work[i[0]])
    return ca.reshape(ca.vertcat(*out), expr.shape[0], expr.shape[1])
