"""The ``grid`` estimator: a quadtree of the slice refined at the boundary (:mod:`casroa.roa.grid`)."""

from __future__ import annotations

from casroa.estimators.base import Estimator
from casroa.estimators.rays import bracket_area_cell, bracket_cell
from casroa.roa.grid import GridSettings, estimate_grid

__all__ = ["ESTIMATOR"]


def _run(ctx):
    return estimate_grid(ctx.simulator, ctx.variant.slice, ctx.settings, progress=ctx.progress,
                         checkpoint=ctx.checkpoint)


def _notes(e, summary) -> list[str]:
    clip = e["settings"]["clip_radius"]
    units = summary["settings"]["slice"].get("units") or ["", ""]
    cell_unit = f" {units[0]}" if units[0] and units[0] == units[1] else ""
    return [f"- grid: finest cell {e['finest_cell']:.4g}{cell_unit}, {e['n_boundary_cells']} boundary cells"
            + (f", clipped to radius {clip}" if clip else "") + "."]


ESTIMATOR = Estimator(name="grid", settings=GridSettings, run=_run, proves=False, cell=bracket_cell,
                      area_cell=bracket_area_cell, notes=_notes, per_slice=True, checkpoints=True)
