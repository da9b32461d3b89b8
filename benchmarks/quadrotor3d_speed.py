"""The 12-state closed loop of the 3-D quadrotor: casroa's compiled RK4 against numpy, in one run.

Throughput (trajectory-steps per second) of fixed-step RK4, dt = 0.01, on
problems/quadrotor3d.toml's plant (payload and body-frame drag) under the
nominal LQR, with exact trigonometry (the problem's) and with ``taylor3``:
N = 1024 initial states at hover with x, y, z drawn in +-100 m of x* (the
protocol of benchmarks/integrators.py: in 3000 steps, 30 s, no trajectory
finishes, so every method integrates the same N x 3000 steps).  numpy: RK4 vectorised over all N, the
right-hand side emitted as numpy from the same CasADi expression.  casroa: the
compiled kernel on 1 core and on 2 cores.  Issue 14 asks for >= 3e7
trajectory-steps/s per core.  Writes results/quadrotor3d_speed.md.  Not a test
(about a minute).

    python benchmarks/quadrotor3d_speed.py
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from integrators import best_of, cpu_name, numpy_rhs, numpy_rk4  # noqa: E402  (the same baselines)

from casroa.atomic import write_text_atomic  # noqa: E402
from casroa.backends import InProcess, ThreadPool  # noqa: E402
from casroa.c_library import FAST_FLAGS  # noqa: E402
from casroa.compiled.simulator import CompiledBatchSimulator  # noqa: E402
from casroa.problems import build_problem, load_problem  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TARGET = 3e7  # trajectory-steps/s per core (issue 14)


def nominal_loop(trig: str):
    """The problem's nominal variant (no network: the loop integrated is the plant's)."""
    path = ROOT / "problems" / "quadrotor3d.toml"
    text = path.read_text()
    tmp = Path(tempfile.mkdtemp()) / path.name
    tmp.write_text(text.replace('trig = "exact"', f'trig = "{trig}"'))
    spec = load_problem(tmp)
    spec = dataclasses.replace(spec, learning=None, controllers=("nominal",))
    return build_problem(spec).main, spec


def measure(trig: str, n: int, steps: int) -> tuple[list[tuple], float]:
    v, spec = nominal_loop(trig)
    fixed = dataclasses.replace(spec.simulation, horizon=steps * spec.simulation.dt)
    rng = np.random.default_rng(0)
    X0 = np.tile(v.equilibrium.x_star, (n, 1))
    X0[:, :3] += rng.uniform(-100, 100, (n, 3))
    rhs = numpy_rhs(v.closed_loop)
    t_np, X_np = best_of(lambda: numpy_rk4(rhs, X0.T.copy(), fixed.dt, steps), 2)
    rows = [(f"numpy vectorised RK4, trig = {trig}", n * steps / t_np, t_np, 1.0)]
    one = CompiledBatchSimulator(v.closed_loop, v.converged_set, fixed, backend=InProcess())
    one.run(X0)  # compile (cached) and warm up
    t1, r1 = best_of(lambda: one.run(X0), 7)
    rate1 = r1.steps.sum() / t1
    rows.append((f"casroa compiled, 1 core, trig = {trig}", rate1, t1, rate1 / (n * steps / t_np)))
    with ThreadPool(2) as pool:
        two = CompiledBatchSimulator(v.closed_loop, v.converged_set, fixed, backend=pool)
        two.run(X0)
        t2, r2 = best_of(lambda: two.run(X0), 7)
    rate2 = r2.steps.sum() / t2
    rows.append((f"casroa compiled, 2 cores, trig = {trig}", rate2, t2, rate2 / (n * steps / t_np)))
    assert (r1.steps == steps).all(), "a trajectory finished early: the rates would not compare"
    diff = np.abs(r1.final - X_np.T) / np.maximum(1, np.abs(X_np.T))
    return rows, float(diff.max())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--out", default=str(ROOT / "results" / "quadrotor3d_speed.md"))
    args = ap.parse_args(argv)
    rows, agree = [], {}
    for trig in ("exact", "taylor3"):
        r, agree[trig] = measure(trig, args.n, args.steps)
        rows += r
    per_core = {trig: next(rate for name, rate, *_ in rows if name == f"casroa compiled, 1 core, trig = {trig}")
                for trig in agree}
    lines = [
        "# The 12-state closed loop: compiled RK4 against numpy",
        "",
        f"Command: `python benchmarks/quadrotor3d_speed.py`. Machine: {os.cpu_count()} cores, {cpu_name()}; flags "
        f"`{' '.join(FAST_FLAGS)}`. Closed loop: problems/quadrotor3d.toml's plant (0.1 kg payload, body-frame "
        f"drag) under the nominal LQR, RK4 dt = 0.01 s, {args.steps} steps from N = {args.n} states at hover with "
        "x, y, z drawn within 100 m of x* (none finishes: every method integrates every step).",
        "",
        "| method | trajectory-steps/s | / numpy (same trig) | seconds |",
        "|---|---|---|---|",
        *[f"| {name} | {rate:.3g} | {ratio:.1f} | {sec:.3f} |" for name, rate, sec, ratio in rows],
        "",
        "Issue 14's bar, 3e7 trajectory-steps/s per core: "
        + "; ".join(f"trig = {t}: {per_core[t]:.3g} ({'met' if per_core[t] >= TARGET else 'NOT met'})" for t in per_core)
        + ". Final states, compiled (fast-math) against numpy: largest relative difference " + ", ".join(f"{agree[t]:.1e} ({t})" for t in agree) + ".",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    write_text_atomic(Path(args.out), text)


if __name__ == "__main__":
    main()
