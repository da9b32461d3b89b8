"""Quadtree grid classification of a 2-D slice, with area bounds.

Cells are classified by their four corners.  A cell whose corners disagree
(some converged, some not) is split in four, down to ``max_depth`` levels, so
the work grows with the boundary's length rather than the area.  The area
lower bound is the cells whose corners all converged; the upper bound adds the
finest mixed cells.  Like any sampling method it can miss features smaller than
the initial cells whose corners all agree.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.errors import InvalidSetting
from casroa.roa.checkpoint import PointCheckpoint
from casroa.progress import ProgressHook, advance_fn
from casroa.roa.slice import Slice2D
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome, count_outcomes, step_summary

__all__ = ["GridSettings", "GridResult", "estimate_grid", "CLIPPED"]

CLIPPED = -1  # a corner outside clip_radius: not simulated, counted as outside


@dataclass(frozen=True, kw_only=True)
class GridSettings:
    """A square of half-width ``half_width`` around x*, ``initial_cells`` per side,
    refined ``max_depth`` times where corners disagree; points farther than
    ``clip_radius`` from x* (if set) count as outside, so the result can be compared
    with ``rays`` of the same max radius.

    Parameters
    ----------
    half_width : float
        Half the side of the square, around x*, in the slice's units.
    initial_cells : int
        Cells per side before any refinement (at most 4096).
    max_depth : int
        Times a cell whose corners disagree is split in four (the finest cell is
        ``2 half_width / (initial_cells 2^max_depth)``).
    clip_radius : float
        Points farther than this from x* count as outside (to compare with rays of the same
        max radius); absent: none.
    """

    half_width: float = 400.0
    initial_cells: int = 16
    max_depth: int = 5
    clip_radius: float | None = 400.0

    def __post_init__(self):
        if not self.half_width > 0:
            raise InvalidSetting("half_width", "> 0", self.half_width)
        if not (isinstance(self.initial_cells, int) and 1 <= self.initial_cells <= 4096):
            # 4096^2 corners (16.8 million trajectories) before refining: more would not fit in memory
            raise InvalidSetting("initial_cells", "an integer in [1, 4096]", self.initial_cells)
        if not (isinstance(self.max_depth, int) and 0 <= self.max_depth <= 16):
            raise InvalidSetting("max_depth", "an integer in [0, 16]", self.max_depth)
        if self.clip_radius is not None and not self.clip_radius > 0:
            raise InvalidSetting("clip_radius", "> 0 or absent", self.clip_radius)

    @property
    def finest_cell(self) -> float:
        return 2 * self.half_width / (self.initial_cells * 2**self.max_depth)


@dataclass(frozen=True, kw_only=True, eq=False)
class GridResult:
    """Leaf cells as rows ``(x_lo, y_lo, size, n_converged_corners)`` in slice
    coordinates, the simulated corner points and outcomes, and the area estimate
    (inside cells plus the converged-corner fraction of mixed cells) with bounds."""

    settings: GridSettings
    slice: Slice2D
    cells: np.ndarray
    points: np.ndarray
    outcomes: np.ndarray
    steps: np.ndarray
    area: float
    area_lower: float
    area_upper: float
    wall_time: float

    name = "grid"

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes(self.outcomes)

    def summary(self) -> dict:
        mixed = (self.cells[:, 3] > 0) & (self.cells[:, 3] < 4)
        return {
            "area": self.area,
            "area_lower": self.area_lower,
            "area_upper": self.area_upper,
            "counts": self.counts,
            "n_simulated": int(self.points.shape[0]),
            "n_boundary_cells": int(mixed.sum()),
            "steps_per_trajectory": step_summary(self.steps),
            "finest_cell": self.settings.finest_cell,
            "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def estimate_grid(simulator: BatchSimulator, slice_: Slice2D, settings: GridSettings = GridSettings(), *,
                  progress: ProgressHook | None = None, checkpoint: PointCheckpoint | None = None,
                  tile_size: int = 2048) -> GridResult:
    """Classify the slice on a quadtree refined along the boundary.

    The corners of each refinement level are simulated in tiles of ``tile_size``
    points; with a ``checkpoint`` every finished tile is saved, and points already
    in it are not simulated again (so a run interrupted at any tile resumes there).
    """
    t0 = time.perf_counter()
    s = settings
    unit = 2**s.max_depth  # fine lattice units per initial cell
    n_fine = s.initial_cells * unit
    h = 2 * s.half_width / n_fine
    origin = slice_.centre2 - s.half_width
    if progress is not None:
        progress.plan(None, "grid")
    adv = advance_fn(progress)
    # lattice point -> (outcome code, steps taken)
    known: dict[tuple[int, int], tuple[int, int]] = {} if checkpoint is None else checkpoint.load()
    visited: list[tuple[int, int]] = []  # in the order a fresh run would simulate them

    def classify(corners: set[tuple[int, int]]) -> None:
        ordered = sorted(corners - set(visited))
        visited.extend(ordered)
        new = np.array([c for c in ordered if c not in known], dtype=np.int64).reshape(-1, 2)
        for a in range(0, len(new), tile_size):
            tile = new[a:a + tile_size]
            P = origin + tile * h
            code = np.full(len(tile), CLIPPED, dtype=np.int8)
            steps = np.zeros(len(tile), dtype=np.int64)
            inside = np.ones(len(tile), bool) if s.clip_radius is None else \
                np.linalg.norm(P - slice_.centre2, axis=1) <= s.clip_radius
            if inside.any():
                res = simulator.run(slice_.lift(P[inside]), progress=adv)
                code[inside], steps[inside] = res.outcome, res.steps
            known.update(zip(map(tuple, tile.tolist()), zip(code.tolist(), steps.tolist())))
            if checkpoint is not None:
                checkpoint.save(known)

    g = np.arange(s.initial_cells) * unit
    cells = [(int(i), int(j), unit) for i in g for j in g]
    leaves = []
    while cells:
        corners = {(i + di, j + dj) for i, j, sz in cells for di in (0, sz) for dj in (0, sz)}
        classify(corners)
        split = []
        for i, j, sz in cells:
            n_conv = sum(known[(i + di, j + dj)][0] == Outcome.CONVERGED for di in (0, sz) for dj in (0, sz))
            if 0 < n_conv < 4 and sz > 1:
                half = sz // 2
                split += [(i + di, j + dj, half) for di in (0, half) for dj in (0, half)]
            else:
                leaves.append((i, j, sz, n_conv))
        cells = split
    L = np.array(leaves, dtype=float)
    area_cell = (L[:, 2] * h) ** 2
    frac = L[:, 3] / 4
    lower = float(area_cell[L[:, 3] == 4].sum())
    upper = float(area_cell[L[:, 3] > 0].sum())
    estimate = float((area_cell * np.where(L[:, 3] == 4, 1.0, np.where(L[:, 3] > 0, frac, 0.0))).sum())
    cells_xy = np.column_stack([origin + L[:, :2] * h, L[:, 2] * h, L[:, 3]])
    simulated = [c for c in visited if known[c][0] != CLIPPED]
    lattice = np.array(simulated, dtype=np.int64).reshape(-1, 2)
    return GridResult(settings=s, slice=slice_, cells=cells_xy, points=origin + lattice * h,
                      outcomes=np.array([known[c][0] for c in simulated], dtype=np.int8),
                      steps=np.array([known[c][1] for c in simulated], dtype=np.int64),
                      area=estimate, area_lower=lower, area_upper=upper, wall_time=time.perf_counter() - t0)
