"""What validated integration costs beside plain simulation, and what stops it, in one run.

For each closed loop, 64 small cells of the slice around x* (side ``cell``, centres on a ring at
``offset`` in the slice's states) are integrated for ``T`` seconds as Lohner sets
(:mod:`casroa.interval.flow`, no target, so every cell runs the whole time), and their centres are
simulated by the problem's own simulator (the compiled RK4 kernel, 2 threads).  Printed per loop:
microseconds per set-step and per trajectory-step and their ratio; the mean step the a priori
enclosure allowed; and, at the end, the remainder's size beside the linear part's (what ends a
cell's integration: ``max_remainder``).  Every loop is integrated twice, as first-order and as
second-order sets (``set_order = 2``, :mod:`casroa.interval.second_order`; on a loop with kinks a
step whose boxes meet one is linear in the set, from Picard iterates of the flow's Jacobian), the
second's cost printed as a ratio to the first's, measured in the same run.  The size of what a step evaluates is
printed beside (instructions of ``f`` and, for second-order sets, of ``D^3 f``'s nonzeros): it is
what a network in the vector field changes, with how loose the interval enclosure of ``D^2 f`` is
over the box of a set after ``T`` (the box a step evaluates its bounds over), against samples.  Writes results/validated_cost.md.  Not a
test.

    python benchmarks/validated_flow.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from casroa.atomic import write_text_atomic
from casroa.interval.flow import FlowSettings, LohnerSets, ValidatedFlow
from casroa.problems import build_problem, load_problem

ROOT = Path(__file__).resolve().parent.parent

# problem file, ring radius, cell side, integration time (s), largest step (s)
LOOPS = [
    ("van_der_pol_reversed.toml", 1.5, 0.01, 2.0, 0.05),
    ("planar_quadrotor_nominal.toml", 0.5, 0.04, 2.0, 0.01),
    ("planar_quadrotor_payload_exact.toml", 0.5, 0.04, 2.0, 0.01),
    # the nominal model plus the paper's trained network (a tanh network in the vector field)
    ("planar_quadrotor_learned_model.toml", 0.5, 0.04, 2.0, 0.01),
]


def measure(name: str, offset: float, cell: float, T: float, step: float, set_order: int = 1) -> dict:
    problem = build_problem(load_problem(ROOT / "problems" / name))
    v = problem.main
    i, j = v.slice.indices
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    C = np.tile(v.equilibrium.x_star, (64, 1))
    C[:, i] += offset * np.cos(angles)
    C[:, j] += offset * np.sin(angles)
    half = np.zeros_like(C)
    half[:, [i, j]] = cell / 2
    flow = ValidatedFlow(v.closed_loop.rhs, v.closed_loop.x, v.converged_set.V.P,
                         FlowSettings(step=step, horizon=T, max_growth=1e12, max_remainder=1e12,
                                      split_growth=1e12, max_pieces=1, set_order=set_order))
    generators = 2 + (C.shape[1] if set_order == 2 else 2 * C.shape[1])  # as the validated estimator's
    sets = LohnerSets.boxes(C, half, (i, j), generators=generators)
    t0 = time.perf_counter()
    out = flow.integrate(sets, [])
    validated = time.perf_counter() - t0
    done = out.why == "horizon"
    sim = v.simulator(problem.spec.simulation, jobs=2)
    sim.run(C[:2])  # the kernel built and loaded outside the timing
    t0 = time.perf_counter()
    res = sim.run(C)
    plain = time.perf_counter() - t0
    # The sizes at the end: one more integration of a few cells, kept.
    few = LohnerSets.boxes(C[:4], half[:4], (i, j), generators=generators)
    if set_order == 2:
        few = few.with_curvature()
    t, h = 0.0, np.full(4, step)
    while t < T:
        new, ok = flow.step(few, np.minimum(h, T - t))
        if ok.all():
            few, t = new, t + float(np.minimum(h, T - t).min())
        else:
            h = h / 2
            if h.min() < 1e-6:
                break
    lin, rem = few.radii(flow.P)
    # over the box of a set after T (the box a step evaluates over: the set has spread into every state)
    flat = few.flat()  # a second-order set's box is about its flattened centre
    loose = _looseness(flow, flat.c[0], flat.half_widths()[0]) if flow.hess is not None else None
    size = f"{flow.f.n_instructions:,}" + (f"; {flow.third.n_instructions:,}" if set_order == 2 else "")
    return {"instructions": size, "loop": name.removesuffix(".toml"), "smooth": flow.smooth, "set_order": set_order, "cells": 64,
            "done": int(done.sum()), "set_steps": int(out.steps.sum()),
            "us_per_set_step": 1e6 * validated / max(int(out.steps.sum()), 1),
            "mean_step": T * done.sum() / max(int(out.steps[done].sum()), 1),
            "traj_steps": int(res.steps.sum()), "us_per_traj_step": 1e6 * plain / max(int(res.steps.sum()), 1),
            "rem_over_lin": float((rem / lin).max()), "T": T, "cell": cell, "loose": loose}


def _looseness(flow, c, half, n: int = 400) -> tuple[float, float]:
    """How much wider than the truth the interval enclosure of ``D^2 f`` is over a box ``c +- half``: per
    entry, the enclosure's largest magnitude over the largest magnitude at ``n`` sampled points of
    the box (entries above 1e-3 of the largest there, so a near-zero one does not decide it); median
    and largest.  1 is tight; the samples may miss the true largest, so the ratio may overstate the
    enclosure's excess a little, never hide it.  It sets how fast a cell's remainder grows."""
    lo, hi = flow._eval(flow.hess, (c - half)[None], (c + half)[None])
    box = np.maximum(np.abs(lo[0]), np.abs(hi[0]))
    pts = c + (np.random.default_rng(0).random((n, c.size)) * 2 - 1) * half
    a, b = flow._eval(flow.hess, pts, pts)
    true = np.maximum(np.abs(a), np.abs(b)).max(axis=0)
    some = true > 1e-3 * true.max()
    ratio = box[some] / true[some]
    return float(np.median(ratio)), float(ratio.max())


def _loose(pair) -> str:
    return "-" if pair is None else f"{pair[0]:.3g}, {pair[1]:.3g}"


def main() -> None:
    rows = []
    for loop in LOOPS:
        rows.append(measure(*loop))
        rows.append(measure(*loop, set_order=2))
        rows[-1]["vs_first"] = rows[-1]["us_per_set_step"] / rows[-2]["us_per_set_step"]
    lines = ["# Validated integration beside plain simulation",
             "",
             "`python benchmarks/validated_flow.py`: 64 cells per loop on a ring around x*, integrated as Lohner sets "
             "(order 4; on a step whose boxes meet a kink, first order: the flow's Jacobian from six Picard iterates) for T seconds; their centres simulated by the compiled RK4 "
             "kernel (2 threads). One run, one machine.",
             "",
             "| loop | step order | set order | instructions (f; D^3 f) | cell side | T (s) | cells reaching T | mean step (s) | us per set-step | "
             "us per trajectory-step | ratio | set-step vs first-order sets | remainder / linear part at T | "
             "D^2 f enclosure over a set's box at T / sampled (median, largest) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        vs = f"{r['vs_first']:.2f}x" if "vs_first" in r else "-"
        lines.append(f"| {r['loop']} | {'4' if r['smooth'] else '4, 1 at a kink'} | {r['set_order']} | {r['instructions']} | {r['cell']:g} | "
                     f"{r['T']:g} | {r['done']} of {r['cells']} | {r['mean_step']:.3g} | {r['us_per_set_step']:.1f} | "
                     f"{r['us_per_traj_step']:.3g} | {r['us_per_set_step'] / r['us_per_traj_step']:,.0f} | {vs} | "
                     f"{r['rem_over_lin']:.3g} | {_loose(r['loose'])} |")
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(ROOT / "results" / "validated_cost.md", text)


if __name__ == "__main__":
    main()
