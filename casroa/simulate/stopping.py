"""Where a trajectory stops as converged: any set that can say so of points and of a CasADi state.

The simulators take a :class:`StoppingSet` and never ask how it was proven: the converged set
and every other certificate (:class:`casroa.certificates.Certificate`) are stopping sets, and so
is a union of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["StoppingSet", "UnionOfSets"]


class StoppingSet(Protocol):
    """``{x : expression(x) <= level}``; ``contains`` says the same of the rows of an array."""

    name: str
    level: float

    def expression(self, x): ...

    def contains(self, X) -> np.ndarray: ...


@dataclass(frozen=True, kw_only=True, eq=False)
class UnionOfSets:
    """The union of ``parts``: a trajectory that enters any of them stops there.
    ``expression(x) <= 1`` is ``min_k expression_k(x) / level_k <= 1``, in the order given (the
    compiled test is then the same for the same parts)."""

    parts: tuple
    name: str = "union"
    level: float = 1.0

    def contains(self, X) -> np.ndarray:
        out = self.parts[0].contains(X)
        for p in self.parts[1:]:
            out = out | p.contains(X)
        return out

    def expression(self, x):
        import casadi as ca

        first = self.parts[0]
        out = first.expression(x) / first.level
        for p in self.parts[1:]:
            out = ca.fmin(out, p.expression(x) / p.level)
        return out
