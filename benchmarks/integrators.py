"""Integrating the payload closed loop five ways, and the whole 256-ray estimate, timed in one run.

Throughput (trajectory-steps per second) of fixed-step RK4, dt = 0.01, on the
planar quadrotor with payload and drag under the nominal LQR, N = 1024 initial
states in the paper's +-250 m box, 1000 steps (10 s, no trajectory finishes):

* a per-trajectory ``scipy.integrate.solve_ivp`` loop (RK45, default
  tolerances; as papers do it; counted as the RK4 steps it replaces),
* numpy vectorised RK4 over all N (the right-hand side emitted as numpy from
  the same CasADi expression),
* CasADi's VM, the stepper mapped over the batch (1 thread),
* CasADi's own C code generator for the same stepper, compiled with casroa's
  flags and called one trajectory at a time from a C loop (the alternative to
  emitting the expression graph as vectorisable statements, which casroa does),
* casroa's compiled kernel on 1 and 2 cores, and on 1 core for the same plant
  with exact sin/cos and for the learned model (network inside) in the loop.

Then the payload problem's 256-ray, 0.5 m ``rays`` estimate end to end: compiled
with a cold and a warm kernel cache, and CasADi's VM in-process (2 threads), with
their areas; and the steps per trajectory of RK4, dopri5 and CVODES on a sample
of its points.  Prints a markdown table and writes it to results/benchmarks.md.
Not a test.  ``--quick`` skips the CasADi VM ray estimate (about a minute).

    python benchmarks/integrators.py
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.integrate
import scipy.special

from casroa.backends import InProcess, ThreadPool
from casroa.cache_dirs import network_cache_dir
from casroa.c_library import FAST_FLAGS, find_compiler
from casroa.compiled.emit import emit_statements
from casroa.compiled.simulator import CompiledBatchSimulator
from casroa.control import close_loop, find_equilibrium
from casroa.problems import build_problem, load_problem
from casroa.atomic import write_text_atomic
from casroa.roa.rays import estimate_rays
from casroa.simulate import CasadiBatchSimulator
from casroa.certificates.converged_set import prove_converged_set
from casroa.simulate.cvodes import CvodesBatchSimulator
from casroa.simulate.rk4 import rk4_step
from casroa.simulate.steppers import build_stepper

ROOT = Path(__file__).resolve().parent.parent


def numpy_rhs(closed_loop):
    """The closed loop's right-hand side as numpy code acting on columns (nx, N)."""
    f = closed_loop.function()
    nx = closed_loop.nx
    lines, _ = emit_statements(f, [[f"X[{i}]" for i in range(nx)]], [[f"out[{i}]" for i in range(nx)]],
                               language="numpy")
    body = "\n".join("    " + line for line in lines)
    code = f"def rhs(X):\n    out = [None] * {nx}\n{body}\n    return np.array(np.broadcast_arrays(*out))\n"
    scope = {"np": np, "scipy": scipy}
    exec(code, scope)
    return scope["rhs"]


def numpy_rk4(rhs, X, dt, steps):
    for _ in range(steps):
        X = rk4_step(rhs, X, dt)  # casroa's RK4 is plain arithmetic: it runs on numpy arrays too
    return X


def casadi_codegen_runner(stepper):
    """CasADi-generated C of the stepper, called per trajectory in a C loop, via ctypes."""
    import casadi as ca
    import ctypes

    from casroa.c_library import build_library

    f = stepper.step
    cg = ca.CodeGenerator("casroa_cg_step.c", {"with_header": False})
    cg.add(f)
    driver = f"""
void casroa_cg_run(long n, double *Z, long steps) {{
    const casadi_real *arg[{f.sz_arg()}]; casadi_real *res[{f.sz_res()}];
    casadi_int iw[{f.sz_iw() + 1}]; casadi_real w[{f.sz_w() + 1}];
    casadi_real zn[{stepper.nz}], run;
    for (long r = 0; r < n; r++) {{
        casadi_real *z = Z + r * {stepper.nz};
        for (long k = 0; k < steps; k++) {{
            arg[0] = z; res[0] = zn; res[1] = &run;
            casroa_step(arg, res, iw, w, 0);
            for (int i = 0; i < {stepper.nz}; i++) z[i] = zn[i];
            if (run == 0) break;
        }}
    }}
}}
"""
    lib = ctypes.CDLL(str(build_library(cg.dump() + driver, "casadi_codegen_bench", FAST_FLAGS).path))
    lib.casroa_cg_run.argtypes = [ctypes.c_long, ctypes.POINTER(ctypes.c_double), ctypes.c_long]

    def run(Z, steps):
        Z = np.ascontiguousarray(Z, dtype=float)
        lib.casroa_cg_run(Z.shape[0], Z.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), steps)
        return Z
    return run


def _exact_trig_file(path: Path) -> Path:
    text = path.read_text()
    assert 'trig = "taylor3"' in text
    out = Path(tempfile.mkdtemp()) / path.name
    out.write_text(text.replace('trig = "taylor3"', 'trig = "exact"'))
    return out


def best_of(fn, repeats):
    """Shortest of ``repeats`` runs: this machine's other load only ever adds time."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024, help="trajectories in the throughput runs")
    ap.add_argument("--steps", type=int, default=3000, help="RK4 steps in the throughput runs")
    ap.add_argument("--quick", action="store_true", help="skip the CasADi VM ray estimate")
    ap.add_argument("--out", default=str(ROOT / "results" / "benchmarks.md"))
    args = ap.parse_args(argv)

    spec = load_problem(ROOT / "problems" / "planar_quadrotor_payload.toml")
    problem = build_problem(spec)
    v = problem.main
    cl, target = v.closed_loop, v.converged_set
    dt, steps, n = spec.simulation.dt, args.steps, args.n
    fixed = dataclasses.replace(spec.simulation, horizon=steps * dt)
    rng = np.random.default_rng(0)
    X0 = np.tile(v.equilibrium.x_star, (n, 1))
    X0[:, [0, 2]] = rng.uniform(-250, 250, (n, 2))
    rows = []  # (method, traj-steps/s, seconds, note)

    rhs = numpy_rhs(cl)
    n_ivp = 8
    t_ivp, _ = best_of(lambda: [scipy.integrate.solve_ivp(lambda t, x: rhs(x[:, None])[:, 0], (0, steps * dt), x0)
                                for x0 in X0[:n_ivp]], 1)
    rows.append(("scipy solve_ivp loop (RK45), per trajectory", n_ivp * steps / t_ivp, t_ivp, f"{n_ivp} trajectories"))

    t_np, X_np = best_of(lambda: numpy_rk4(rhs, X0.T.copy(), dt, steps), 2)
    rows.append(("numpy vectorised RK4", n * steps / t_np, t_np, f"N = {n}"))
    numpy_rate = n * steps / t_np

    vm = CasadiBatchSimulator(cl, target, fixed, jobs=1)
    m = min(n, 256)
    t_vm, r_vm = best_of(lambda: vm.run(X0[:m]), 1)
    rows.append(("CasADi VM map (1 thread)", r_vm.steps.sum() / t_vm, t_vm, f"N = {m}"))

    with tempfile.TemporaryDirectory() as cold_cache:
        os.environ["CASROA_KERNEL_CACHE"] = cold_cache
        stepper = build_stepper(cl, target, fixed)
        cg_run = casadi_codegen_runner(stepper)
        t_cg, Z_cg = best_of(lambda: cg_run(stepper.initial(X0), steps), 2)
        rows.append(("CasADi-generated C (-O3 flags as below), one trajectory per call", n * steps / t_cg, t_cg,
                     f"N = {n}"))
        t0 = time.perf_counter()
        one = CompiledBatchSimulator(cl, target, fixed, backend=InProcess())
        t_build_cold = time.perf_counter() - t0
        one.run(X0)  # warm-up: first-touch page faults, thread start
        t_c1, r_c1 = best_of(lambda: one.run(X0), 15)
        rows.append(("casroa compiled, 1 core", r_c1.steps.sum() / t_c1, t_c1, f"N = {n}"))
        # The same plant with exact sin/cos (glibc's vector sin/cos inside the kernel).
        exact_spec = load_problem(_exact_trig_file(spec.path))
        ev = build_problem(exact_spec).main
        exact = CompiledBatchSimulator(ev.closed_loop, ev.converged_set, fixed)
        exact.run(X0)
        t_ex, r_ex = best_of(lambda: exact.run(X0), 15)
        rows.append(("casroa compiled, 1 core, trig = exact (vector sin/cos)", r_ex.steps.sum() / t_ex, t_ex,
                     f"N = {n}"))
        # A closed loop with the learned network inside (the learned model under the re-designed
        # controller): 4 network evaluations per step, tanh through libmvec.
        lspec = load_problem(ROOT / "problems" / "planar_quadrotor_learned.toml")
        lp = build_problem(lspec, cache_dir=network_cache_dir())
        redesigned = {x.name: x for x in lp.variants}["redesigned"]
        lloop = close_loop(lp.learning.model, redesigned.closed_loop.controller)
        leq = find_equilibrium(lloop, np.zeros(6))
        ltarget = prove_converged_set(lloop, leq)
        LX0 = X0 - v.equilibrium.x_star + leq.x_star
        lsim = CompiledBatchSimulator(lloop, ltarget, fixed)
        lsim.run(LX0)
        t_l, r_l = best_of(lambda: lsim.run(LX0), 5)
        lvm = CasadiBatchSimulator(lloop, ltarget, fixed, jobs=1)
        t_lvm, r_lvm = best_of(lambda: lvm.run(LX0[:64]), 1)
        rows.append(("CasADi VM map, 1 thread, learned model in the loop", r_lvm.steps.sum() / t_lvm, t_lvm,
                     "N = 64; 5-30-15-2 tanh network"))
        rows.append(("casroa compiled, 1 core, learned model in the loop", r_l.steps.sum() / t_l, t_l,
                     f"N = {n}; same network"))
        with ThreadPool(2) as pool:
            two = CompiledBatchSimulator(cl, target, fixed, backend=pool)
            two.run(X0)
            t_c2, r_c2 = best_of(lambda: two.run(X0), 15)
        rows.append(("casroa compiled, 2 cores (thread pool)", r_c2.steps.sum() / t_c2, t_c2, f"N = {n}"))
        agree = float(np.max(np.abs(r_c1.final - X_np.T) / np.maximum(1, np.abs(X_np.T))))

        # The whole 256-ray estimate, cold and warm cache.
        os.environ["CASROA_KERNEL_CACHE"] = tempfile.mkdtemp(dir=cold_cache)
        with ThreadPool(2) as pool:
            t0 = time.perf_counter()
            sim = CompiledBatchSimulator(cl, target, spec.simulation, backend=pool)
            compile_s = sim.compile_seconds
            cold = estimate_rays(sim, v.slice, spec.estimator_settings["rays"])
            t_cold = time.perf_counter() - t0
            t0 = time.perf_counter()
            sim = CompiledBatchSimulator(cl, target, spec.simulation, backend=pool)
            warm = estimate_rays(sim, v.slice, spec.estimator_settings["rays"])
            t_warm = time.perf_counter() - t0
            sample = v.slice.lift(warm.points[::20])
            t0 = time.perf_counter()
            per_method = {"rk4": sim.run(sample)}
            t_rk4 = time.perf_counter() - t0
            dp = CompiledBatchSimulator(cl, target, dataclasses.replace(spec.simulation, method="dopri5"),
                                        backend=pool)
            t0 = time.perf_counter()
            per_method["dopri5 (rtol = atol = 1e-6)"] = dp.run(sample)
            t_dp = time.perf_counter() - t0
        cv = CvodesBatchSimulator(cl, target, dataclasses.replace(spec.simulation, method="cvodes"))
        t0 = time.perf_counter()
        cv_sample = sample[:48]
        per_method["cvodes (BDF, rtol = atol = 1e-6)"] = cv.run(cv_sample)
        t_cv = time.perf_counter() - t0
    os.environ.pop("CASROA_KERNEL_CACHE")

    vm_rays = None
    if not args.quick:
        t0 = time.perf_counter()
        vm_rays = estimate_rays(CasadiBatchSimulator(cl, target, spec.simulation, jobs=2), v.slice, spec.estimator_settings["rays"])
        t_vm_rays = time.perf_counter() - t0

    gcc = find_compiler() or "none"
    gcc_version = subprocess.run([gcc, "--version"], capture_output=True, text=True).stdout.splitlines()[0] \
        if gcc != "none" else "none"
    lines = [
        "# Integrator benchmarks",
        "",
        f"Command: `python benchmarks/integrators.py{' --quick' if args.quick else ''}`. Machine: {os.cpu_count()} "
        f"cores, {cpu_name()}; {gcc_version}; flags `{' '.join(FAST_FLAGS)}`. Problem: "
        f"planar_quadrotor_payload, RK4 dt = {dt}, {steps} steps from N = {n} states in the +-250 m box.",
        "",
        "| method | trajectory-steps/s | / numpy | seconds | |",
        "|---|---|---|---|---|",
    ]
    # The learned-model rows integrate another closed loop: a ratio to numpy on the payload loop would mislead.
    lines += [f"| {name} | {rate:.3g} | {'-' if 'learned' in name else f'{rate / numpy_rate:.2f}'} | {sec:.3f} | "
              f"{note} |" for name, rate, sec, note in rows]
    lines += [
        "",
        f"Two cores / one core (compiled): {t_c1 / t_c2:.2f}x. Compiled (fast-math) final states against numpy RK4 "
        f"after {steps} steps: largest relative difference {agree:.1e}. Kernel build with a cold cache "
        f"(emit + gcc + load): {t_build_cold:.2f} s.",
        "",
        "## The 256-ray, 0.5 m rays estimate of the payload slice, end to end (2 cores)",
        "",
        "| engine | seconds | area (m^2) | simulated points |",
        "|---|---|---|---|",
        f"| compiled, cold kernel cache (gcc {compile_s:.2f} s included) | {t_cold:.2f} | {cold.area:,.1f} | "
        f"{cold.points.shape[0]} |",
        f"| compiled, warm kernel cache | {t_warm:.2f} | {warm.area:,.1f} | {warm.points.shape[0]} |",
    ]
    if vm_rays is not None:
        lines.append(f"| CasADi VM, in-process, 2 threads | {t_vm_rays:.2f} | {vm_rays.area:,.1f} | "
                     f"{vm_rays.points.shape[0]} |")
        lines += ["", f"Warm compiled / CasADi VM: {t_vm_rays / t_warm:.0f}x faster; area difference "
                      f"{abs(warm.area - vm_rays.area):.3g} m^2 (the ray tolerance is {spec.estimator_settings['rays'].tolerance} m)."]
    lines += [
        "",
        f"## Steps per trajectory on every 20th point of that estimate ({sample.shape[0]} points; CVODES on "
        f"the first {cv_sample.shape[0]})",
        "",
        "| method | mean steps, converged | mean steps, all | converged | diverged | undecided | seconds |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, res in per_method.items():
        c = res.counts()
        conv = res.converged
        sec = dict(zip(per_method, (t_rk4, t_dp, t_cv)))[name]
        lines.append(f"| {name} | {res.steps[conv].mean():.0f} | {res.steps.mean():.0f} | {c['converged']} | "
                     f"{c['diverged']} | {c['undecided']} | {sec:.2f} |")
    rk4_conv = per_method["rk4"].converged
    dp_conv = per_method["dopri5 (rtol = atol = 1e-6)"].converged
    cv_conv = per_method["cvodes (BDF, rtol = atol = 1e-6)"].converged
    lines += ["", f"Converged sets equal to RK4's: dopri5 {bool(np.array_equal(dp_conv, rk4_conv))}, CVODES "
                  f"{bool(np.array_equal(cv_conv, rk4_conv[:len(cv_conv)]))}. CVODES steps are its internal "
                  "BDF steps; dopri5 counts rejected attempts too."]
    text = "\n".join(lines) + "\n"
    print(text)
    write_text_atomic(Path(args.out), text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
