"""Kinks: where a Lipschitz closed loop is not smooth, and how its derivatives are written there.

CasADi differentiates ``fmin(a, b)`` as ``(a <= b) / ((a <= b) + (b <= a))`` times ``a'`` (and the
mirror for ``b``): right at every point, but over a box that meets the kink, interval arithmetic
divides ``[0, 1]`` by ``[0, 2]`` and returns no enclosure.  ``fmin(a, b) = (a + b - |a - b|) / 2``
and ``fmax(a, b) = (a + b + |a - b|) / 2`` are the same real functions, and the derivative CasADi
builds for ``|v|``, ``sign(v) v'``, evaluated on a box about the kink gives ``[-1, 1] v'``: an
interval Jacobian of the rewritten expression encloses Clarke's generalised one
(:func:`with_abs_kinks`).  Away from the kinks the loop is smooth: a box on which every kink's
argument (``v`` of ``|v|``, ``a - b`` of ``fmin``/``fmax``) keeps one strict sign
(:func:`kink_arguments`) may take the derivatives of every order.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["KINKS", "count_kinks", "kink_arguments", "with_abs_kinks"]

KINKS = (ca.OP_FABS, ca.OP_FMIN, ca.OP_FMAX)  # the operations whose sign splits a box into regions


def _replay(expr: ca.SX, x: ca.SX, rewrite: bool) -> tuple[ca.SX, list[ca.SX]]:
    """``expr``'s algorithm replayed on SX values: the expression (``fmin``/``fmax`` written with
    ``|.|`` when ``rewrite``) and every kink's argument."""
    f = ca.Function("kinks", [x], [expr])
    work: dict[int, ca.SX] = {}
    out = [ca.SX(0)] * expr.numel()
    arguments = []
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[o[0]] = x[i[1]]
        elif op == ca.OP_OUTPUT:
            out[o[1]] = work[i[0]]
        elif op == ca.OP_CONST:
            work[o[0]] = ca.SX(f.instruction_constant(k))
        elif op == ca.OP_FABS:
            arguments.append(work[i[0]])
            work[o[0]] = ca.fabs(work[i[0]])
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            a, b = work[i[0]], work[i[1]]
            arguments.append(a - b)
            if rewrite:
                gap = ca.fabs(a - b)
                work[o[0]] = 0.5 * (a + b - gap) if op == ca.OP_FMIN else 0.5 * (a + b + gap)
            else:
                work[o[0]] = ca.SX.binary(op, a, b)
        elif len(i) == 2:  # a binary operation (a unary one has one input)
            work[o[0]] = ca.SX.binary(op, work[i[0]], work[i[1]])
        else:
            work[o[0]] = ca.SX.unary(op, work[i[0]])
    return ca.reshape(ca.vertcat(*out), expr.shape[0], expr.shape[1]), arguments


def count_kinks(f: ca.Function) -> int:
    """How many of ``f``'s instructions are kinks (``|.|``, ``fmin``, ``fmax``)."""
    return sum(f.instruction_id(k) in KINKS for k in range(f.n_instructions()))


def _has_kinks(expr: ca.SX, x: ca.SX) -> bool:
    return count_kinks(ca.Function("kinks", [x], [expr])) > 0


def with_abs_kinks(expr: ca.SX, x: ca.SX) -> ca.SX:
    """``expr`` (a function of ``x``) with every ``fmin``/``fmax`` written with ``|.|``."""
    return _replay(expr, x, True)[0] if _has_kinks(expr, x) else expr


def kink_arguments(expr: ca.SX, x: ca.SX) -> ca.SX | None:
    """The arguments of ``expr``'s kinks as one column (None without kinks): where each keeps a strict
    sign over a box, ``expr`` is smooth on a neighbourhood of it."""
    if not _has_kinks(expr, x):
        return None
    return ca.vertcat(*_replay(expr, x, False)[1])
