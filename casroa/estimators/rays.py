"""The ``rays`` estimator: bisection along rays from x* (:mod:`casroa.roa.rays`)."""

from __future__ import annotations

from casroa.estimators.base import Estimator
from casroa.formatting import area
from casroa.roa.rays import RaySettings, estimate_rays

__all__ = ["ESTIMATOR", "bracket_area_cell", "bracket_cell"]


def _run(ctx):
    return estimate_rays(ctx.simulator, ctx.variant.slice, ctx.settings, progress=ctx.progress)


def bracket_cell(e, sc) -> str:
    """The bounds of an estimate that brackets its area (rays, grid)."""
    return f"[{area(e['area_lower'], sc)}, {area(e['area_upper'], sc)}]"


def bracket_area_cell(e, sc) -> str:
    return f"{area(e['area'], sc)} [{area(e['area_lower'], sc)}, {area(e['area_upper'], sc)}]"


def _notes(e, summary) -> list[str]:
    reached = e["fraction_reached_max_radius"]
    return [f"- rays: {e['settings']['n_rays']} rays, tolerance {e['settings']['tolerance']}, "
            f"max radius {e['settings']['max_radius']}; "
            + (f"{100 * reached:.1f} % of rays reached the max radius (the area is then of the ROA "
               "inside that disk); " if reached else "no ray reached the max radius; ")
            + f"{e['rays_with_multiple_crossings']} rays with more than one crossing; inner segments "
            f"checked at spacing {e['inner_segments_verified_at']:.4g} "
            f"({e['rays_moved_by_the_check']} rays moved by the check)."]


ESTIMATOR = Estimator(name="rays", settings=RaySettings, run=_run, proves=False, cell=bracket_cell,
                      area_cell=bracket_area_cell, notes=_notes, per_slice=True)
