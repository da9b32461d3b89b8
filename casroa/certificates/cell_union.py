"""A union of proven boxes of initial states as a certificate's set: :class:`CellUnionV`.

The validated estimator (:mod:`casroa.roa.validated`) proves cells of a lattice one by one: every
initial state of a certified cell reaches a proven set, so the union of the cells lies in the
region of attraction as surely as a sublevel set does.  Where the cells span every state (a
2-state system's slice is its whole state space) the union is a full-state certificate, measured
by the volume estimator like any other.

The cells sit on a lattice: cell ``k`` is ``origin + h * [corner_k, corner_k + size_k]`` with
integer corners and power-of-two sizes in lattice units, the corners computed in floating point
exactly as the integration computed the boxes it proved (so the floats compared are the ones
proven).  A point is looked up by its lattice coordinates at each size (near a lattice line, in
the cells on both sides), then tested against the found cell's float corners, which alone
decide.  ``V`` is the cell's box norm inside a cell (at most 1) and infinity elsewhere, so
``{V <= 1}`` is the union; it has no compact CasADi expression, so simulators do not use it as a
stopping test.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np

__all__ = ["CellUnionV", "lattice_box"]


def lattice_box(origin, h: float, corners, sizes) -> tuple[np.ndarray, np.ndarray]:
    """Lattice cells as float boxes ``[lo, lo + side]``: ``lo = origin + corners h`` (rows), ``side =
    sizes h`` (a column).  The one formula of a cell's corners: the integration proves these boxes
    and the certificate tests points against them, so both must round alike."""
    return origin + np.asarray(corners) * h, np.asarray(sizes)[:, None] * h


@dataclass(frozen=True, kw_only=True, eq=False)
class CellUnionV:
    """Cells ``origin + h * [corners[k], corners[k] + sizes[k]]`` of the states ``indices`` (all
    of them: the union is a full-state set); ``centre``: where slice cuts pass through (x*)."""

    centre: np.ndarray
    indices: tuple[int, ...]
    origin: np.ndarray
    h: float
    corners: np.ndarray  # (K, d) integers
    sizes: np.ndarray  # (K,) integers, powers of two
    has_expression: ClassVar[bool] = False
    _lookup: dict = field(init=False, default_factory=dict, repr=False)  # size -> {corner: cell index}

    def __post_init__(self):
        if sorted(self.indices) != list(range(len(self.centre))):
            raise ValueError(f"cells over states {list(self.indices)} do not span all {len(self.centre)} states")
        for s in np.unique(self.sizes):
            rows = np.flatnonzero(self.sizes == s)
            self._lookup[int(s)] = {tuple(c): int(k) for c, k in zip(self.corners[rows].tolist(), rows)}

    @cached_property
    def _box(self) -> tuple[np.ndarray, np.ndarray]:
        return lattice_box(self.origin, self.h, self.corners, self.sizes)

    @property
    def lo(self) -> np.ndarray:
        """The cells' lower corners in the states ``indices`` (as the integration wrote them)."""
        return self._box[0]

    @property
    def hi(self) -> np.ndarray:
        return self._box[0] + self._box[1]

    def cell_of(self, X) -> np.ndarray:
        """The cell holding each row of ``X`` (its index), or -1."""
        Y = np.atleast_2d(np.asarray(X, dtype=float))[:, list(self.indices)]
        out = np.full(Y.shape[0], -1, dtype=np.int64)
        if not self._lookup:
            return out
        with np.errstate(invalid="ignore", over="ignore"):
            P = (Y - self.origin) / self.h
        # Beyond 2^52 lattice units no cell can hold a point (and the integer cast would overflow).
        finite = np.all(np.isfinite(P) & (np.abs(P) < 2.0 ** 52), axis=1)
        lo, hi = self.lo, self.hi
        d = Y.shape[1]
        for s, table in self._lookup.items():
            R = np.where(finite[:, None], P / s, 0.0)
            # The cell whose lattice box holds the point, and within a rounding of a lattice line the
            # one across it too (the boxes are closed); the float corners decide.
            below, above = np.floor(R - 1e-9).astype(np.int64) * s, np.floor(R + 1e-9).astype(np.int64) * s
            for pick in range(2 ** d):
                Q = np.where([(pick >> a) & 1 for a in range(d)], above, below)
                k = np.array([table.get(tuple(q), -1) for q in Q.tolist()], dtype=np.int64)
                found = np.flatnonzero((k >= 0) & finite & (out < 0))
                kk = k[found]
                holds = np.all((lo[kk] <= Y[found]) & (Y[found] <= hi[kk]), axis=1)  # the float corners proven
                out[found[holds]] = kk[holds]
        return out

    def values(self, X) -> np.ndarray:
        """The box norm of the holding cell (``<= 1``), infinity outside every cell."""
        Y = np.atleast_2d(np.asarray(X, dtype=float))[:, list(self.indices)]
        k = self.cell_of(X)
        out = np.full(Y.shape[0], np.inf)
        inside = k >= 0
        if inside.any():
            mid = 0.5 * (self.lo[k[inside]] + self.hi[k[inside]])
            half = 0.5 * self.sizes[k[inside], None] * self.h
            out[inside] = np.minimum(np.max(np.abs(Y[inside] - mid) / half, axis=1), 1.0)
        return out

    def expression(self, x):
        raise TypeError("a union of cells has no CasADi expression (has_expression is False): it cannot stop a "
                        "simulation")

    def slice_boundary(self, level: float, indices: tuple[int, int], n: int = 400) -> np.ndarray:
        return np.zeros((0, 2))  # drawn as cells by the validated estimator's own layer

    def slice_area(self, level: float, indices: tuple[int, int]) -> float:
        return self.volume(level)  # the cells span both states of the only slice

    def volume(self, level: float) -> float:
        """The union's volume (the cells do not overlap): exact up to the float corners."""
        if not level >= 1:
            return 0.0
        return float(np.sum((self.sizes * self.h) ** len(self.indices)))

    def export(self, state_names) -> dict:
        return {"form": "union of boxes origin + h * [corner, corner + size] in the states state_order",
                "state_order": [state_names[i] for i in self.indices] if state_names else list(self.indices),
                "origin": self.origin.tolist(), "h": self.h, "n_cells": int(self.sizes.size)}

    def describe(self, state_names) -> dict:
        return {"n_cells": int(self.sizes.size)}
