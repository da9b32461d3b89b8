import numpy as np
import pytest

from casroa.certificates.converged_set import (
    describe_converged_set,
    prove_converged_set,
)
from casroa.control import NoInput, close_loop, find_equilibrium
from casroa.errors import ModelError
from casroa.problems import build_problem, load_problem
from casroa.roa.slice import Slice2D
from casroa.simulate import (
    CasadiBatchSimulator,
    Outcome,
    SimulationSettings,
    classify_trajectory,
    simulate_cvodes,
    simulate_trajectory,
)
from casroa.systems import cubic_strip


@pytest.fixture(scope="module")
def strip():
    cl = close_loop(cubic_strip(), NoInput())
    eq = find_equilibrium(cl, [0, 0])
    return cl, eq, prove_converged_set(cl, eq)


def test_three_outcomes(strip):
    cl, eq, target = strip
    sim = CasadiBatchSimulator(cl, target, SimulationSettings(dt=0.01, horizon=5.0, chunk_steps=37))
    # x(0) = 0.5 converges; x(0) = 1.5 blows up in finite time; x(0) = 1 - 1e-12 stays
    # near the unstable equilibrium x = 1 for longer than the horizon.
    res = sim.run([[0.5, 2.0], [1.5, 0.0], [1 - 1e-12, 0.0]])
    assert res.outcome.tolist() == [Outcome.CONVERGED, Outcome.DIVERGED, Outcome.UNDECIDED]
    assert res.steps[2] == 500
    assert 0 < res.steps[0] < 500 and 0 < res.steps[1] < 500
    assert target.contains(res.final[0:1])[0]
    assert np.max(np.abs(res.final[1])) > 1e4 or not np.all(np.isfinite(res.final[1]))
    assert res.counts() == {"undecided": 1, "converged": 1, "diverged": 1, "failed": 0}


def test_outcome_is_decided_at_the_step_not_the_chunk(strip):
    cl, eq, target = strip
    X0 = np.column_stack([np.linspace(-1.3, 1.3, 41), np.linspace(-3, 3, 41)])
    runs = [CasadiBatchSimulator(cl, target, SimulationSettings(horizon=10.0, chunk_steps=c), jobs=j, batch_size=b)
            .run(X0) for c, j, b in ((1000, 1, 256), (7, 2, 5), (64, 2, 16))]
    for r in runs[1:]:
        assert np.array_equal(r.outcome, runs[0].outcome)
        assert np.array_equal(r.steps, runs[0].steps)
        ok = np.isfinite(r.final).all(axis=1)
        assert np.array_equal(r.final[ok], runs[0].final[ok])


def test_batch_matches_recorded_trajectory_and_cvodes():
    problem = build_problem(load_problem("problems/planar_quadrotor_payload.toml"))
    x0 = problem.slice.lift([[60.0, 40.0]])[0]
    settings = SimulationSettings(dt=0.01, horizon=150.0)
    sim = CasadiBatchSimulator(problem.closed_loop, problem.converged_set, settings)
    res = sim.run(x0[None, :])
    t, X = simulate_trajectory(problem.closed_loop, x0, settings)
    outcome, k = classify_trajectory(X, problem.converged_set, settings.divergence_bound)
    assert outcome == res.outcome[0] == Outcome.CONVERGED and k == res.steps[0]
    assert np.allclose(res.final[0], X[res.steps[0]], rtol=1e-12, atol=1e-12)
    # RK4 at dt = 0.01 against an adaptive reference: the fixed step is accurate here.
    Xc = simulate_cvodes(problem.closed_loop, x0, t[::500], rtol=1e-11, atol=1e-11)
    assert np.allclose(X[::500], Xc, rtol=1e-6, atol=1e-6)


def test_bad_initial_states_are_refused(strip):
    cl, eq, target = strip
    sim = CasadiBatchSimulator(cl, target, SimulationSettings())
    with pytest.raises(ModelError, match=r"expected shape \(N, 2\)"):
        sim.run(np.zeros((3, 5)))


def test_target_set_is_proven_and_decreasing(payload_loop):
    cl, eq = payload_loop
    target = prove_converged_set(cl, eq)
    assert target.contains(eq.x_star[None, :])[0]
    assert target.details.proof_method == "interval" and "contraction" in target.details.how and target.details.proof_time_s > 0
    assert describe_converged_set(target)["level"] == target.level
    # Its cut by the x-y plane (the slice the figures draw) lies on V = level.
    B = target.boundary(Slice2D.through(("x", "y"), cl.state_names, eq.x_star), n=200)
    X = np.repeat(eq.x_star[None, :], len(B), axis=0)
    X[:, [0, 2]] = B
    D = X - target.centre
    assert np.allclose(np.einsum("ni,ij,nj->n", D, target.V.P, D), target.level, rtol=1e-9)
    # Vdot < 0 on random points inside the target (the property the early exit relies on).
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(target.V.P)
    d = rng.normal(size=(2000, 6))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = eq.x_star + np.sqrt(target.level) * rng.uniform(0.01, 1, (2000, 1)) * np.linalg.solve(L.T, d.T).T
    F = np.asarray(cl.function().map(2000)(X.T)).T
    vdot = 2 * np.einsum("ni,ij,nj->n", X - eq.x_star, target.V.P, F)
    assert np.all(vdot < 0)


def nan_ahead():
    """``a' = -a + a^2 / sqrt(3.5 - a)``, ``b' = -b``: stable at 0; from a = 2 the state climbs to
    a = 3.5 in finite time, bounded, and the right-hand side is NaN beyond it."""
    import casadi as ca

    from casroa.systems import ControlSystem

    x = ca.SX.sym("x", 2)
    return ControlSystem(name="nan_ahead", state_names=("a", "b"), input_names=(), x=x, u=ca.SX(0, 1),
                         rhs=ca.vertcat(-x[0] + x[0] ** 2 / ca.sqrt(3.5 - x[0]), -x[1]))


def test_a_cvodes_failure_is_its_own_outcome(caplog):
    from casroa.engines import make_simulator

    cl = close_loop(nan_ahead(), NoInput())
    eq = find_equilibrium(cl, [0, 0])
    sim = make_simulator(cl, prove_converged_set(cl, eq), SimulationSettings(method="cvodes", horizon=20.0))
    with caplog.at_level("WARNING", logger="casroa.simulate.cvodes"):
        res = sim.run([[0.5, 1.0], [2.0, 0.0]])
    assert res.outcome.tolist() == [Outcome.CONVERGED, Outcome.FAILED]
    assert res.counts() == {"undecided": 0, "converged": 1, "diverged": 0, "failed": 1}
    assert "CVODES failed on 1 of 2 trajectories (outcome 'failed'): CV_" in caplog.text
    assert np.all(np.isfinite(res.final[1])) and res.final[1, 0] < 3.5 + 1e-6


def test_nan_mid_trajectory_is_diverged_under_the_fast_math_kernel():
    """SPEC: a state that goes non-finite has diverged.  The fast-math flags must keep that test."""
    from casroa.engines import make_simulator

    cl = close_loop(nan_ahead(), NoInput())
    eq = find_equilibrium(cl, [0, 0])
    target = prove_converged_set(cl, eq)
    X0 = [[0.5, 1.0], [2.0, 0.0], [3.0, 0.5]]
    fast = make_simulator(cl, target, SimulationSettings(horizon=20.0, engine="compiled", fast_math=True)).run(X0)
    ref = make_simulator(cl, target, SimulationSettings(horizon=20.0, engine="casadi")).run(X0)
    assert fast.outcome.tolist() == [Outcome.CONVERGED, Outcome.DIVERGED, Outcome.DIVERGED]
    assert np.array_equal(fast.outcome, ref.outcome)
    assert np.all(fast.steps[1:] < 2000)  # stopped when the NaN appeared, not at the horizon
    assert not np.all(np.isfinite(fast.final[1]))
