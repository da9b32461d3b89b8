"""How casroa writes numbers in its tables (a leaf): areas at one precision per table, percentages."""

from __future__ import annotations

import math

__all__ = ["area", "area_unit", "percent"]


def area(v: float, scale: float | None = None) -> str:
    """One format for every area of a table: the decimals that give the table's largest area
    (``scale``) 6 significant digits, none at or above 1e4; alone, 6 significant digits."""
    if scale is None:
        return f"{v:,.6g}" if abs(v) < 1e5 else f"{v:,.0f}"
    if not (math.isfinite(v) and math.isfinite(scale)) or scale <= 0:
        return f"{v:,.6g}"
    decimals = 0 if scale >= 1e4 else max(0, 5 - int(math.floor(math.log10(scale))))
    return f"{v:,.{decimals}f}"


def percent(v: float) -> str:
    return f"{100 * v:.2f} %"


def area_unit(units) -> str:
    """``m^2`` for two states in metres, ``m rad`` for mixed ones, ``""`` when the model gives none."""
    a, b = (list(units) + ["", ""])[:2]
    if a and a == b:
        return f"{a}^2"
    return f"{a} {b}".strip()
