"""Are the quadrotor's "diverged" points real?  The payload rays estimate's points, classified
again with smaller RK4 steps, Dormand-Prince and CVODES; writes results/rk4_artefact.md.

Not a test (about 3 minutes on 2 cores).  The README's paragraph on the RK4 artefact quotes
this file.

    python benchmarks/rk4_artefact.py
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from casroa.atomic import write_text_atomic
from casroa.backends import ThreadPool
from casroa.engines import make_simulator
from casroa.problems import build_problem, load_problem
from casroa.roa.rays import estimate_rays
from casroa.simulate.settings import Outcome

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "results" / "rk4_artefact.md"))
    ap.add_argument("--cvodes-every", type=int, default=10, help="CVODES on every k-th converged point")
    args = ap.parse_args(argv)

    problem = build_problem(load_problem(ROOT / "problems" / "planar_quadrotor_payload.toml"))
    v = problem.main
    base = problem.spec.simulation
    t0 = time.perf_counter()
    with ThreadPool(2) as pool:
        rays = estimate_rays(make_simulator(v.closed_loop, v.converged_set, base, backend=pool), v.slice, problem.spec.estimator_settings["rays"])
        X0 = v.slice.lift(rays.points)
        ref = rays.outcomes
        rows = []
        for label, settings in (
                (f"RK4, dt = {base.dt / 2:g}", dataclasses.replace(base, dt=base.dt / 2)),
                (f"RK4, dt = {base.dt / 4:g}", dataclasses.replace(base, dt=base.dt / 4)),
                ("dopri5, rtol = atol = 1e-6", dataclasses.replace(base, method="dopri5"))):
            res = make_simulator(v.closed_loop, v.converged_set, settings, backend=pool).run(X0)
            rows.append((label, res.outcome, np.arange(len(X0))))
    conv = np.flatnonzero(ref == Outcome.CONVERGED)[::args.cvodes_every]
    div = np.flatnonzero(ref == Outcome.DIVERGED)
    picked = np.concatenate([conv, div])
    cv = make_simulator(v.closed_loop, v.converged_set, dataclasses.replace(base, method="cvodes")).run(X0[picked])
    rows.append((f"CVODES (BDF, 1e-6), every {args.cvodes_every}th converged point and every diverged one",
                 cv.outcome, picked))
    n_div = int(np.sum(ref == Outcome.DIVERGED))
    lines = [
        "# Is RK4's 'diverged' real? The payload rays points, classified again",
        "",
        f"Command: `python benchmarks/rk4_artefact.py`. {os.cpu_count()} cores; "
        f"{time.perf_counter() - t0:.0f} s. Points: the {len(X0)} points of the 256-ray payload estimate "
        f"(RK4, dt = {base.dt:g}): {int(np.sum(ref == Outcome.CONVERGED))} converged, {n_div} diverged, "
        f"{int(np.sum(ref == Outcome.UNDECIDED))} undecided.",
        "",
        "| method | points | diverged | of RK4's diverged, still diverged | converged set equal to RK4's (on these points) |",
        "|---|---|---|---|---|",
    ]
    for label, out, idx in rows:
        was_div = ref[idx] == Outcome.DIVERGED
        same_conv = bool(np.array_equal(out == Outcome.CONVERGED, ref[idx] == Outcome.CONVERGED))
        lines.append(f"| {label} | {len(idx)} | {int(np.sum(out == Outcome.DIVERGED))} | "
                     f"{int(np.sum(out[was_div] == Outcome.DIVERGED))} of {int(was_div.sum())} | {same_conv} |")
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(Path(args.out), text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
