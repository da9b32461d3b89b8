"""An SX algorithm replayed on intervals level by level: every operation of one kind whose arguments
are ready is one numpy call on a ``(k, N)`` array, instead of ``k`` calls on ``(N,)`` arrays.

The interval Jacobian of a closed loop with a network inside is thousands of instructions, each
a few numpy calls on a few hundred boxes: the calls' overhead, not the arithmetic, was the cost
(most of a learned loop's robust certificate).  Grouped by dependency level, the same rules run on
the same numbers: ``+ - * /``, ``sqrt``, ``nextafter``, ``min`` and ``max`` are exact or correctly
rounded elementwise, so every bit is the one the per-instruction replay gives.  The elementary
functions (``tanh``, ``exp``, ``sin``, ...) come from numpy's SIMD kernels, whose last bit may
depend on an element's place in a vector, so they run row by row on fresh 1-D arrays, as the
per-instruction replay calls them.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.interval.arithmetic import Interval

__all__ = ["LevelPlan", "run_levels"]

# Operations applied to a whole (k, N) group at once: elementwise and exactly rounded.
_GROUPED = frozenset({ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_FMIN, ca.OP_FMAX, ca.OP_LT, ca.OP_LE,
                      ca.OP_EQ, ca.OP_NE, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO, ca.OP_ASSIGN, ca.OP_NEG,
                      ca.OP_TWICE, ca.OP_SQ, ca.OP_INV, ca.OP_SQRT, ca.OP_FABS, ca.OP_SIGN, ca.OP_NOT,
                      ca.OP_FLOOR, ca.OP_CEIL})
_CHUNK = 2048  # boxes per pass: the value table is (instructions x chunk) intervals


@dataclass(frozen=True)
class _Step:
    op: int
    outs: np.ndarray  # value ids written
    args: tuple[np.ndarray, ...]  # value ids read, one array per operand
    scalars: np.ndarray | None = None  # products by a constant of the graph: the constants (k, 1)


@dataclass(frozen=True)
class LevelPlan:
    """The program as groups: ``inputs`` ``(value id, input, nonzero)``, ``constants`` ``(ids,
    values)``, ``steps`` in dependency order, ``outputs`` ``(output, nonzero, value id)``."""

    n_values: int
    inputs: tuple[tuple[int, int, int], ...]
    constants: tuple[np.ndarray, np.ndarray]
    steps: tuple[_Step, ...]
    outputs: tuple[tuple[int, int, int], ...]

    @classmethod
    def of(cls, program, *, binary: frozenset) -> LevelPlan:
        """``program``: ``(op, inputs, outputs, constant)`` per instruction (work slots reused), as
        :class:`~casroa.interval.evaluate.IntervalFunction` holds it; ``binary``: the operations
        that read two arguments (the rest read one)."""
        writer: dict[int, int] = {}  # work slot -> value id now in it
        level: list[int] = []
        scalar: dict[int, float] = {}  # value id -> its finite non-zero constant
        inputs, const_ids, const_vals, outputs = [], [], [], []
        groups: dict[tuple, list] = {}
        for k, (op, i, o, const) in enumerate(program):
            if op == ca.OP_OUTPUT:
                outputs.append((o[0], o[1], writer[i[0]]))
                level.append(0)
                continue
            if op == ca.OP_INPUT:
                inputs.append((k, i[0], i[1]))
                level.append(0)
            elif op == ca.OP_CONST:
                const_ids.append(k)
                const_vals.append(const)
                level.append(0)
                if const != 0 and np.isfinite(const):
                    scalar[k] = const
            else:
                args = tuple(writer[s] for s in i[:2 if op in binary else 1])
                level.append(1 + max(level[a] for a in args))
                if op == ca.OP_MUL and any(a in scalar for a in args):
                    c, other = (scalar[args[0]], args[1]) if args[0] in scalar else (scalar[args[1]], args[0])
                    groups.setdefault((level[k], "scaled"), []).append((k, (other,), c))
                elif op in _GROUPED:
                    groups.setdefault((level[k], op), []).append((k, args, None))
                else:  # elementary functions, powers, atan2: row by row
                    groups.setdefault((level[k], op, k), []).append((k, args, None))
            writer[o[0]] = k
        steps = []
        for key in sorted(groups, key=lambda key: (key[0], str(key[1:]))):
            rows = groups[key]
            outs = np.array([r[0] for r in rows])
            args = tuple(np.array([r[1][j] for r in rows]) for j in range(len(rows[0][1])))
            scalars = np.array([[r[2]] for r in rows]) if key[1] == "scaled" else None
            steps.append(_Step(op=ca.OP_MUL if scalars is not None else key[1], outs=outs, args=args,
                               scalars=scalars))
        return cls(n_values=len(program), inputs=tuple(inputs),
                   constants=(np.array(const_ids, dtype=int), np.array(const_vals, dtype=float)),
                   steps=tuple(steps), outputs=tuple(outputs))


def run_levels(plan: LevelPlan, inputs, n: int, binary: dict, unary: dict, power, cuts: dict, n_out: list[int]):
    """The outputs (``n_out[i]`` intervals of shape ``(n,)`` per output) and the cut mask, for
    inputs of shape ``(n,)`` each; the rules are the per-instruction replay's own."""
    if n > _CHUNK:
        parts = [run_levels(plan, [[Interval(iv.lo[s:s + _CHUNK], iv.hi[s:s + _CHUNK]) for iv in arg]
                                   for arg in inputs], min(_CHUNK, n - s), binary, unary, power, cuts, n_out)
                 for s in range(0, n, _CHUNK)]
        outs = [[Interval(np.concatenate([p[0][i][j].lo for p in parts]), np.concatenate([p[0][i][j].hi for p in parts]))
                 for j in range(m)] for i, m in enumerate(n_out)]
        return outs, np.concatenate([p[1] for p in parts])
    lo = np.empty((plan.n_values, n))
    hi = np.empty((plan.n_values, n))
    for k, i, j in plan.inputs:
        lo[k], hi[k] = inputs[i][j].lo, inputs[i][j].hi
    ids, vals = plan.constants
    lo[ids] = vals[:, None]
    hi[ids] = vals[:, None]
    cut = np.zeros(n, dtype=bool)
    for step in plan.steps:
        if step.scalars is not None or step.op in _GROUPED:
            a = Interval(lo[step.args[0]], hi[step.args[0]])
        if step.scalars is not None:
            r = a.scaled(step.scalars)
        elif step.op in _GROUPED:
            r = binary[step.op](a, Interval(lo[step.args[1]], hi[step.args[1]])) if len(step.args) == 2 \
                else unary[step.op](a)
        else:  # one instruction, on fresh 1-D arrays
            x = Interval(np.array(lo[step.args[0][0]]), np.array(hi[step.args[0][0]]))
            if len(step.args) == 2:
                y = Interval(np.array(lo[step.args[1][0]]), np.array(hi[step.args[1][0]]))
                if step.op in cuts:
                    cut = cut | cuts[step.op](x, y)
                r = power(x, y) if step.op in (ca.OP_POW, ca.OP_CONSTPOW) else binary[step.op](x, y)
            else:
                r = unary[step.op](x)
            r = Interval(np.broadcast_to(r.lo, (n,))[None, :], np.broadcast_to(r.hi, (n,))[None, :])
        lo[step.outs] = r.lo
        hi[step.outs] = r.hi
    zero = Interval.point(np.zeros(n))
    out = [[zero] * m for m in n_out]
    for i, j, k in plan.outputs:
        out[i][j] = Interval(lo[k].copy(), hi[k].copy())
    return out, cut
