"""ROA boundary by bisection along rays from x* in a 2-D slice."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.errors import InvalidSetting
from casroa.roa.geometry import polygon_area
from casroa.progress import ProgressHook, advance_fn
from casroa.roa.slice import Slice2D
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome, count_outcomes, step_summary

__all__ = ["RaySettings", "RaysResult", "estimate_rays"]


@dataclass(frozen=True, kw_only=True)
class RaySettings:
    """Bisection along ``n_rays`` rays out to ``max_radius``, then a check of each inner segment.

    ``n_scan`` equally spaced radii are simulated first on every ray; the
    bisection then runs between the last converged scan point before the first
    non-converged one, until the bracket is at most ``tolerance`` wide.  Then the
    *inner segment* ``[0, radius_lo]`` of every ray is simulated at ``verify_spacing``
    (default: an eighth of the scan spacing, ``max_radius / (8 n_scan)``).  A ray on
    which one of those points does not converge crosses the boundary earlier than the
    scan showed: it is bisected again between its last converged point and that one.
    A ray with a non-converged point followed by a converged one (in the scan or the
    check) has more than one crossing and is flagged; it keeps its *first* crossing.

    Parameters
    ----------
    n_rays : int
        Rays from x*, equally spaced in angle (at least 3).
    tolerance : float
        Width of the bracket each ray's bisection stops at, in the slice's units (at least
        ``1e-12 max_radius``: finer is below float resolution and would never end).
    max_radius : float
        How far a ray is followed; a ray that never fails stops there (the area is then of the
        ROA inside that disk, and the fraction of such rays is reported).
    n_scan : int
        Equally spaced radii simulated on every ray before the bisection.
    verify_spacing : float
        Spacing of the check of each ray's inner segment (default: ``max_radius / (8 n_scan)``).
    """

    n_rays: int = 256
    tolerance: float = 0.5
    max_radius: float = 400.0
    n_scan: int = 16
    verify_spacing: float | None = None

    def __post_init__(self):
        if not (isinstance(self.n_rays, int) and self.n_rays >= 3):
            raise InvalidSetting("n_rays", "an integer >= 3", self.n_rays)
        if not (isinstance(self.n_scan, int) and self.n_scan >= 1):
            raise InvalidSetting("n_scan", "an integer >= 1", self.n_scan)
        if not (self.max_radius > 0 and math.isfinite(self.max_radius)):
            raise InvalidSetting("max_radius", "a finite number > 0", self.max_radius)
        if not 1e-12 * self.max_radius <= self.tolerance < self.max_radius:  # finer never ends in floats
            raise InvalidSetting("tolerance", f"in [1e-12 max_radius, max_radius) = [{1e-12 * self.max_radius:g}, "
                                 f"{self.max_radius:g})", self.tolerance)
        if self.verify_spacing is not None and not 0 < self.verify_spacing <= self.max_radius:
            raise InvalidSetting("verify_spacing", "in (0, max_radius] or absent", self.verify_spacing)

    @property
    def spacing(self) -> float:
        """The spacing at which inner segments are checked."""
        return self.max_radius / (8 * self.n_scan) if self.verify_spacing is None else float(self.verify_spacing)


@dataclass(frozen=True, kw_only=True, eq=False)
class RaysResult:
    """Boundary radius per ray (``radius`` the bracket midpoint, ``[radius_lo, radius_hi]``
    the bracket), the boundary polygon in slice coordinates, its area and the areas of the
    inner and outer polygons, and the outcome of every simulated point.

    What holds: on every ray, every simulated point of ``[0, radius_lo]`` (spaced at most
    ``verify_spacing`` apart) converged and the point ``radius_hi`` did not (unless the ray
    reached ``max_radius``).  So each ray's first crossing lies in ``[radius_lo, radius_hi]``
    unless the region has a gap narrower than ``verify_spacing`` inside the segment, and
    ``area_lower``/``area_upper`` bound the area of the part of the slice that is star-shaped
    from ``x*`` at that resolution (the polygon areas between the rays are interpolated).
    ``verify_changed`` counts the rays whose bracket the inner-segment check moved.
    """

    settings: RaySettings
    slice: Slice2D
    angles: np.ndarray
    radius: np.ndarray
    radius_lo: np.ndarray
    radius_hi: np.ndarray
    reached_max: np.ndarray
    multiple_crossings: np.ndarray
    verify_spacing: float
    verify_changed: int
    boundary: np.ndarray
    area: float
    area_lower: float
    area_upper: float
    points: np.ndarray
    outcomes: np.ndarray
    steps: np.ndarray
    wall_time: float

    name = "rays"

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes(self.outcomes)

    def summary(self) -> dict:
        return {
            "area": self.area,
            "area_lower": self.area_lower,
            "area_upper": self.area_upper,
            "counts": self.counts,
            "n_simulated": int(self.points.shape[0]),
            "steps_per_trajectory": step_summary(self.steps),
            "fraction_reached_max_radius": float(self.reached_max.mean()),
            "rays_with_multiple_crossings": int(self.multiple_crossings.sum()),
            "inner_segments_verified_at": self.verify_spacing,
            "rays_moved_by_the_check": self.verify_changed,
            "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def bisect(lo: np.ndarray, hi: np.ndarray, converged, tolerance: float) -> None:
    """Halve every bracket ``[lo, hi]`` wider than ``tolerance`` (in place) until none is:
    ``lo`` stays a converged radius, ``hi`` a non-converged one."""
    while True:
        open_ = np.flatnonzero(hi - lo > tolerance)
        if open_.size == 0:
            return
        mid = 0.5 * (lo[open_] + hi[open_])
        stuck = (mid <= lo[open_]) | (mid >= hi[open_])  # brackets at float resolution: as narrow as can be
        if stuck.all():
            return
        open_, mid = open_[~stuck], mid[~stuck]
        ok = converged(mid, open_)
        lo[open_[ok]] = mid[ok]
        hi[open_[~ok]] = mid[~ok]


def estimate_rays(simulator: BatchSimulator, slice_: Slice2D, settings: RaySettings = RaySettings(), *,
                  progress: ProgressHook | None = None) -> RaysResult:
    """Estimate the slice ROA by bisection along rays from the slice centre."""
    t0 = time.perf_counter()
    s = settings
    angles = 2 * np.pi * np.arange(s.n_rays) / s.n_rays
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    c2 = slice_.centre2
    n_bisect = int(np.ceil(np.log2(max(s.max_radius / s.n_scan / s.tolerance, 1.0))))
    if progress is not None:
        # Scan, bisection, and the inner-segment check (at most max_radius / spacing points a ray).
        progress.plan(s.n_rays * (s.n_scan + n_bisect + int(s.max_radius / s.spacing)), "rays")
    adv = advance_fn(progress)
    pts, outs, steps = [], [], []

    def simulate(radii, rays):
        P = c2 + radii[:, None] * dirs[rays]
        res = simulator.run(slice_.lift(P), progress=adv)
        pts.append(P)
        outs.append(res.outcome)
        steps.append(res.steps)
        return res.outcome == Outcome.CONVERGED

    scan_r = s.max_radius * np.arange(1, s.n_scan + 1) / s.n_scan
    ray_idx = np.repeat(np.arange(s.n_rays), s.n_scan)
    conv = simulate(np.tile(scan_r, s.n_rays), ray_idx).reshape(s.n_rays, s.n_scan)
    failed = ~conv
    reached_max = ~failed.any(axis=1)
    first_fail = np.where(reached_max, s.n_scan, failed.argmax(axis=1))
    # More than one crossing: a converged scan point beyond the first failure.
    later_conv = conv & (np.arange(s.n_scan)[None, :] > first_fail[:, None])
    multiple = later_conv.any(axis=1)
    lo = np.where(first_fail > 0, scan_r[np.maximum(first_fail - 1, 0)], 0.0)
    hi = np.where(reached_max, s.max_radius, scan_r[np.minimum(first_fail, s.n_scan - 1)])
    lo[reached_max] = s.max_radius
    bisect(lo, hi, simulate, s.tolerance)
    # The inner segments, at the stated spacing: a failure there is an earlier crossing.
    spacing = s.spacing
    n_check = np.floor(lo / spacing).astype(int)
    n_check[lo - n_check * spacing <= 0] -= 1  # points strictly inside (0, lo)
    rays_c = np.repeat(np.arange(s.n_rays), np.maximum(n_check, 0))
    radii_c = spacing * (np.concatenate([np.arange(1, k + 1) for k in np.maximum(n_check, 0)])
                         if rays_c.size else np.zeros(0))
    changed = 0
    if rays_c.size:
        ok_c = simulate(radii_c, rays_c)
        bad = np.flatnonzero(~ok_c)
        if bad.size:
            first = {}
            for b in bad:  # points are ordered by ray, then radius: the first bad one per ray wins
                first.setdefault(int(rays_c[b]), b)
            rays_bad = np.array(sorted(first))
            r_fail = radii_c[[first[r] for r in rays_bad]]
            changed = rays_bad.size
            multiple[rays_bad] = True  # converged at radius_lo beyond a failure
            reached_max[rays_bad] = False
            lo[rays_bad] = np.maximum(r_fail - spacing, 0.0)  # the previous check point converged
            hi[rays_bad] = r_fail
            bisect(lo, hi, simulate, s.tolerance)
    radius = 0.5 * (lo + hi)
    boundary = c2 + radius[:, None] * dirs
    return RaysResult(
        settings=s, slice=slice_, angles=angles, radius=radius, radius_lo=lo, radius_hi=hi,
        reached_max=reached_max, multiple_crossings=multiple, verify_spacing=spacing, verify_changed=int(changed),
        boundary=boundary,
        area=polygon_area(boundary),
        area_lower=polygon_area(c2 + lo[:, None] * dirs),
        area_upper=polygon_area(c2 + hi[:, None] * dirs),
        points=np.vstack(pts), outcomes=np.concatenate(outs), steps=np.concatenate(steps), wall_time=time.perf_counter() - t0,
    )
