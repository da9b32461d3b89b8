"""Slice ROA figures in the manner of the paper's Fig. 2, and the training loss (Fig. 3)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from casroa.atomic import write_atomic
from casroa.certificates.certificate import Certificate, Certifies
from casroa.estimators import estimator_of
from casroa.formatting import area_unit
from casroa.roa.figure_trajectories import FigureTrajectory, figure_points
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


TRAJECTORY_COLOUR = "0.15"  # one dark grey for every trajectory: no clash with the estimators' colours


def axis_label(system, name: str) -> str:
    unit = system.unit(name)
    return f"{name} ({unit})" if unit else name


def offset_text(system, variant) -> str:
    """``x* - x_des`` in words: its nonzero components with units, or that they coincide."""
    parts = [f"{n} {o:+.3g}{(' ' + system.unit(n)) if system.unit(n) else ''}"
             for n, o in zip(system.state_names, variant.equilibrium.offset) if abs(o) > 1e-6]
    return "x* = x_des" if not parts else "x* - x_des: " + ", ".join(parts)


def _inset(ax, cert: Certificate, style, system, sl) -> None:
    """A certificate is small on a slice hundreds of metres wide: it gets a zoomed inset, centred
    where it is (the equilibrium of the model it certifies, which may not be this panel's x*)."""
    e = cert.boundary(sl)
    ins = ax.inset_axes([0.7, 0.04, 0.28, 0.28])  # the lower right corner: outside the regions drawn here
    ins.plot(e[:, 0], e[:, 1], "-", color=style.colour, lw=1.5)
    ins.plot(*cert.centre[list(sl.indices)], "+", color=style.colour, ms=8)
    ins.set_aspect("equal", adjustable="datalim")
    ins.tick_params(labelsize=6)
    approx = " (Taylor model)" if cert.certifies is Certifies.TRUNCATION else ""
    ins.set_title(f"{style.short or style.title}{approx}: V <= {cert.level:.4g}, {cert.area(sl):,.4g} "
                  f"{_area_unit(system, sl)}\n"
                  f"(about its model's x*, +)", fontsize=7)
    ins.grid(alpha=0.3)


def _draw_certificates(ax, certificates, system, sl, span: float, au: str) -> None:
    """Every certified set's cut by the slice, in its estimator's style; one too small to see on the
    panel in a zoomed inset where its estimator asks for one."""
    for cert in certificates:
        if not cert.certified:
            continue
        style = estimator_of(cert.name).figure
        e = cert.boundary(sl)
        whose = "" if cert.certifies is Certifies.PLANT else f", for the {cert.certifies.value}"
        how = "proven" if cert.proven else cert.caveat or cert.status.value
        if style.inset_when_small and not (span and np.ptp(e, axis=0).max() > 0.05 * span):
            _inset(ax, cert, style, system, sl)
            ax.plot([], [], style.linestyle, color=style.colour, label=f"{style.title}{whose}: inset ({how})")
            continue
        ax.plot(e[:, 0], e[:, 1], style.linestyle, color=style.colour, lw=style.width, alpha=style.alpha,
                zorder=style.zorder,
                label=f"{style.title}{whose}: V <= {cert.level:.5g} ({how}, {cert.area(sl):,.4g} {au})")


def _area_unit(system, sl) -> str:
    return area_unit([system.unit(n) for n in sl.state_names]) or "(area)"


def draw_roa(ax, variant, results: Sequence, *, trajectories: Sequence[FigureTrajectory] = (),
             legend: bool = True) -> None:
    """Every estimator's boundary, sampled points by outcome, and the given trajectories with
    velocity arrows (see :func:`casroa.roa.figure_trajectories.figure_trajectories`); certified
    sets in a zoomed inset."""
    from matplotlib.collections import PatchCollection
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
        ax.add_collection(PatchCollection([Rectangle((x, y), s, s) for x, y, s, _ in inside],
                                          facecolor="tab:green", alpha=0.12, edgecolor="none"))
        # With an edge: the finest cells are smaller than a pixel on a wide slice.
        ax.add_collection(PatchCollection([Rectangle((x, y), s, s) for x, y, s, _ in mixed], facecolor="0.35",
                                          edgecolor="0.35", linewidth=0.8, alpha=0.45, zorder=2.5))
        ax.plot([], [], "s", color="tab:green", alpha=0.3, label="grid: converged cells")
        ax.plot([], [], "s", color="0.35", alpha=0.45, label=f"grid: boundary cells ({grid.area:,.4g} {au})")
    shown = figure_points(results)
    vol = by_name.get("volume")
    # The volume estimator's domain, cut by this slice (only a 2-state system's samples lie in it).
    vol_box = (np.array([vol.settings.domain[i] for i in sl.indices])
               if vol is not None and vol.points.shape[1] == 2 else None)
    span = np.ptp(shown[1], axis=0).max() if shown is not None else 0.0
    _draw_certificates(ax, [r for r in results if isinstance(r, Certificate)], system, sl, span, au)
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


def plot_roa(variant, results: Sequence, path, *, trajectories: Sequence[FigureTrajectory] = (),
             title_prefix: str = ""):
    """One variant's slice ROA figure, written atomically."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 8.6))
    draw_roa(ax, variant, results, trajectories=trajectories)
    sl = variant.slice
    ax.set_title(f"{title_prefix}: ROA in the {sl.state_names[0]}-{sl.state_names[1]} slice through x*\n"
                 f"({offset_text(variant.closed_loop.system, variant)})", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_comparison(problem, results: Mapping[str, Sequence], path, *,
                    trajectories: Mapping[str, Sequence[FigureTrajectory]] | None = None):
    """One panel per controller variant (the paper's Fig. 2(a)/(b) side by side), one legend."""
    plt = _pyplot()
    n = len(problem.variants)
    cols = int(np.ceil(np.sqrt(n)))
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 5.8 * rows + 1.6), squeeze=False)
    handles: dict = {}
    for ax, v in zip(axes.ravel(), problem.variants):
        if v.failure is not None:
            ax.text(0.5, 0.5, f"{v.name}:\nno stable equilibrium near x_des", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_axis_off()
            continue
        draw_roa(ax, v, results.get(v.name, ()), trajectories=(trajectories or {}).get(v.name, ()), legend=False)
        for h, label in zip(*ax.get_legend_handles_labels()):
            # Per-panel numbers (areas, levels) stay in table.md: one legend entry per kind of line.
            if label.startswith(("rays:", "grid:", "sampling: hull")):
                key = shown = label.split(" (")[0]
            elif ": V <= " in label or ": inset (" in label:  # a certificate
                key = label.split(":")[0]
                shown = f"{key} (levels: table.md)"
            else:
                key = shown = label
            handles.setdefault(key, (h, shown))
        ax.set_title(f"{v.name}: {offset_text(v.closed_loop.system, v)}", fontsize=10)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    # One legend for all panels (areas per panel are in table.md).
    fig.legend([h for h, _ in handles.values()], [lab for _, lab in handles.values()], loc="lower center",
               ncol=3, fontsize=8, framealpha=0.9)
    a, b = problem.spec.slice_states
    fig.suptitle(f"{problem.spec.name}: ROA of each controller on the same plant, {a}-{b} slice (areas in table.md)",
                 fontsize=12)
    height = 5.8 * rows + 1.6
    fig.tight_layout(rect=(0, 1.4 / height, 1, 1 - 0.45 / height), h_pad=3.0)  # the top strip: the title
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
