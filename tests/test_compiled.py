"""The compiled engine against CasADi's VM, the emitter, the compiler cache and the fallback."""

import dataclasses
import logging
import platform
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from casroa.certificates.converged_set import prove_converged_set
from casroa.c_library import FAST_FLAGS, STRICT_FLAGS, CompileError, build_library
from casroa.compiled.emit import UnsupportedExpression, emit_statements
from casroa.compiled.simulator import CompiledBatchSimulator
from casroa.engines import make_simulator
from casroa.roa import RaySettings, estimate_rays
from casroa.roa.slice import Slice2D
from casroa.simulate import CasadiBatchSimulator, Outcome, SimulationSettings
from casroa.simulate.cvodes import CvodesBatchSimulator

SHORT = SimulationSettings(dt=0.01, horizon=300.0)


@pytest.fixture(scope="module")
def payload(payload_loop):
    cl, eq = payload_loop
    target = prove_converged_set(cl, eq)
    rng = np.random.default_rng(1)
    X0 = np.tile(eq.x_star, (64, 1))
    X0[:, 0] += rng.uniform(-300, 300, 64)
    X0[:, 2] += rng.uniform(-300, 300, 64)
    return cl, eq, target, X0


def test_emitted_numpy_matches_casadi_for_every_translated_operation():
    x = ca.SX.sym("x", 3)
    e = ca.vertcat(
        ca.sin(x[0]) * ca.cos(x[1]) + ca.tanh(x[2]) - ca.exp(-x[0] ** 2) + ca.log(1 + x[1] ** 2),
        ca.sqrt(1 + x[0] ** 2) / (2 + ca.fabs(x[1])) + x[2] ** 3 - x[0] ** 7 + ca.atan2(x[0], x[1]),
        ca.if_else(x[0] > x[1], x[2], -x[2]) + ca.fmin(x[0], x[1]) * ca.fmax(x[1], x[2]) + ca.sign(x[2]),
        ca.power(ca.fabs(x[0]) + 1, 1.5) + ca.atan(x[1]) + ca.sinh(x[2] / 3) + ca.erf(x[0]) + ca.floor(x[1]),
        0 * x[0],  # a structural zero must still be written
    )
    f = ca.Function("f", [x], [e])
    lines, work = emit_statements(f, [[f"X[{i}]" for i in range(3)]], [[f"out[{i}]" for i in range(5)]],
                                  language="numpy")
    X = np.random.default_rng(0).normal(size=(3, 200)) * 2
    out = [None] * 5
    import scipy.special  # noqa: F401  (the emitted erf uses it)
    exec("\n".join(lines), {"np": np, "scipy": scipy, "X": X, "out": out})
    ref = np.asarray(f.map(200)(X))
    np.testing.assert_allclose(np.vstack([np.broadcast_to(o, (200,)) for o in out]), ref, rtol=1e-13, atol=1e-13)


def test_unsupported_operation_is_named():
    x = ca.SX.sym("x", 2)
    f = ca.Function("g", [x], [ca.remainder(x[0], x[1])])
    with pytest.raises(UnsupportedExpression, match="remainder"):
        emit_statements(f, [["a", "b"]], [["o"]])


@pytest.mark.slow
def test_strict_compiled_reproduces_casadi_bit_for_bit(payload):
    cl, eq, target, X0 = payload
    ref = CasadiBatchSimulator(cl, target, SHORT).run(X0)
    got = CompiledBatchSimulator(cl, target, SHORT, flags=STRICT_FLAGS).run(X0)
    assert np.array_equal(got.outcome, ref.outcome)
    assert np.array_equal(got.steps, ref.steps)
    assert np.array_equal(got.final, ref.final)
    assert len(set(ref.outcome.tolist())) == 3  # the batch has all three outcomes


@pytest.mark.slow
@pytest.mark.parametrize("trig", ["taylor3", "exact"])
def test_fast_math_keeps_the_classification_of_a_whole_ray_estimate(payload, trig):
    """The claim behind FAST_FLAGS: the bisection takes the same path, point for point,
    also where sin/cos go through glibc's vector library (trig = "exact")."""
    cl, eq, target, _ = payload
    if trig == "exact":
        cl, eq, target = _exact_trig_loop()
    slice_ = Slice2D.through(["x", "y"], cl.state_names, eq.x_star)
    settings = SimulationSettings(horizon=300.0)
    rays = RaySettings(n_rays=48, tolerance=0.5, max_radius=400.0)
    strict = estimate_rays(CompiledBatchSimulator(cl, target, settings, flags=STRICT_FLAGS), slice_, rays)
    fast = estimate_rays(CompiledBatchSimulator(cl, target, settings, flags=FAST_FLAGS), slice_, rays)
    assert np.array_equal(fast.points, strict.points)
    assert np.array_equal(fast.outcomes, strict.outcomes)
    assert fast.area == strict.area


def _exact_trig_loop():
    from casroa.control import (
        LinearStateFeedback,
        close_loop,
        design_lqr,
        find_equilibrium,
        linearize,
        trim_input,
    )
    from casroa.systems import PayloadDragDisturbance, planar_quadrotor

    model = planar_quadrotor(trig="exact")
    u_eq = trim_input(model, np.zeros(6), ["vy", "omega"], guess=[1, 1])
    lqr = design_lqr(*linearize(model, np.zeros(6), u_eq), [1, 100, 10, 100, 10, 1000], [1e4, 1e4])
    cl = close_loop(model.add(PayloadDragDisturbance(dm=0.1)), LinearStateFeedback(K=lqr.K, u_eq=u_eq,
                                                                                    x_des=np.zeros(6)))
    eq = find_equilibrium(cl, np.zeros(6))
    return cl, eq, prove_converged_set(cl, eq)


def test_non_finite_and_out_of_bound_states_diverge_at_once(payload):
    cl, eq, target, _ = payload
    sim = CompiledBatchSimulator(cl, target, SHORT)
    X0 = np.tile(eq.x_star, (4, 1))
    X0[0, 0], X0[1, 2], X0[2, 4], X0[3, 1] = np.nan, np.inf, -np.inf, 2e4
    res = sim.run(X0)
    assert res.outcome.tolist() == [Outcome.DIVERGED] * 4
    assert res.steps.tolist() == [0] * 4


def test_batch_sizes_and_lane_refill_do_not_change_results(payload):
    """One trajectory alone, a batch shorter than a block, and a long batch agree exactly."""
    cl, eq, target, X0 = payload
    sim = CompiledBatchSimulator(cl, target, SHORT)
    whole = sim.run(X0)
    for rows in ([5], list(range(7)), list(range(58, 64))):
        part = sim.run(X0[rows])
        assert np.array_equal(part.final, whole.final[rows])
        assert np.array_equal(part.steps, whole.steps[rows])


def test_kernel_cache_hits_and_separates_flags(tmp_path):
    src = "double casroa_probe(double x) { return 2 * x; }\n"
    a = build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path)
    b = build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path)
    c = build_library(src, "probe", FAST_FLAGS, cache_dir=tmp_path)
    assert not a.cached and a.compile_seconds > 0
    assert b.cached and b.path == a.path and b.compile_seconds == 0
    assert c.path != a.path
    with pytest.raises(CompileError, match="failed"):
        build_library("this is not C", "broken", cache_dir=tmp_path)


def test_a_truncated_cached_kernel_is_rebuilt_with_a_warning(tmp_path, caplog):
    src = "double casroa_probe(double x) { return 2 * x; }\n"
    a = build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path)
    a.path.write_bytes(a.path.read_bytes()[:100])  # a crash or a full disk while it was copied
    with caplog.at_level(logging.WARNING):
        b = build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path)
    assert not b.cached and b.path == a.path and "discarding the cached kernel" in caplog.text
    assert build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path).cached


def test_native_kernels_are_cached_per_cpu(tmp_path, monkeypatch):
    """A shared cache must not hand an AVX-512 library to an AVX2 host."""
    import casroa.c_library as build

    src = "double casroa_probe(double x) { return 3 * x; }\n"
    here = build_library(src, "probe", FAST_FLAGS, cache_dir=tmp_path).path
    strict_here = build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path).path
    monkeypatch.setattr(build, "_cpu_identity", lambda: "x86_64 another cpu avx2")
    assert build_library(src, "probe", FAST_FLAGS, cache_dir=tmp_path).path != here
    assert build_library(src, "probe", STRICT_FLAGS, cache_dir=tmp_path).path == strict_here


def test_no_compiler_falls_back_to_casadi_with_a_warning(payload, monkeypatch, caplog):
    cl, eq, target, X0 = payload
    monkeypatch.setenv("CC", "")
    with caplog.at_level(logging.WARNING, logger="casroa.engines"):
        sim = make_simulator(cl, target, SHORT)
    assert isinstance(sim, CasadiBatchSimulator)
    assert "no C compiler" in caplog.text
    with pytest.raises(CompileError):
        make_simulator(cl, target, dataclasses.replace(SHORT, engine="compiled"))
    monkeypatch.delenv("CC")
    assert isinstance(make_simulator(cl, target, SHORT), CompiledBatchSimulator)


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["compiled", "casadi"])
def test_dopri5_keeps_the_converged_set_with_fewer_steps(payload, engine):
    cl, eq, target, X0 = payload
    rk4 = make_simulator(cl, target, SHORT).run(X0)
    s = dataclasses.replace(SHORT, method="dopri5", engine=engine, rtol=1e-8, atol=1e-8)
    dp = make_simulator(cl, target, s).run(X0)
    assert np.array_equal(dp.converged, rk4.converged)
    conv = rk4.converged
    assert dp.steps[conv].mean() < 0.5 * rk4.steps[conv].mean()
    # Converged trajectories end inside the target at a time when RK4 is there too (to ~1 s).
    t_dp = make_simulator(cl, target, s).run(X0[conv])
    assert np.all(target.contains(t_dp.final))


def test_dopri5_engines_agree(payload):
    cl, eq, target, X0 = payload
    s = dataclasses.replace(SHORT, method="dopri5", rtol=1e-7, atol=1e-7)
    a = CompiledBatchSimulator(cl, target, s, flags=STRICT_FLAGS).run(X0[:24])
    b = CasadiBatchSimulator(cl, target, s).run(X0[:24])
    assert np.array_equal(a.outcome, b.outcome) and np.array_equal(a.steps, b.steps)
    np.testing.assert_array_equal(a.final, b.final)


def test_cvodes_batches_classify_like_rk4_on_the_converged_set(payload):
    cl, eq, target, X0 = payload
    rk4 = make_simulator(cl, target, SHORT).run(X0[:12])
    cv = CvodesBatchSimulator(cl, target, dataclasses.replace(SHORT, method="cvodes", rtol=1e-8, atol=1e-8))
    res = cv.run(X0[:12])
    assert np.array_equal(res.converged, rk4.converged)
    assert np.all(res.steps[res.converged] > 0)
    assert np.all(res.steps[res.converged] < rk4.steps[res.converged])


@pytest.mark.skipif(platform.machine() != "x86_64" or shutil.which("nm") is None
                    or not platform.libc_ver()[0] == "glibc", reason="libmvec is glibc on x86-64")
def test_sin_and_cos_are_vectorised_through_libmvec():
    """Scalar libm calls inside the lane loop would cost ~10x (they stop gcc vectorising it)."""
    cl, eq, target = _exact_trig_loop()
    sim = CompiledBatchSimulator(cl, target, SHORT)
    symbols = subprocess.run(["nm", "-D", str(sim.library.path)], capture_output=True, text=True).stdout
    undefined = {line.split()[-1].split("@")[0] for line in symbols.splitlines() if " U " in line}
    assert any(s.startswith("_ZGV") and s.endswith("_sin") for s in undefined), undefined
    assert "sin" not in undefined and "sincos" not in undefined


def test_fast_math_off_through_the_factory_is_the_vm_bit_for_bit(payload):
    cl, eq, target, X0 = payload
    s = dataclasses.replace(SHORT, fast_math=False)
    sim = make_simulator(cl, target, s)
    assert isinstance(sim, CompiledBatchSimulator) and "-ffp-contract=off" in sim.flags
    a, b = sim.run(X0[:16]), CasadiBatchSimulator(cl, target, s).run(X0[:16])
    assert np.array_equal(a.final, b.final) and np.array_equal(a.steps, b.steps)


def test_cvodes_is_kept_out_of_threads(payload, caplog):
    from casroa.backends import InProcess, ThreadPool

    cl, eq, target, _ = payload
    with ThreadPool(2) as pool, caplog.at_level(logging.WARNING):
        sim = make_simulator(cl, target, dataclasses.replace(SHORT, method="cvodes"), backend=pool)
    assert isinstance(sim, CvodesBatchSimulator) and isinstance(sim.backend, InProcess)
    assert "not run in threads" in caplog.text


@pytest.mark.parametrize("bad", [{"method": "euler"}, {"engine": "gpu"}, {"rtol": 0.0}, {"max_steps": 0},
                                 {"max_dt": -1.0}])
def test_bad_simulation_settings_are_refused(bad):
    from casroa.errors import ModelError

    with pytest.raises(ModelError, match=next(iter(bad))):
        SimulationSettings(**bad)


def test_adaptive_methods_classify_van_der_pol_like_rk4():
    """A reference problem where RK4 is not near its stability limit: the whole three-way
    classification is the same with dopri5 and CVODES, points hugging the limit cycle included."""
    from casroa.control import NoInput, close_loop, find_equilibrium
    from casroa.systems import van_der_pol_reversed

    cl = close_loop(van_der_pol_reversed(), NoInput())
    eq = find_equilibrium(cl, [0, 0])
    target = prove_converged_set(cl, eq)
    base = SimulationSettings(dt=0.01, horizon=200.0)
    # Radii 0.97 and 1.03 of the limit cycle's along 16 rays (from the 256-ray estimate's boundary).
    slice_ = Slice2D.through(["x1", "x2"], cl.state_names, eq.x_star)
    rays = estimate_rays(make_simulator(cl, target, base), slice_, RaySettings(n_rays=16, tolerance=1e-3,
                                                                               max_radius=4.0))
    X0 = np.vstack([0.97 * rays.boundary, 1.03 * rays.boundary])
    ref = make_simulator(cl, target, base).run(X0)
    assert ref.counts() == {"undecided": 0, "converged": 16, "diverged": 16, "failed": 0}
    for method in ("dopri5", "cvodes"):
        res = make_simulator(cl, target, dataclasses.replace(base, method=method, rtol=1e-8, atol=1e-8)).run(X0)
        assert np.array_equal(res.outcome, ref.outcome), method
