"""What every table of a run shares: the scale its areas are written at, and the unit of area."""

from __future__ import annotations

import math
from typing import Mapping

__all__ = ["area_heading", "table_scale"]


def table_scale(estimates) -> float | None:
    """The largest simulated area among ``estimates`` (certificates keep their own format)."""
    areas = [e["area"] for e in estimates if e.get("n_simulated") and math.isfinite(e["area"])]
    return max(areas) if areas else None


def area_heading(summary: Mapping) -> str:
    """`` (m^2)`` after "area" in a heading, or nothing when the slice has no unit of area."""
    u = summary["settings"].get("area_units", "")
    return f" ({u})" if u else ""
