"""Plane geometry for slice boundaries."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from casroa.errors import ModelError

__all__ = ["convex_hull", "polygon_area", "validated_box"]


def validated_box(box) -> tuple[tuple[float, float], tuple[float, float]]:
    """``[[lo, hi], [lo, hi]]`` as floats, or an error saying what a box is."""
    try:
        out = tuple(tuple(float(v) for v in side) for side in box)
    except (TypeError, ValueError):
        raise ModelError(f"box must be [[lo, hi], [lo, hi]] of numbers, got {box!r}") from None
    if len(out) != 2 or any(len(side) != 2 or not side[0] < side[1] for side in out):
        raise ModelError(f"box must be [[lo, hi], [lo, hi]] with lo < hi, got {box!r}")
    return out


def polygon_area(vertices) -> float:
    """Area of a simple polygon (shoelace formula); vertices in order, not closed."""
    V = np.asarray(vertices, dtype=float)
    if V.shape[0] < 3:
        return 0.0
    x, y = V[:, 0], V[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def convex_hull(points) -> tuple[np.ndarray, float]:
    """Vertices (counter-clockwise) and area of the convex hull; empty and 0 when degenerate."""
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    if P.shape[0] < 3:
        return P[:0], 0.0
    try:
        hull = ConvexHull(P)
    except QhullError:  # all points collinear: the hull has no area
        return P[:0], 0.0
    return P[hull.vertices], float(hull.volume)  # in 2-D, qhull's "volume" is the area
