"""Slice ROA figures in the manner of the paper's Fig. 2, and the training loss (Fig. 3)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from casroa.atomic import write_atomic
from casroa.simulate.settings import Outcome, SimulationSettings
from casroa.simulate.trajectory import simulate_trajectory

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


def _pick_starts(points: np.ndarray, outcomes: np.ndarray, n: int) -> np.ndarray:
    conv = points[outcomes == Outcome.CONVERGED]
    if n <= 0 or conv.size == 0:
        return conv[:0]
    # Spread the starts around the centre: one per angular sector, the farthest in it.
    c = conv.mean(axis=0)
    ang = np.arctan2(*(conv - c).T[::-1])
    picks = []
    for k in range(n):
        lo, hi = -np.pi + 2 * np.pi * k / n, -np.pi + 2 * np.pi * (k + 1) / n
        sel = np.flatnonzero((ang >= lo) & (ang < hi))
        if sel.size:
            picks.append(sel[np.argmax(np.linalg.norm(conv[sel] - c, axis=1))])
    return conv[picks]


def draw_roa(ax, variant, results: Sequence, settings: SimulationSettings, *, trajectories: int = 6,
             legend: bool = True) -> None:
    """Every estimator's boundary, sampled points by outcome, trajectories with velocity arrows."""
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
    pts_src = samp if samp is not None else (rays if rays is not None else grid)
    if samp is not None and samp.boundary.shape[0] >= 3:
        h = np.vstack([samp.boundary, samp.boundary[:1]])
        ax.plot(h[:, 0], h[:, 1], "-", color="red", lw=1.5,
                label=f"convex hull, seed {samp.draws[0].seed} (area {samp.draws[0].area:,.4g})")
    if pts_src is not None:
        P, O = pts_src.points, pts_src.outcomes
        if P.shape[0] > 2000:
            P, O = P[:: P.shape[0] // 2000 + 1], O[:: O.shape[0] // 2000 + 1]
        for o, col in COLOURS.items():
            sel = O == o
            if sel.any():
                ax.scatter(P[sel, 0], P[sel, 1], s=9, color=col, label=f"{o.name.lower()} ({pts_src.name})", zorder=3)
        f_cl = variant.closed_loop.function()
        span = np.ptp(np.vstack([P, sl.centre2[None, :]]), axis=0).max()
        arrow_len = 0.03 * span if span > 0 else 1.0
        for start in _pick_starts(P, O, trajectories):
            _, X = simulate_trajectory(variant.closed_loop, sl.lift(start)[0], settings, variant.target)
            xy = X[:, list(sl.indices)]
            line, = ax.plot(xy[:, 0], xy[:, 1], lw=1, zorder=4)
            k = np.linspace(0, len(X) - 1, 12).astype(int)
            V = np.asarray(f_cl(X[k].T)).T[:, list(sl.indices)]
            # Arrows show the direction of the velocity; a fixed length keeps fast starts readable.
            V = arrow_len * V / np.maximum(np.linalg.norm(V, axis=1, keepdims=True), 1e-300)
            ax.quiver(xy[k, 0], xy[k, 1], V[:, 0], V[:, 1], color=line.get_color(), angles="xy",
                      scale_units="xy", scale=1, width=0.003, zorder=5)
    ax.plot(*sl.centre2, "k*", ms=12, label="x*", zorder=6)
    ax.set_xlabel(sl.state_names[0])
    ax.set_ylabel(sl.state_names[1])
    ax.set_aspect("equal", adjustable="datalim")
    if legend:
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    ax.grid(alpha=0.3)


def plot_roa(variant, results: Sequence, path, *, settings: SimulationSettings, trajectories: int = 6,
             title_prefix: str = ""):
    """One variant's slice ROA figure, written atomically."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 7))
    draw_roa(ax, variant, results, settings, trajectories=trajectories)
    sl = variant.slice
    ax.set_title(f"{title_prefix}: ROA in the {sl.state_names[0]}-{sl.state_names[1]} slice through x*")
    fig.tight_layout()
    return _save(fig, path)


def plot_comparison(problem, results: Mapping[str, Sequence], path, *, trajectories: bool = True):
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
        draw_roa(ax, v, results.get(v.name, ()), problem.spec.simulation,
                 trajectories=problem.spec.plot_trajectories if trajectories else 0, legend=True)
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
