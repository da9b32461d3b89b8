"""The SOS program of the nominal quadrotor, solved several ways, timed in one run (the table is
also written to results/sos_solvers.md).

For each multiplier ("scaled", "identity") and each solver (Clarabel with the
faer or qdldl direct solver, SCS), prints the SDP optimum rho, build and solve
time, and each solve time as a ratio of the first solver's in the same run.
Not a test.  Examples:

    python benchmarks/sos_solvers.py                       # degree-1 lambda, everything
    python benchmarks/sos_solvers.py --lambda-degree 3 --multipliers identity \\
        --solvers clarabel-faer --time-limit 900            # the slow case, capped
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from casroa.atomic import write_text_atomic
from casroa.problems import build_problem, load_problem
from casroa.poly.extract import loop_polynomials
from casroa.certificates.quadratic_sos.program import build_program
from casroa.certificates.quadratic_sos.solve import _programme

ROOT = Path(__file__).resolve().parent.parent
SOLVERS = {
    "clarabel-faer": ("CLARABEL", {"direct_solve_method": "faer"}),
    "clarabel-qdldl": ("CLARABEL", {"direct_solve_method": "qdldl"}),
    "scs": ("SCS", {"eps": 1e-9, "max_iters": 200000}),
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lambda-degree", type=int, default=1)
    ap.add_argument("--multipliers", default="scaled,identity")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--time-limit", type=float, default=None, help="seconds per Clarabel solve")
    ap.add_argument("--out", default=str(ROOT / "results" / "sos_solvers.md"), help="where the table is written")
    args = ap.parse_args(argv)
    command = "python benchmarks/sos_solvers.py" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:]) if not a.startswith("--out"))

    p = build_problem(load_problem(ROOT / "problems" / "planar_quadrotor_nominal.toml"))
    S = p.lqr.S
    lines = ["# SOS solvers on the nominal quadrotor's program", "",
             f"Command: `{command}`. {os.cpu_count()} cores, lambda degree {args.lambda_degree}.", "",
             "| multiplier | solver | status | rho (SDP optimum) | build (s) | solve (s) | solve / first |",
             "|---|---|---|---|---|---|---|"]
    print("\n".join(lines))
    for multiplier in args.multipliers.split(","):
        scale = 1 / np.sqrt(np.diag(S)) if multiplier == "scaled" else np.ones(6)
        t0 = time.perf_counter()
        polys, _, _, _ = loop_polynomials(p.closed_loop, p.equilibrium.x_star, None, scale)
        prog = build_program(polys, S * np.outer(scale, scale), lambda_degree=args.lambda_degree)
        build = time.perf_counter() - t0
        base = None
        for label in args.solvers.split(","):
            solver, opts = SOLVERS[label]
            opts = dict(opts)
            if args.time_limit and solver == "CLARABEL":
                opts["time_limit"] = args.time_limit
            problem, rho, *_ = _programme(prog, None)
            t0 = time.perf_counter()
            try:
                problem.solve(solver=solver, **opts)
                status = problem.status
            except Exception as exc:  # a benchmark reports a failed solve and goes on
                status = f"failed ({type(exc).__name__})"
            dt = time.perf_counter() - t0
            base = base or dt
            value = "-" if rho.value is None else f"{float(rho.value):.6f}"
            lines.append(f"| {multiplier} | {label} | {status} | {value} | {build:.2f} | {dt:.1f} | {dt / base:.2f} |")
            print(lines[-1], flush=True)
    write_text_atomic(Path(args.out), "\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
