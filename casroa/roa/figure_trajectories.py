"""The few trajectories a ROA figure shows: chosen from an estimate's converged points and
simulated here, so that plotting only draws what it is given."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from casroa.simulate.settings import Outcome, SimulationSettings
from casroa.simulate.trajectory import simulate_trajectory

__all__ = ["FigureTrajectory", "figure_points", "figure_trajectories"]


@dataclass(frozen=True, kw_only=True, eq=False)
class FigureTrajectory:
    """A trajectory in slice coordinates, with the slice velocity at ``arrows_at``."""

    xy: np.ndarray
    arrows_at: np.ndarray
    velocity: np.ndarray


def figure_points(results: Sequence):
    """The estimate whose simulated points a figure shows (sampling, else rays, else grid, else the
    volume estimator's samples of a 2-state system), at
    most about 2000 of them: ``(name, points, outcomes)``, or None."""
    by_name = {r.name: r for r in results}
    src = by_name.get("sampling") or by_name.get("rays") or by_name.get("grid")
    vol = by_name.get("volume")
    if src is not None:
        name, P, O = src.name, src.points, src.outcomes
    elif vol is not None and vol.points.shape[1] == 2 and vol.slice_indices is not None:
        name, P, O = "volume", vol.points[:, list(vol.slice_indices)], vol.outcomes  # 2 states: all in the slice
    else:
        return None
    if P.shape[0] > 2000:
        P, O = P[:: P.shape[0] // 2000 + 1], O[:: O.shape[0] // 2000 + 1]
    return name, P, O


def _pick_starts(points: np.ndarray, outcomes: np.ndarray, n: int) -> np.ndarray:
    conv = points[outcomes == Outcome.CONVERGED]
    if n <= 0 or conv.size == 0:
        return conv[:0]
    # Spread the starts around the centre: one per angular sector, the farthest in it.
    c = conv.mean(axis=0)
    ang = np.arctan2(*(conv - c).T[::-1])
    picks = []
    for k in range(n):
        lo, hi = -np.pi + 2 * np.pi * k / n, -np.pi + 2 * np.pi * (k + 1) / n
        sel = np.flatnonzero((ang >= lo) & (ang < hi))
        if sel.size:
            picks.append(sel[np.argmax(np.linalg.norm(conv[sel] - c, axis=1))])
    return conv[picks]


def figure_trajectories(variant, results: Sequence, settings: SimulationSettings, n: int) -> list[FigureTrajectory]:
    """Up to ``n`` converged starts spread around the slice, each simulated until it enters the
    converged set, with the velocity at 12 points along it."""
    shown = figure_points(results)
    if shown is None or n <= 0:
        return []
    _, P, O = shown
    sl = variant.slice
    f_cl = variant.closed_loop.function()
    out = []
    for start in _pick_starts(P, O, n):
        _, X = simulate_trajectory(variant.closed_loop, sl.lift(start)[0], settings, variant.converged_set)
        k = np.linspace(0, len(X) - 1, 12).astype(int)
        V = np.asarray(f_cl(X[k].T)).T
        idx = list(sl.indices)
        out.append(FigureTrajectory(xy=X[:, idx], arrows_at=X[k][:, idx], velocity=V[:, idx]))
    return out
