"""How fast is the volume estimator's ground truth?  90,000 samples of a 2-state benchmark simulated
to their outcome with casroa's compiled RK4 on 2 threads, against a ``scipy.integrate.solve_ivp``
loop (RK45 with events for the same converged set and bound) on a subsample, in the same run;
writes results/volume_speed.md.

Not a test (about 20 s on 2 cores).

    python benchmarks/volume_speed.py [--problems FILE ...]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy.integrate

from casroa.atomic import write_text_atomic
from casroa.backends import ThreadPool
from casroa.problems import build_problem, load_problem
from casroa.roa.volume import volume_samples
from casroa.simulate.settings import Outcome

ROOT = Path(__file__).resolve().parent.parent


def ivp_outcome(f, target, bound: float, horizon: float, x0: np.ndarray) -> int:
    """The same rule as casroa's stepper, with solve_ivp's event location instead of fixed steps."""
    def entered(t, x):
        d = x - target.centre
        return d @ target.P @ d - target.level
    entered.terminal = True

    def left(t, x):
        return bound - np.max(np.abs(x))
    left.terminal = True

    if entered(0, x0) <= 0:
        return int(Outcome.CONVERGED)
    sol = scipy.integrate.solve_ivp(lambda t, x: f(x), (0.0, horizon), x0, events=(entered, left),
                                    rtol=1e-6, atol=1e-9)
    if sol.t_events[0].size:
        return int(Outcome.CONVERGED)
    if sol.t_events[1].size or not np.isfinite(sol.y).all():
        return int(Outcome.DIVERGED)
    return int(Outcome.UNDECIDED)


def measure(path: Path, subsample: int, repeats: int) -> tuple[list[str], str]:
    """Table rows for one problem (casroa, solve_ivp) and a sentence on the outcomes."""
    problem = build_problem(load_problem(path))
    v, spec = problem.main, problem.spec
    X = volume_samples(spec.estimator_settings["volume"])
    with ThreadPool(2) as pool:
        sim = v.simulator(spec.simulation, backend=pool)
        sim.run(X[:64])  # compile (cached) and load before timing
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = sim.run(X)
            times.append(time.perf_counter() - t0)
    t_casroa = min(times)
    fn = v.closed_loop.function()
    f = lambda x: np.asarray(fn(x)).ravel()  # noqa: E731 - the loop the ratio is measured against
    sub = np.linspace(0, X.shape[0] - 1, subsample).astype(int)
    s = spec.simulation
    t0 = time.perf_counter()
    ivp = np.array([ivp_outcome(f, v.converged_set, s.divergence_bound, s.horizon, X[i]) for i in sub])
    per_ivp = (time.perf_counter() - t0) / len(sub)
    per_casroa = t_casroa / X.shape[0]
    rows = [f"| {spec.name} | casroa compiled RK4, dt = {s.dt:g} s, 2 threads | {X.shape[0]:,} | {t_casroa:.3f} | "
            f"{1e3 * per_casroa:.5f} | 1 |",
            f"| {spec.name} | scipy solve_ivp loop (RK45, rtol 1e-6, events), 1 thread | {len(sub)} | "
            f"{per_ivp * len(sub):.2f} | {1e3 * per_ivp:.3f} | {per_ivp / per_casroa:,.0f} |"]
    agree = int(np.sum(ivp == res.outcome[sub]))
    note = (f"- {spec.name}: the solve_ivp loop would take about {per_ivp * X.shape[0]:,.0f} s for all "
            f"{X.shape[0]:,} samples; it classifies {agree} of its {len(sub)} samples as casroa does. casroa's "
            "counts: " + ", ".join(f"{k} {n}" for k, n in res.counts().items()) + ".")
    return rows, note


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench = ROOT / "problems" / "benchmarks"
    ap.add_argument("--problems", nargs="+", default=[str(bench / f"{n}.toml") for n in
                                                       ("van_der_pol_mu1", "van_der_pol_mu3", "power_system")])
    ap.add_argument("--subsample", type=int, default=200, help="samples the solve_ivp loop simulates")
    ap.add_argument("--repeats", type=int, default=3, help="casroa's time is the best of this many runs")
    ap.add_argument("--out", default=str(ROOT / "results" / "volume_speed.md"))
    args = ap.parse_args(argv)
    rows, notes = [], []
    for path in args.problems:
        r, n = measure(Path(path), args.subsample, args.repeats)
        rows += r
        notes.append(n)
    lines = [
        "# Volume estimator: every sample of a benchmark's domain simulated to its outcome",
        "",
        f"Written by `python benchmarks/volume_speed.py` (Python {platform.python_version()}, "
        f"{os.cpu_count()} cores; casroa on 2 threads, best of {args.repeats}; the solve_ivp loop on an evenly "
        "spaced subsample of the same points, in the same run).",
        "",
        "| problem | simulator | samples | wall time (s) | per sample (ms) | ratio to casroa |",
        "|---|---|---|---|---|---|",
        *rows, "", *notes, "",
    ]
    write_text_atomic(Path(args.out), "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
