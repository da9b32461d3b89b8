import numpy as np
import pytest

from casroa.errors import ModelError
from casroa.problems import build_problem, load_problem
from casroa.simulate import (
    CasadiBatchSimulator, Outcome, SimulationSettings, classify_trajectory, local_target, simulate_cvodes,
    simulate_trajectory,
)
from casroa.control import NoInput, close_loop, find_equilibrium
from casroa.systems import cubic_strip


@pytest.fixture(scope="module")
def strip():
    cl = close_loop(cubic_strip(), NoInput())
    eq = find_equilibrium(cl, [0, 0])
    return cl, eq, local_target(cl, eq)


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
    assert res.counts() == {"undecided": 1, "converged": 1, "diverged": 1}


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
    settings = SimulationSettings(dt=0.01, horizon=40.0)
    sim = CasadiBatchSimulator(problem.closed_loop, problem.target, settings)
    res = sim.run(x0[None, :])
    t, X = simulate_trajectory(problem.closed_loop, x0, settings)
    outcome, k = classify_trajectory(X, problem.target, settings.divergence_bound)
    assert outcome == res.outcome[0]
    if outcome == Outcome.CONVERGED:
        assert k == res.steps[0]
    assert np.allclose(res.final[0], X[res.steps[0]], rtol=1e-12, atol=1e-12)
    # RK4 at dt = 0.01 against an adaptive reference: the fixed step is accurate here.
    Xc = simulate_cvodes(problem.closed_loop, x0, t[::500], rtol=1e-11, atol=1e-11)
    assert np.allclose(X[::500], Xc, rtol=1e-6, atol=1e-6)


def test_bad_initial_states_are_refused(strip):
    cl, eq, target = strip
    sim = CasadiBatchSimulator(cl, target, SimulationSettings())
    with pytest.raises(ModelError, match=r"expected shape \(N, 2\)"):
        sim.run(np.zeros((3, 5)))


def test_target_set_is_small_and_decreasing(payload_loop):
    cl, eq = payload_loop
    target = local_target(cl, eq)
    assert target.contains(eq.x_star[None, :])[0]
    # Vdot < 0 on random points inside the target (the property the early exit relies on).
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(target.P)
    d = rng.normal(size=(2000, 6))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = eq.x_star + np.sqrt(target.level) * rng.uniform(0.01, 1, (2000, 1)) * np.linalg.solve(L.T, d.T).T
    F = np.asarray(cl.function().map(2000)(X.T)).T
    vdot = 2 * np.einsum("ni,ij,nj->n", X - eq.x_star, target.P, F)
    assert np.all(vdot < 0)
