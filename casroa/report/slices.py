"""A run over several slices (``[[slice.also]]``): the certificates' cut by each, and one table.

The simulation estimators run on every slice (each slice's own ``summary.json`` under
``slices/<a>-<b>/``); a certificate is one set in the whole state space, proven once, and
its cut by each slice through x* is computed here from its ``V``, never re-proven.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

from casroa.estimators import ESTIMATORS
from casroa.formatting import area, area_unit
from casroa.jsonable import loads
from casroa.report.comparison import _area_cell
from casroa.report.scale import table_scale
from casroa.report.warnings import rays_and_grid_disagree

__all__ = ["certificate_slice_areas", "slices_from_folder", "slices_section"]

SIMULATED = tuple(name for name, e in ESTIMATORS.items() if e.per_slice)  # rays, sampling, grid


def certificate_slice_areas(certificates: Sequence, slice_) -> dict[str, float]:
    """The area of each certificate's cut by the plane of ``slice_`` (through the set's centre);
    NaN for a certificate that certifies nothing."""
    return {c.name: c.area(slice_) if c.certified else float("nan") for c in certificates}


def _cut(v) -> str:
    return area(v) if v is not None and math.isfinite(v) else "-"


def _agree(estimates: Mapping) -> str:
    r, g = estimates.get("rays"), estimates.get("grid")
    if r is None or g is None:
        return "-"
    return "no" if rays_and_grid_disagree(estimates) else "yes"


def slices_section(slices: Sequence[Mapping], certificate_areas: Sequence[Mapping[str, Mapping[str, float]]]) -> str:
    """Markdown: one row per slice and controller, the simulated areas with their bounds, whether
    rays and grid agree within them, and each certificate's cut.  ``slices[k]`` is slice k's
    summary; ``certificate_areas[k]`` maps controller -> certificate -> area in that slice."""
    certs = sorted({c for areas in certificate_areas for per in areas.values() for c in per})
    head = ["slice", "controller", *[f"{n} area" for n in SIMULATED], "rays and grid agree", *[f"{c} area" for c in certs]]
    lines = ["## Every slice", "",
             "Each slice passes through the controller's own x*, every other state at its equilibrium value. "
             "Simulated areas with their bounds (rays, grid) or spread over seeds (sampling); certificates: "
             "the cut of the one proven set by the plane (proven once, in all states).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for summary, areas in zip(slices, certificate_areas):
        states = summary["settings"]["slice"]["states"]
        unit = area_unit(summary["settings"]["slice"].get("units") or ["", ""])
        blocks = summary.get("controllers") or {summary["settings"].get("variant", "main"): summary}
        for name, block in blocks.items():
            est = block.get("estimates", {})
            scale = table_scale(est.values())
            cells = [f"{states[0]}-{states[1]} ({unit})", name, *[_area_cell(n, est.get(n), scale) for n in SIMULATED],
                     _agree(est), *[_cut(areas.get(name, {}).get(c)) if c in areas.get(name, {})
                                    else "-" for c in certs]]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def slices_from_folder(summary: Mapping, folder: Path) -> tuple[list, list]:
    """Every slice's summary and certificate areas of a results folder (``casroa report``): the
    first is ``summary`` itself, the others are read from their ``slices/<a>-<b>/``."""
    subs = [summary if e["folder"] == "." else loads((Path(folder) / e["folder"] / "summary.json").read_text())
            for e in summary["slices"]]
    return subs, [e["certificate_areas"] for e in summary["slices"]]
