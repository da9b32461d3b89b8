"""Slice ROA figures in the manner of the paper's Fig. 2, and the training loss (Fig. 3)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from casroa.atomic import write_atomic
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
        return write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        plt.close(fig)


def draw_roa(ax, variant, results: Sequence, *, trajectories: Sequence[FigureTrajectory] = (),
             legend: bool = True) -> None:
    """Every estimator's boundary, sampled points by outcome, and the given trajectories with
    velocity arrows (see :func:`casroa.roa.figure_trajectories.figure_trajectories`)."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle, Rectangle

    sl = variant.slice
    by_name = {r.name: r for r in results}
    grid = by_name.get("grid")
    if grid is not None:
        inside = grid.cells[grid.cells[:, 3] == 4]
        mixed = grid.cells[(grid.cells[:, 3] > 0) & (grid.cells[:, 3] < 4)]
        ax.add_collection(PatchCollection([Rectangle((x, y), s, s) for x, y, s, _ in inside],
                                          facecolor="tab:green", alpha=0.12, edgecolor="none"))
        ax.add_collection(PatchCollection([Rectangle((x, y), s, s) for x, y, s, _ in mixed],
                                          facecolor="k", alpha=0.5, edgecolor="none"))
        ax.plot([], [], "s", color="k", alpha=0.5, label=f"grid boundary cells (area {grid.area:,.4g})")
    rays = by_name.get("rays")
    if rays is not None:
        b = np.vstack([rays.boundary, rays.boundary[:1]])
        ax.plot(b[:, 0], b[:, 1], "-", color="tab:blue", lw=1.5, label=f"rays boundary (area {rays.area:,.4g})")
        ax.add_patch(Circle(sl.centre2, rays.settings.max_radius, fill=False, ls=":", color="tab:blue", lw=0.8))
    sos = by_name.get("sos")
    if sos is not None and sos.verified:
        e = sos.boundary()
        ax.plot(e[:, 0], e[:, 1], "-", color="tab:purple", lw=1.5,
                label=f"SOS certified V <= {sos.rho:.4g} (area {sos.area:,.4g})")
    if variant.target is not None:
        t = variant.target.slice_boundary(sl.indices)
        ax.plot(t[:, 0], t[:, 1], "--", color="k", lw=1.0, zorder=6,
                label=f"converged set (level proven by {variant.target.method})")
    samp = by_name.get("sampling")
    if samp is not None and samp.boundary.shape[0] >= 3:
        h = np.vstack([samp.boundary, samp.boundary[:1]])
        ax.plot(h[:, 0], h[:, 1], "-", color="red", lw=1.5,
                label=f"convex hull, seed {samp.draws[0].seed} (area {samp.draws[0].area:,.4g})")
    shown = figure_points(results)
    if shown is not None:
        src, P, O = shown
        for o, col in COLOURS.items():
            sel = O == o
            if sel.any():
                ax.scatter(P[sel, 0], P[sel, 1], s=9, color=col, label=f"{o.name.lower()} ({src})", zorder=3)
        span = np.ptp(np.vstack([P, sl.centre2[None, :]]), axis=0).max()
        arrow_len = 0.03 * span if span > 0 else 1.0
        for t in trajectories:
            line, = ax.plot(t.xy[:, 0], t.xy[:, 1], lw=1, zorder=4)
            # Arrows show the direction of the velocity; a fixed length keeps fast starts readable.
            V = arrow_len * t.velocity / np.maximum(np.linalg.norm(t.velocity, axis=1, keepdims=True), 1e-300)
            ax.quiver(t.arrows_at[:, 0], t.arrows_at[:, 1], V[:, 0], V[:, 1], color=line.get_color(), angles="xy",
                      scale_units="xy", scale=1, width=0.003, zorder=5)
    ax.plot(*sl.centre2, "k*", ms=12, label="x*", zorder=6)
    ax.set_xlabel(sl.state_names[0])
    ax.set_ylabel(sl.state_names[1])
    ax.set_aspect("equal", adjustable="datalim")
    if legend:
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    ax.grid(alpha=0.3)


def plot_roa(variant, results: Sequence, path, *, trajectories: Sequence[FigureTrajectory] = (),
             title_prefix: str = ""):
    """One variant's slice ROA figure, written atomically."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 7))
    draw_roa(ax, variant, results, trajectories=trajectories)
    sl = variant.slice
    ax.set_title(f"{title_prefix}: ROA in the {sl.state_names[0]}-{sl.state_names[1]} slice through x*")
    fig.tight_layout()
    return _save(fig, path)


def plot_comparison(problem, results: Mapping[str, Sequence], path, *,
                    trajectories: Mapping[str, Sequence[FigureTrajectory]] | None = None):
    """One panel per controller variant (the paper's Fig. 2(a)/(b) side by side)."""
    plt = _pyplot()
    n = len(problem.variants)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 5.0 * rows), squeeze=False)
    for ax, v in zip(axes.ravel(), problem.variants):
        if v.failure is not None:
            ax.text(0.5, 0.5, f"{v.name}:\nno stable equilibrium near x_des", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_axis_off()
            continue
        draw_roa(ax, v, results.get(v.name, ()), trajectories=(trajectories or {}).get(v.name, ()), legend=True)
        off = v.equilibrium.offset
        ax.set_title(f"{v.name}: x* offset {np.linalg.norm(off):.3g}", fontsize=10)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(f"{problem.spec.name}: ROA of each controller on the same plant", fontsize=12)
    fig.tight_layout()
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
