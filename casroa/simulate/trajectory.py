"""Single trajectories: recorded RK4 (for plots) and CasADi's CVODES (for checks)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from casroa.control.controllers import ClosedLoop
from casroa.simulate.rk4 import rk4_step
from casroa.simulate.settings import Outcome, SimulationSettings
from casroa.simulate.stopping import StoppingSet

__all__ = ["simulate_trajectory", "simulate_cvodes", "classify_trajectory"]


def classify_trajectory(X: np.ndarray, stopping: StoppingSet, bound: float) -> tuple[Outcome, int]:
    """Outcome of a recorded trajectory (rows are states) and the index where it was decided."""
    finite = np.all(np.isfinite(X), axis=1)
    out = ~finite | (np.max(np.abs(np.where(np.isfinite(X), X, np.inf)), axis=1) > bound)
    inside = np.zeros(len(X), bool)
    inside[finite] = stopping.contains(X[finite])
    first_in = int(np.argmax(inside)) if inside.any() else len(X)
    first_out = int(np.argmax(out)) if out.any() else len(X)
    if first_in < first_out:
        return Outcome.CONVERGED, first_in
    if first_out < len(X):
        return Outcome.DIVERGED, first_out
    return Outcome.UNDECIDED, len(X) - 1


def simulate_trajectory(closed_loop: ClosedLoop, x0, settings: SimulationSettings, stopping: StoppingSet | None = None,
                        *, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RK4 trajectory from ``x0``; returns ``(t, X)`` with ``X`` of shape ``(n+1, nx)``,
    cut where it enters ``stopping`` or leaves the bound."""
    n = settings.n_steps if steps is None else steps
    x = ca.SX.sym("x", closed_loop.nx)
    step = ca.Function("rk4_step", [x], [rk4_step(closed_loop.function(), x, settings.dt)])
    Xs = np.asarray(step.mapaccum("rk4_record", n)(np.asarray(x0, float)))
    X = np.vstack([np.asarray(x0, float)[None, :], Xs.T])
    if stopping is not None:
        _, k = classify_trajectory(X, stopping, settings.divergence_bound)
        X = X[:k + 1]
    return settings.dt * np.arange(X.shape[0]), X


def simulate_cvodes(closed_loop: ClosedLoop, x0, t_grid, *, rtol: float = 1e-10, atol: float = 1e-10) -> np.ndarray:
    """Adaptive BDF/Adams integration (SUNDIALS CVODES via CasADi) on ``t_grid``; rows are states.

    For checking the fixed-step results, not for batches (the solver is kept out of
    threaded maps: CasADi reports crashes there).
    """
    t_grid = np.asarray(t_grid, dtype=float)
    dae = {"x": closed_loop.x, "ode": closed_loop.rhs}
    F = ca.integrator("cvodes_check", "cvodes", dae, float(t_grid[0]), t_grid[1:],
                      {"reltol": rtol, "abstol": atol, "max_num_steps": 10**6})
    xf = np.asarray(F(x0=np.asarray(x0, float))["xf"])
    return np.vstack([np.asarray(x0, float)[None, :], xf.T])
