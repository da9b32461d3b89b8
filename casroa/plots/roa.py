"""Slice ROA figures in the manner of the paper's Fig. 2, and the training loss (Fig. 3)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from casroa.atomic import write_atomic
from casroa.certificates.certificate import Certificate, Certifies
from casroa.estimators import estimator_of
from casroa.formatting import area_unit
from casroa.plots.certificate_zoom import (
    cell_outlines,
    draw_certificate_zoom,
    drawn_sets,
    extent,
    squares,
    hidden,
    too_small,
)
from casroa.roa.figure_trajectories import FigureTrajectory, figure_points
from casroa.roa.validated import CERTIFIED, ValidatedResult
from casroa.simulate.settings import Outcome

__all__ = ["plot_comparison", "plot_loss", "plot_roa"]

COLOURS = {Outcome.CONVERGED: "tab:green", Outcome.DIVERGED: "tab:red", Outcome.UNDECIDED: "0.55",
           Outcome.FAILED: "tab:purple"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    plt = _pyplot()
    try:
        # "tight": the legend below the axes is part of the figure, not cut at its edge.
        return write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight"))
    finally:
        plt.close(fig)


SEE_BELOW = "drawn below, at its scale"
TRAJECTORY_COLOUR = "0.15"  # one dark grey for every trajectory: no clash with the estimators' colours


def axis_label(system, name: str) -> str:
    unit = system.unit(name)
    return f"{name} ({unit})" if unit else name


def offset_text(system, variant) -> str:
    """``x* - x_des`` in words: its nonzero components with units, or that they coincide."""
    parts = [f"{n} {o:+.3g}{(' ' + system.unit(n)) if system.unit(n) else ''}"
             for n, o in zip(system.state_names, variant.equilibrium.offset) if abs(o) > 1e-6]
    return "x* = x_des" if not parts else "x* - x_des: " + ", ".join(parts)


def _draw_certificates(ax, certificates, system, sl, span: float, au: str) -> None:
    """Every certified set's cut by the slice, in its estimator's style, where it can be seen on
    the panel; a smaller one is named in the legend and drawn on the certificates' panel."""
    for cert in certificates:
        if not cert.certified:
            continue
        style = estimator_of(cert.name).figure
        e = cert.boundary(sl)
        whose = "" if cert.certifies is Certifies.PLANT else f", for the {cert.certifies.value}"
        how = "proven" if cert.proven else cert.caveat or cert.status.value
        if hidden(e, span):
            ax.plot([], [], style.linestyle, color=style.colour, label=f"{style.title}{whose}: {SEE_BELOW} ({how})")
            continue
        ax.plot(e[:, 0], e[:, 1], style.linestyle, color=style.colour, lw=style.width, alpha=style.alpha,
                zorder=style.zorder,
                label=f"{style.title}{whose}: V <= {cert.level:.5g} ({how}, {cert.area(sl):,.4g} {au})")


def _area_unit(system, sl) -> str:
    return area_unit([system.unit(n) for n in sl.state_names]) or "(area)"


def _outline(ax, cells: np.ndarray, **style) -> None:
    """The boundary of a union of lattice cells ``(x, y, side, ...)``, drawn as one contour of their
    raster on the finest cell's lattice (padded by a free cell, so every curve closes): on a wide
    slice a few thousand cells fill a patch too small to see, and the points drawn over it hide it;
    its outline, above them, shows where the proof lies."""
    if not cells.shape[0]:
        return
    s = float(cells[:, 2].min())
    lo = cells[:, :2].min(axis=0) - s
    k = np.rint((cells[:, :2] - lo) / s).astype(int)
    w = np.rint(cells[:, 2] / s).astype(int)
    shape = (k + w[:, None]).max(axis=0) + 1
    raster = np.zeros((shape[1], shape[0]))
    for (i, j), n in zip(k, w):
        raster[j:j + n, i:i + n] = 1.0
    xs, ys = lo[0] + (np.arange(shape[0]) + 0.5) * s, lo[1] + (np.arange(shape[1]) + 0.5) * s
    ax.contour(xs, ys, raster, levels=[0.5], **style)


def draw_roa(ax, variant, results: Sequence, *, trajectories: Sequence[FigureTrajectory] = (),
             legend: bool = True) -> list:
    """Every estimator's boundary, sampled points by outcome, and the given trajectories with
    velocity arrows (see :func:`casroa.roa.figure_trajectories.figure_trajectories`); the certified
    sets that can be seen at this scale.  Returns those that cannot (the converged set among them):
    the certificates' panel draws them (:func:`casroa.plots.certificate_zoom.draw_certificate_zoom`)."""
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Circle, Rectangle

    sl = variant.slice
    system = variant.closed_loop.system
    au = _area_unit(system, sl)
    by_name = {r.name: r for r in results}
    rays = by_name.get("rays")
    if rays is not None:
        b = np.vstack([rays.boundary, rays.boundary[:1]])
        # Above the grid's boundary cells, thin, so both stay visible where they coincide.
        ax.plot(b[:, 0], b[:, 1], "-", color="tab:blue", lw=0.8, zorder=3.5,
                label=f"rays: boundary ({rays.area:,.4g} {au})")
        unit = system.unit(sl.state_names[0]) if au.endswith("^2") else ""
        ax.add_patch(Circle(sl.centre2, rays.settings.max_radius, fill=False, ls=":", color="tab:blue", lw=0.8,
                            label=f"rays: max radius ({rays.settings.max_radius:g} {unit})".replace(" )", ")")))
    grid = by_name.get("grid")
    if grid is not None:
        inside = grid.cells[grid.cells[:, 3] == 4]
        mixed = grid.cells[(grid.cells[:, 3] > 0) & (grid.cells[:, 3] < 4)]
        ax.add_collection(PolyCollection(squares(inside), closed=True, facecolor="tab:green", alpha=0.12,
                                         edgecolor="none"))
        # With an edge: the finest cells are smaller than a pixel on a wide slice.
        ax.add_collection(PolyCollection(squares(mixed), closed=True, facecolor="0.35", edgecolor="0.35",
                                         linewidth=0.8, alpha=0.45, zorder=2.5))
        ax.plot([], [], "s", color="tab:green", alpha=0.3, label="grid: converged cells")
        ax.plot([], [], "s", color="0.35", alpha=0.45, label=f"grid: boundary cells ({grid.area:,.4g} {au})")
    validated = by_name.get("validated")
    if validated is not None:
        proven = validated.cells[validated.cells[:, 3] == CERTIFIED]
        ax.add_collection(PolyCollection(squares(proven), closed=True, facecolor="tab:cyan", alpha=0.35,
                                         edgecolor="none", zorder=2.2))
        _outline(ax, proven, colors="teal", linewidths=1.0, zorder=3.6)
        ax.plot([], [], "s", color="tab:cyan", alpha=0.5, mec="teal",
                label=f"validated: certified cells ({validated.area:,.4g} {au}, proven; outlined)")
    shown = figure_points(results)
    vol = by_name.get("volume")
    # The volume estimator's domain, cut by this slice (only a 2-state system's samples lie in it).
    vol_box = (np.array([vol.settings.domain[i] for i in sl.indices])
               if vol is not None and vol.points.shape[1] == 2 else None)
    certificates = [r for r in results if isinstance(r, Certificate)]
    sets = drawn_sets(certificates, variant.converged_set, sl)
    if validated is not None and proven.shape[0]:  # cells too small to see here go below, with the certificates
        sets.append(cell_outlines(proven, sl.centre2))
    # One scale decides what is too small to see here, for this panel and the certificates' one:
    # the simulated points, else (no simulation shown) the largest set drawn.
    span = np.ptp(shown[1], axis=0).max() if shown is not None else max(map(extent, (d.boundary for d in sets)),
                                                                          default=0.0)
    _draw_certificates(ax, certificates, system, sl, span, au)
    small = too_small(sets, span)
    if vol_box is not None:
        (x0, x1), (y0, y1) = vol_box
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", color="0.4", lw=0.8,
                               label=f"volume: domain ({100 * vol.fraction:.2f} % of its samples converge)"))
    if variant.converged_set is not None:
        t = variant.converged_set.boundary(sl, n=200)
        ax.plot(t[:, 0], t[:, 1], "--", color="k", lw=1.0, zorder=6,
                label=f"converged set (level proven by {variant.converged_set.details.proof_method})")
    samp = by_name.get("sampling")
    if samp is not None:
        (x0, x1), (y0, y1) = samp.settings.box
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", color="red", lw=0.8,
                               label="sampling: box"))
        if samp.boundary.shape[0] >= 3:
            h = np.vstack([samp.boundary, samp.boundary[:1]])
            d = samp.draws[0]
            ax.plot(h[:, 0], h[:, 1], "-", color="red", lw=1.5,
                    label=f"sampling: hull of seed {d.seed} ({d.area:,.4g} {au}; table: mean of "
                          f"{len(samp.draws)} seeds)")
    if shown is not None:
        src, P, O = shown
        for o, col in COLOURS.items():
            sel = O == o
            if sel.any():
                ax.scatter(P[sel, 0], P[sel, 1], s=9, color=col, label=f"{o.name.lower()} ({src} points)", zorder=3)
        span = np.ptp(np.vstack([P, sl.centre2[None, :]]), axis=0).max()
        arrow_len = 0.03 * span if span > 0 else 1.0
        for k, t in enumerate(trajectories):
            ax.plot(t.xy[:, 0], t.xy[:, 1], lw=1, color=TRAJECTORY_COLOUR, zorder=4,
                    label="trajectories (start o, arrows: velocity)" if k == 0 else None)
            ax.plot(*t.xy[0], "o", color=TRAJECTORY_COLOUR, ms=4, mfc="white", zorder=5)
            # Arrows show the direction of the velocity; a fixed length keeps fast starts readable.
            V = arrow_len * t.velocity / np.maximum(np.linalg.norm(t.velocity, axis=1, keepdims=True), 1e-300)
            ax.quiver(t.arrows_at[:, 0], t.arrows_at[:, 1], V[:, 0], V[:, 1], color=TRAJECTORY_COLOUR, angles="xy",
                      scale_units="xy", scale=1, width=0.003, zorder=5)
    if shown is not None:
        # The view is what was simulated: a certificate larger than that (a global one) is clipped.
        pts = [shown[1], sl.centre2[None, :]]
        if rays is not None:
            pts.append(sl.centre2 + rays.settings.max_radius * np.array([[-1, -1], [1, 1]]))
        if vol_box is not None:
            pts.append(vol_box.T)
        lo, hi = np.vstack(pts).min(axis=0), np.vstack(pts).max(axis=0)
        pad = 0.05 * np.maximum(hi - lo, 1e-12)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.plot(*sl.centre2, "k*", ms=12, label="x*", zorder=6)
    ax.set_xlabel(axis_label(system, sl.state_names[0]))
    ax.set_ylabel(axis_label(system, sl.state_names[1]))
    ax.set_aspect("equal", adjustable="box" if shown is not None else "datalim")  # "box": keep the limits set
    if legend:
        # Below the axes: inside, it hid parts of the region.
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=7, framealpha=0.85)
    ax.grid(alpha=0.3)
    return small


def plot_roa(variant, results: Sequence, path, *, trajectories: Sequence[FigureTrajectory] = (),
             title_prefix: str = ""):
    """One variant's slice ROA figure, written atomically."""
    plt = _pyplot()
    sl = variant.slice
    fig = plt.figure(figsize=(7.5, 12.0))
    gs = fig.add_gridspec(2, 1, height_ratios=[1.0, 0.55])
    ax, zoom = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
    small = draw_roa(ax, variant, results, trajectories=trajectories, legend=False)
    ax.set_title(f"{title_prefix}: ROA in the {sl.state_names[0]}-{sl.state_names[1]} slice through x*\n"
                 f"({offset_text(variant.closed_loop.system, variant)})", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    if not small:  # every certificate can be seen above: no panel for them
        zoom.remove()
        ax.set_subplotspec(fig.add_gridspec(1, 1)[0])
        fig.set_size_inches(7.5, 8.6)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=7, framealpha=0.85)
        fig.tight_layout()
        return _save(fig, path)
    system = variant.closed_loop.system
    draw_certificate_zoom(zoom, small, x_star=sl.centre2)
    zoom.set_xlabel(axis_label(system, sl.state_names[0]), fontsize=8)
    zoom.set_ylabel(axis_label(system, sl.state_names[1]), fontsize=8)
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=7, framealpha=0.85)
    rows = -(-len(labels) // 2)
    fig.tight_layout(rect=(0, min(0.4, (0.25 + 0.16 * rows) / 12.0), 1, 1))
    return _save(fig, path)


def plot_comparison(problem, results: Mapping[str, Sequence], path, *,
                    trajectories: Mapping[str, Sequence[FigureTrajectory]] | None = None):
    """One panel per controller variant (the paper's Fig. 2(a)/(b) side by side), one legend."""
    plt = _pyplot()
    n = len(problem.variants)
    cols = int(np.ceil(np.sqrt(n)))
    rows = -(-n // cols)
    zoomed = any(isinstance(r, (Certificate, ValidatedResult)) for rs in results.values() for r in rs)
    zh = 3.0 if zoomed else 0.0  # a row of certificate panels under each row of slices
    height = (5.8 + zh) * rows + 2.0
    fig = plt.figure(figsize=(5.6 * cols, height))
    gs = fig.add_gridspec(rows * (2 if zoomed else 1), cols,
                          height_ratios=[5.8, zh] * rows if zoomed else [5.8] * rows)
    axes = np.array([[fig.add_subplot(gs[(2 if zoomed else 1) * r, c]) for c in range(cols)] for r in range(rows)])
    zooms = (np.array([[fig.add_subplot(gs[2 * r + 1, c]) for c in range(cols)] for r in range(rows)])
             if zoomed else None)
    handles: dict = {}
    for k, (ax, v) in enumerate(zip(axes.ravel(), problem.variants)):
        zoom = None if zooms is None else zooms.ravel()[k]
        if v.failure is not None:
            ax.text(0.5, 0.5, f"{v.name}:\nno stable equilibrium near x_des", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_axis_off()
            if zoom is not None:
                zoom.axis("off")
            continue
        small = draw_roa(ax, v, results.get(v.name, ()), trajectories=(trajectories or {}).get(v.name, ()),
                         legend=False)
        if zoom is not None:
            if small:
                draw_certificate_zoom(zoom, small, x_star=v.slice.centre2)
                zoom.set_title(f"{v.name}: " + zoom.get_title(), fontsize=8)
            else:
                zoom.axis("off")
        for h, label in zip(*ax.get_legend_handles_labels()):
            # Per-panel numbers (areas, levels) stay in table.md: one legend entry per kind of line.
            if label.startswith(("rays:", "grid:", "sampling: hull")):
                key = shown = label.split(" (")[0]
            elif ": V <= " in label or f": {SEE_BELOW}" in label:  # a certificate
                key = label.split(":")[0]
                shown = f"{key} (levels: table.md)"
            else:
                key = shown = label
            handles.setdefault(key, (h, shown))
        ax.set_title(f"{v.name}: {offset_text(v.closed_loop.system, v)}", fontsize=10)
    for ax in list(axes.ravel()[n:]) + ([] if zooms is None else list(zooms.ravel()[n:])):
        ax.axis("off")
    # One legend for all panels (areas per panel are in table.md).
    fig.legend([h for h, _ in handles.values()], [lab for _, lab in handles.values()], loc="lower center",
               ncol=3, fontsize=8, framealpha=0.9)
    a, b = problem.spec.slice_states
    fig.suptitle(f"{problem.spec.name}: ROA of each controller on the same plant, {a}-{b} slice (areas in table.md)",
                 fontsize=12)
    if zooms is not None and all(not z.axison or not z.has_data() for z in zooms.ravel()):
        # No certificate too small to see on its slice: the figure has no certificates' row.
        for z in zooms.ravel():
            z.remove()
        height = 5.8 * rows + 2.0
        fig.set_size_inches(5.6 * cols, height)
        plain = fig.add_gridspec(rows, cols)
        for k, ax in enumerate(axes.ravel()):
            ax.set_subplotspec(plain[k // cols, k % cols])
    legend_rows = -(-len(handles) // 3)
    # The bottom strip: the legend; the top strip: the title, clear of the first panels' titles.
    fig.tight_layout(rect=(0, (0.3 + 0.2 * legend_rows) / height, 1, 1 - 0.7 / height), h_pad=2.0)
    return _save(fig, path)


def plot_loss(training: Mapping, path):
    """Training and validation loss per epoch (normalised MSE), like the paper's Fig. 3."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    tl, vl = np.asarray(training["train_loss"]), np.asarray(training["val_loss"])
    ep = np.arange(1, tl.size + 1)
    ax.semilogy(ep, tl, label="training")
    ax.semilogy(ep, vl, label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (normalised outputs)")
    ax.set_title("Learned disturbance: training and validation loss")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _save(fig, path)
