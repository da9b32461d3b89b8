"""The certificates at their own scale.

A certified set of a few square metres is invisible on a slice 800 m wide, and an interval
certificate of 0.01 m^2 is invisible even beside the SOS set of 36 m^2.  So each panel of
``roa.png`` whose certificates are too small to see gets a panel below it, zoomed to them, and
where some are still too small there, an inset in its emptiest corner zoomed to those: every
certificate is drawn where it can be seen, and none covers the simulated data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from casroa.certificates.certificate import Certificate, Certifies
from casroa.estimators import estimator_of

__all__ = ["SMALL", "Drawn", "cell_outlines", "draw_certificate_zoom", "drawn_sets", "extent", "hidden", "squares",
           "too_small"]

SMALL = 0.05  # a set whose extent is under this share of the panel's span cannot be seen on it


@dataclass(frozen=True, eq=False)  # compared by identity: it holds arrays
class Drawn:
    """One set to draw: its slice boundary, its style and its legend title."""

    boundary: np.ndarray  # a closed curve; or several, NaN rows between them (matplotlib breaks lines there)
    centre: np.ndarray
    colour: str
    linestyle: str
    width: float
    alpha: float
    title: str
    short: str


def extent(b: np.ndarray) -> float:
    """The larger side of a boundary's bounding box (0 for none)."""
    return float((np.nanmax(b, axis=0) - np.nanmin(b, axis=0)).max()) if b.size else 0.0


def squares(cells: np.ndarray) -> np.ndarray:
    """The corners of grid cells ``(x, y, side, ...)`` as one ``(N, 4, 2)`` array: a collection built
    from it draws in one call (one ``Rectangle`` object per cell made the paper's figure take seconds)."""
    x, y, s = cells[:, 0:1], cells[:, 1:2], cells[:, 2:3]
    return np.stack([np.hstack([x, y]), np.hstack([x + s, y]), np.hstack([x + s, y + s]), np.hstack([x, y + s])],
                    axis=1)


def cell_outlines(cells: np.ndarray, centre) -> Drawn:
    """Square cells ``(x_lo, y_lo, side, ...)`` (the validated estimator's certified ones) as one
    :class:`Drawn`: a set of a few square metres is as invisible on a wide slice as a certificate."""
    corners = squares(cells)
    closed = np.concatenate([corners, corners[:, :1], np.full((cells.shape[0], 1, 2), np.nan)], axis=1)
    return Drawn(closed.reshape(-1, 2), np.asarray(centre, dtype=float), "tab:cyan", "-", 1.0, 1.0,
                 "validated: certified cells", "validated cells")


def hidden(boundary: np.ndarray, span: float) -> bool:
    """Whether a set of this boundary cannot be seen on a panel of ``span`` (its larger side)."""
    return span > 0 and extent(boundary) < SMALL * span


def drawn_sets(certificates, converged_set, sl) -> list[Drawn]:
    """The certified sets of a panel and its converged set, as drawn."""
    out = []
    for cert in certificates:
        if not isinstance(cert, Certificate) or not cert.certified:
            continue
        style = estimator_of(cert.name).figure
        whose = "" if cert.certifies is Certifies.PLANT else f", for the {cert.certifies.value}"
        of = "" if cert.certifies is Certifies.PLANT else f" ({cert.certifies.value})"  # two robust sets differ here
        out.append(Drawn(cert.boundary(sl), np.asarray(cert.centre)[list(sl.indices)], style.colour, style.linestyle,
                         style.width, style.alpha, f"{style.title}{whose}", (style.short or style.title) + of))
    if converged_set is not None:
        out.append(Drawn(converged_set.boundary(sl, n=200), np.asarray(converged_set.centre)[list(sl.indices)], "k",
                         "--", 1.0, 1.0, f"converged set (level proven by {converged_set.details.proof_method})",
                         "converged set"))
    return out


def too_small(sets: list[Drawn], span: float) -> list[Drawn]:
    """The sets that cannot be seen on a panel of ``span`` (its larger side)."""
    return [d for d in sets if hidden(d.boundary, span)]


def _limits(sets: list[Drawn]) -> tuple[np.ndarray, np.ndarray]:
    pts = np.vstack([d.boundary for d in sets] + [d.centre[None, :] for d in sets])
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    half = 0.5 * max(float((hi - lo).max()), 1e-300) * 1.15
    mid = 0.5 * (lo + hi)
    return mid - half, mid + half


def _draw(ax, sets: list[Drawn]) -> None:
    for d in sets:
        ax.plot(d.boundary[:, 0], d.boundary[:, 1], d.linestyle, color=d.colour, lw=max(d.width, 1.2),
                alpha=max(d.alpha, 0.6))
        ax.plot(*d.centre, "+", color=d.colour, ms=7)


def _emptiest_corner(sets: list[Drawn], lo, hi) -> tuple[float, float]:
    """The lower-left corner (axes fraction) of the quarter of the panel with the fewest curve points."""
    pts = np.vstack([d.boundary for d in sets])
    rel = (pts - lo) / np.maximum(hi - lo, 1e-300)
    # The upper two leave room for the inset's title under the panel's own.
    corners = [(0.02, 0.02), (0.62, 0.02), (0.02, 0.55), (0.62, 0.55)]
    counts = [np.sum((rel[:, 0] >= x) & (rel[:, 0] <= x + 0.36) & (rel[:, 1] >= y) & (rel[:, 1] <= y + 0.36))
              for x, y in corners]
    return corners[int(np.argmin(counts))]


def draw_certificate_zoom(ax, sets: list[Drawn], *, x_star) -> None:
    """``sets`` at their own scale on ``ax`` (the panel below a slice); those still too small there in
    an inset in the emptiest corner, at theirs."""
    from matplotlib.ticker import MaxNLocator

    lo, hi = _limits(sets)
    span = float((hi - lo).max())
    inner = too_small(sets, span)
    outer = [d for d in sets if all(d is not i for i in inner)]
    if not outer:  # all alike in size: one panel holds them
        outer, inner = sets, []
    _draw(ax, outer)
    lo, hi = _limits(outer)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.plot(*np.asarray(x_star), "k*", ms=9)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)
    for axis in (ax.xaxis, ax.yaxis):  # a few ticks: their labels are long at this scale
        axis.set_major_locator(MaxNLocator(4))
    ax.set_title("certificates at their scale: " + ", ".join(d.short for d in outer), fontsize=8)
    if inner:
        ilo, ihi = _limits(inner)
        x, y = _emptiest_corner(outer, lo, hi)
        ins = ax.inset_axes([x, y, 0.36, 0.36])
        _draw(ins, inner)
        ins.set_xlim(ilo[0], ihi[0])
        ins.set_ylim(ilo[1], ihi[1])
        ins.set_aspect("equal", adjustable="box")
        ins.tick_params(labelsize=5)
        for axis in (ins.xaxis, ins.yaxis):
            axis.set_major_locator(MaxNLocator(3))
        ins.grid(alpha=0.3)
        ins.set_title(", ".join(d.short for d in inner) + f" (x{span / float((ihi - ilo).max()):,.0f})", fontsize=6)
