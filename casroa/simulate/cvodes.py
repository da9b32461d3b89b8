"""Batches through SUNDIALS CVODES (BDF), for stiff closed loops, one trajectory at a time.

The state is checked on the fixed-step grid (every ``dt``), as for RK4, so the
three methods decide outcomes at the same instants; the solver chooses its own
internal steps, which are what ``steps`` counts.  If the solver gives up inside an
interval (its step collapsing towards a finite-time escape), the trajectory counts
as diverged.  CVODES is kept out of threads
(CasADi reports crashes with it inside threaded maps): a thread-pool backend
runs these pieces one after another; Dask workers are processes and are fine.
"""

from __future__ import annotations

import logging

import casadi as ca
import numpy as np

from casroa.backends import Backend, InProcess, ThreadPool
from casroa.control.controllers import ClosedLoop
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome, SimulationSettings
from casroa.simulate.target import TargetSet
from casroa.simulate.trajectory import classify_trajectory

__all__ = ["CvodesBatchSimulator"]

log = logging.getLogger(__name__)


class CvodesBatchSimulator(BatchSimulator):
    """Augmented state ``[x; t; solver steps]``; outcome decided on the ``dt`` grid."""

    def __init__(self, closed_loop: ClosedLoop, target: TargetSet, settings: SimulationSettings, *,
                 backend: Backend | None = None):
        if isinstance(backend, ThreadPool):
            log.warning("CVODES is not run in threads: the thread pool is replaced by in-process runs")
            backend = None
        self.backend = backend or InProcess()
        self.settings = settings
        self.target = target
        self.nx = closed_loop.nx
        self._dae = {"x": closed_loop.x, "ode": closed_loop.rhs}
        self._integrator = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_integrator"] = None
        state["backend"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.backend = InProcess()

    @property
    def steps_index(self) -> int:
        return self.nx + 1

    def initial(self, X0):
        Z = np.zeros((X0.shape[0], self.nx + 2))
        Z[:, :self.nx] = X0
        return Z

    def _chunk(self) -> ca.Function:
        if self._integrator is None:
            s = self.settings
            grid = s.dt * np.arange(1, s.chunk_steps + 1)
            # A step budget per output interval: a finite-time blow-up makes the solver shrink its
            # step towards zero; with 1e6 steps that took 3 s per trajectory to give up.
            self._integrator = ca.integrator("casroa_cvodes", "cvodes", self._dae, 0.0, grid,
                                             {"reltol": s.rtol, "abstol": s.atol,
                                              "max_num_steps": max(5000, 50 * s.chunk_steps),
                                              "disable_internal_warnings": True})
        return self._integrator

    def _one(self, x0: np.ndarray) -> tuple[np.ndarray, int, int, float]:
        s = self.settings
        F = self._chunk()
        x, k, steps = x0.copy(), 0, 0
        code, _ = classify_trajectory(x[None, :], self.target, s.divergence_bound)
        while code == Outcome.UNDECIDED and k < s.n_steps:
            try:
                X = np.asarray(F(x0=x)["xf"]).T
                steps += int(F.stats()["nsteps"])
            except RuntimeError:
                # The solver gave up within one output interval (step size collapsed or budget
                # spent): a finite-time escape, counted as diverged and logged.
                log.info("CVODES gave up after t = %.4g from %s: counted as diverged", k * s.dt, x0.tolist())
                return x, int(Outcome.DIVERGED), steps, k
            X = X[:s.n_steps - k]
            code, last = classify_trajectory(X, self.target, s.divergence_bound)
            x, k = X[last], k + last + 1
        return x, int(code), steps, k

    def simulate_piece(self, Z):
        Z = np.array(Z, dtype=float)
        codes = np.zeros(len(Z), dtype=np.int8)
        for r in range(len(Z)):
            x, code, steps, k = self._one(Z[r, :self.nx])
            Z[r, :self.nx] = x
            Z[r, self.nx] = k * self.settings.dt
            Z[r, self.nx + 1] = steps
            codes[r] = code
        return Z, codes
