"""What validated integration costs beside plain simulation, and what stops it, in one run.

For each closed loop, 64 small cells of the slice around x* (side ``cell``, centres on a ring at
``offset`` in the slice's states) are integrated for ``T`` seconds as Lohner sets
(:mod:`casroa.interval.flow`, no target, so every cell runs the whole time), and their centres are
simulated by the problem's own simulator (the compiled RK4 kernel, 2 threads).  Printed per loop:
microseconds per set-step and per trajectory-step and their ratio; the mean step the a priori
enclosure allowed; and, at the end, the remainder's size beside the linear part's (what ends a
cell's integration: ``max_remainder``).  A second table says why the remainder grows: over one
step of the sets at ``T``, the rate at which the Lohner remainder's bound in its QR frame may grow
(``log`` of the largest row sum of ``|Q' M Q|``, per second, ``M`` the middle of the step's
Jacobian enclosure) beside the rate at which ``M`` contracts the loop's own ``P``-norm
(``log ||L' M L'^-1||_2`` per second, ``P = L L'`` the converged set's matrix).  Writes
results/validated_cost.md.  Not a test.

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
]


def measure(name: str, offset: float, cell: float, T: float, step: float) -> dict:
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
                                      split_growth=1e12, max_pieces=1))
    sets = LohnerSets.boxes(C, half, (i, j), generators=2 + 2 * C.shape[1])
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
    few = LohnerSets.boxes(C[:4], half[:4], (i, j), generators=2 + 2 * C.shape[1])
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
    qr_rate, p_rate = _remainder_rates(flow, few, step)
    return {"loop": name.removesuffix(".toml"), "smooth": flow.smooth, "cells": 64,
            "done": int(done.sum()), "set_steps": int(out.steps.sum()),
            "us_per_set_step": 1e6 * validated / max(int(out.steps.sum()), 1),
            "mean_step": T * done.sum() / max(int(out.steps[done].sum()), 1),
            "traj_steps": int(res.steps.sum()), "us_per_traj_step": 1e6 * plain / max(int(res.steps.sum()), 1),
            "rem_over_lin": float((rem / lin).max()), "T": T, "cell": cell, "step": step,
            "qr_rate": qr_rate, "p_rate": p_rate}


def _remainder_rates(flow: ValidatedFlow, sets: LohnerSets, h: float) -> tuple[float, float]:
    """Per second, the largest over ``sets``: the growth of the remainder's bound in its QR frame,
    and the growth (negative: contraction) of the ``P``-norm under the step's matrix ``M``."""
    c, w = sets.c, sets.half_widths()
    hs = np.full(c.shape[0], h)
    blo, bhi, _ = flow._apriori(c - w, c + w, hs)  # the step's own pieces, as ValidatedFlow.step takes them
    M, _ = flow._flow_jacobian(c - w, c + w, blo, bhi, hs, c, sets.A, sets.Q, sets.rho, flow.high)
    MQ = M @ sets.Q
    Q, _ = np.linalg.qr(MQ)
    qr = np.abs(np.swapaxes(Q, 1, 2) @ MQ).sum(axis=2).max(axis=1)
    L = np.linalg.cholesky(flow.P)
    p_norm = np.linalg.norm(L.T @ M @ np.linalg.inv(L.T), 2, axis=(1, 2))
    return float(np.log(qr).max() / h), float(np.log(p_norm).max() / h)


def main() -> None:
    rows = [measure(*loop) for loop in LOOPS]
    lines = ["# Validated integration beside plain simulation",
             "",
             "`python benchmarks/validated_flow.py`: 64 cells per loop on a ring around x*, integrated as Lohner sets "
             "(order 4, 1 on a step whose boxes meet a kink) for T seconds; their centres simulated by the compiled RK4 "
             "kernel (2 threads). One run, one machine.",
             "",
             "| loop | step order | cell side | T (s) | cells reaching T | mean step (s) | us per set-step | "
             "us per trajectory-step | ratio | remainder / linear part at T |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['loop']} | {'4' if r['smooth'] else '4, 1 at a kink'} | {r['cell']:g} | {r['T']:g} | {r['done']} of "
                     f"{r['cells']} | {r['mean_step']:.3g} | {r['us_per_set_step']:.1f} | {r['us_per_traj_step']:.3g} | "
                     f"{r['us_per_set_step'] / r['us_per_traj_step']:,.0f} | {r['rem_over_lin']:.3g} |")
    lines += ["",
              "Why the remainder grows, over one step at T (rates per second; the bound in the QR frame grows by at "
              "most the first, the P-norm of the step's matrix changes by the second, a negative rate contracting):",
              "",
              "| loop | step (s) | remainder bound in the QR frame (1/s) | P-norm of the step's matrix (1/s) |",
              "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['loop']} | {r['step']:g} | {r['qr_rate']:+.3g} | {r['p_rate']:+.3g} |")
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(ROOT / "results" / "validated_cost.md", text)


if __name__ == "__main__":
    main()
