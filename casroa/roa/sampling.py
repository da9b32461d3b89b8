"""The paper's graphical method: convex hull of converged random initial points."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.errors import InvalidSetting
from casroa.roa.geometry import convex_hull, validated_box
from casroa.progress import ProgressHook, advance_fn
from casroa.roa.slice import Slice2D
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome, count_outcomes, step_summary

__all__ = ["SamplingSettings", "SamplingResult", "SamplingDraw", "estimate_sampling"]


@dataclass(frozen=True, kw_only=True)
class SamplingSettings:
    """Uniform points in ``box`` (absolute slice coordinates, as in the paper), then
    ``n_boundary`` more near the hull of the converged ones, for each seed.

    The second round ("50 more points closer to the boundary"; the paper gives no
    rule) draws points uniformly along the first hull's perimeter and moves each
    radially from the slice centre by a factor drawn uniformly from
    ``[1 - boundary_spread, 1 + boundary_spread]``, clipped to the box.

    Parameters
    ----------
    box : list
        ``[[low, high], [low, high]]``: where the first points are drawn, in absolute slice
        coordinates (the paper's ``[-250, 250]^2``).
    n_initial : int
        Uniform points of the first round, per seed (the paper's 100).
    n_boundary : int
        Points of the second round near the first hull's boundary, per seed (the paper's 50).
    boundary_spread : float
        The second round's radial factor is drawn from ``[1 - spread, 1 + spread]``.
    seeds : list
        The seeds, one draw each (from the problem's seed and ``n_seeds``).
    """

    box: tuple[tuple[float, float], tuple[float, float]] = ((-250.0, 250.0), (-250.0, 250.0))
    n_initial: int = 100
    n_boundary: int = 50
    boundary_spread: float = 0.2
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)

    def __post_init__(self):
        object.__setattr__(self, "box", validated_box(self.box))
        object.__setattr__(self, "seeds", tuple(int(v) for v in self.seeds))
        if not self.seeds:
            raise InvalidSetting("seeds", "at least one seed", self.seeds)
        if not (isinstance(self.n_initial, int) and self.n_initial >= 3):
            raise InvalidSetting("n_initial", "an integer >= 3", self.n_initial)
        if not (isinstance(self.n_boundary, int) and self.n_boundary >= 0):
            raise InvalidSetting("n_boundary", "an integer >= 0", self.n_boundary)
        if not 0 <= self.boundary_spread < 1:
            raise InvalidSetting("boundary_spread", "in [0, 1)", self.boundary_spread)


@dataclass(frozen=True, kw_only=True, eq=False)
class SamplingDraw:
    """One seed's points, their outcomes, the hull of the converged ones and its area."""

    seed: int
    points: np.ndarray
    outcomes: np.ndarray
    steps: np.ndarray
    hull: np.ndarray
    area: float


@dataclass(frozen=True, kw_only=True, eq=False)
class SamplingResult:
    """All draws; ``area`` is the mean over seeds, the spread is in :meth:`summary`;
    ``boundary``, ``points`` and ``outcomes`` are the first seed's (for plots)."""

    settings: SamplingSettings
    slice: Slice2D
    draws: tuple[SamplingDraw, ...]
    wall_time: float

    name = "sampling"

    @property
    def areas(self) -> np.ndarray:
        return np.array([d.area for d in self.draws])

    @property
    def area(self) -> float:
        return float(self.areas.mean())

    @property
    def boundary(self) -> np.ndarray:
        return self.draws[0].hull

    @property
    def points(self) -> np.ndarray:
        return self.draws[0].points

    @property
    def outcomes(self) -> np.ndarray:
        return self.draws[0].outcomes

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes(np.concatenate([d.outcomes for d in self.draws]))

    def summary(self) -> dict:
        a = self.areas
        return {
            "area": self.area,
            "area_std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "area_min": float(a.min()),
            "area_max": float(a.max()),
            "areas_by_seed": {str(d.seed): d.area for d in self.draws},
            "counts": self.counts,
            "n_simulated": int(sum(d.points.shape[0] for d in self.draws)),
            "steps_per_trajectory": step_summary(np.concatenate([d.steps for d in self.draws])),
            "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def _near_hull(hull: np.ndarray, centre: np.ndarray, n: int, spread: float, box, rng) -> np.ndarray:
    if hull.shape[0] < 3:  # nothing to refine around: draw more uniform points
        lo, hi = np.array(box).T
        return rng.uniform(lo, hi, size=(n, 2))
    edges = np.roll(hull, -1, axis=0) - hull
    lengths = np.linalg.norm(edges, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    s = rng.uniform(0, cum[-1], size=n)
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(lengths) - 1)
    t = (s - cum[k]) / np.where(lengths[k] > 0, lengths[k], 1.0)
    on_hull = hull[k] + t[:, None] * edges[k]
    scale = rng.uniform(1 - spread, 1 + spread, size=n)
    P = centre + scale[:, None] * (on_hull - centre)
    lo, hi = np.array(box).T
    return np.clip(P, lo, hi)


def estimate_sampling(simulator: BatchSimulator, slice_: Slice2D, settings: SamplingSettings = SamplingSettings(), *,
                      progress: ProgressHook | None = None) -> SamplingResult:
    """The paper's graphical method, once per seed (all seeds' rounds batched together)."""
    t0 = time.perf_counter()
    s = settings
    if progress is not None:
        progress.plan(len(s.seeds) * (s.n_initial + s.n_boundary), "sampling")
    adv = advance_fn(progress)
    lo, hi = np.array(s.box).T
    rngs = [np.random.default_rng(seed) for seed in s.seeds]
    first = [rng.uniform(lo, hi, size=(s.n_initial, 2)) for rng in rngs]
    shape1 = (len(s.seeds), s.n_initial)
    r1 = simulator.run(slice_.lift(np.vstack(first)), progress=adv)
    out1, steps1 = r1.outcome.reshape(shape1), r1.steps.reshape(shape1)
    second = []
    for P, o, rng in zip(first, out1, rngs):
        hull, _ = convex_hull(P[o == Outcome.CONVERGED])
        second.append(_near_hull(hull, slice_.centre2, s.n_boundary, s.boundary_spread, s.box, rng))
    shape2 = (len(s.seeds), s.n_boundary)
    if s.n_boundary:
        r2 = simulator.run(slice_.lift(np.vstack(second)), progress=adv)
        out2, steps2 = r2.outcome.reshape(shape2), r2.steps.reshape(shape2)
    else:
        out2, steps2 = np.zeros(shape2, dtype=np.int8), np.zeros(shape2, dtype=np.int64)
    draws = []
    for seed, P1, o1, k1, P2, o2, k2 in zip(s.seeds, first, out1, steps1, second, out2, steps2):
        P = np.vstack([P1, P2])
        o = np.concatenate([o1, o2])
        hull, area = convex_hull(P[o == Outcome.CONVERGED])
        draws.append(SamplingDraw(seed=seed, points=P, outcomes=o, steps=np.concatenate([k1, k2]), hull=hull,
                                  area=area))
    return SamplingResult(settings=s, slice=slice_, draws=tuple(draws), wall_time=time.perf_counter() - t0)
