"""Batches through SUNDIALS CVODES (BDF), for stiff closed loops, one trajectory at a time.

The state is checked on the fixed-step grid (every ``dt``), as for RK4, so the
three methods decide outcomes at the same instants; the solver chooses its own
internal steps, which are what ``steps`` counts.  If the solver gives up inside an
interval, that interval is integrated again in spans of ``dt``, halved on every
failure: a trajectory that leaves the bound before the span collapses (a
finite-time escape) has diverged;
one that does not has the outcome ``failed``, logged as a warning with SUNDIALS'
return flag (a NaN in the model, a configuration error, too much work), never
merged into ``diverged``.  CVODES is kept out of threads
(CasADi reports crashes with it inside threaded maps): a thread-pool backend
runs these pieces one after another; Dask workers are processes and are fine.
"""

from __future__ import annotations

import logging
import re
from collections import Counter

import casadi as ca
import numpy as np

from casroa.backends import Backend, InProcess, ThreadPool
from casroa.control.controllers import ClosedLoop
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import Outcome, SimulationSettings
from casroa.simulate.stopping import StoppingSet
from casroa.simulate.trajectory import classify_trajectory

__all__ = ["CvodesBatchSimulator"]

log = logging.getLogger(__name__)

# SUNDIALS' and CasADi's own prints (a NaN in the right-hand side, step failures): each failure is
# reported once, as a logged warning with its flag, by this module instead.
_QUIET = {"disable_internal_warnings": True, "show_eval_warnings": False}


class CvodesBatchSimulator(BatchSimulator):
    """Augmented state ``[x; t; solver steps]``; outcome decided on the ``dt`` grid."""

    def __init__(self, closed_loop: ClosedLoop, stopping: StoppingSet, settings: SimulationSettings, *,
                 backend: Backend | None = None):
        if isinstance(backend, ThreadPool):
            log.warning("CVODES is not run in threads: the thread pool is replaced by in-process runs")
            backend = None
        self.backend = backend or InProcess()
        self.settings = settings
        self.stopping = stopping
        self.nx = closed_loop.nx
        self._dae = {"x": closed_loop.x, "ode": closed_loop.rhs}
        self._integrator = None
        self._span = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_integrator"] = None
        state["_span"] = None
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

    def _make(self, name: str, n_out: int) -> ca.Function:
        s = self.settings
        # A step budget per output interval: a finite-time blow-up makes the solver shrink its
        # step towards zero; with 1e6 steps that took 3 s per trajectory to give up.
        return ca.integrator(name, "cvodes", self._dae, 0.0, s.dt * np.arange(1, n_out + 1),
                             {"reltol": s.rtol, "abstol": s.atol, "max_num_steps": max(5000, 50 * s.chunk_steps),
                              **_QUIET})

    def _chunk(self) -> ca.Function:
        if self._integrator is None:
            self._integrator = self._make("casroa_cvodes", self.settings.chunk_steps)
        return self._integrator

    def _stretched(self) -> ca.Function:
        """One CVODES call over a duration given as the parameter ``p`` (``x' = p f(x)`` on [0, 1])."""
        if self._span is None:
            s = self.settings
            T = ca.SX.sym("T")
            dae = {"x": self._dae["x"], "p": T, "ode": T * self._dae["ode"]}
            self._span = ca.integrator("casroa_cvodes_span", "cvodes", dae, 0.0, [1.0],
                                           {"reltol": s.rtol, "abstol": s.atol, "max_num_steps": 5000, **_QUIET})
        return self._span

    def _fine(self, x: np.ndarray, k: int, steps: int, x0: np.ndarray, failures: list[str]):
        """The chunk that failed, again in spans of ``dt`` halved on every failure (see the module
        docstring): near a finite-time escape the state leaves the bound before the span collapses.
        The outcome is ``undecided`` if the whole chunk goes through this way; a failure appends
        SUNDIALS' flag to ``failures``."""
        s = self.settings
        F = self._stretched()
        end = min(k + s.chunk_steps, s.n_steps) * s.dt
        t, h, exc = k * s.dt, s.dt, None
        while t < end - 1e-9 * s.dt:
            span = min(h, end - t)
            try:
                xn = np.asarray(F(x0=x, p=span)["xf"]).ravel()
            except RuntimeError as err:
                exc, h = err, h / 2
                if h < s.dt * 2.0 ** -40:
                    break
                continue
            steps += int(F.stats()["nsteps"])
            x, t = xn, t + span
            h = min(2 * h, s.dt)  # back towards dt once past the hard stretch
            code, _ = classify_trajectory(x[None, :], self.stopping, s.divergence_bound)
            if code != Outcome.UNDECIDED:
                return x, int(code), steps, int(t / s.dt + 1e-9)
        else:
            return x, int(Outcome.UNDECIDED), steps, int(round(t / s.dt))
        flag = re.search(r"CV_[A-Z_]+", str(exc))
        failures.append(flag.group(0) if flag else type(exc).__name__)
        log.info("CVODES failed at t = %.6g from %s (%s): outcome 'failed'", t, x0.tolist(), failures[-1])
        return x, int(Outcome.FAILED), steps, int(t / s.dt)

    def _one(self, x0: np.ndarray, failures: list[str]) -> tuple[np.ndarray, int, int, float]:
        s = self.settings
        F = self._chunk()
        x, k, steps = x0.copy(), 0, 0
        code, _ = classify_trajectory(x[None, :], self.stopping, s.divergence_bound)
        while code == Outcome.UNDECIDED and k < s.n_steps:
            try:
                X = np.asarray(F(x0=x)["xf"]).T
                steps += int(F.stats()["nsteps"])
            except RuntimeError:
                x, code, steps, k = self._fine(x, k, steps, x0, failures)
                continue
            X = X[:s.n_steps - k]
            code, last = classify_trajectory(X, self.stopping, s.divergence_bound)
            x, k = X[last], k + last + 1
        return x, int(code), steps, k

    def simulate_piece(self, Z):
        Z = np.array(Z, dtype=float)
        codes = np.zeros(len(Z), dtype=np.int8)
        failures: list[str] = []  # SUNDIALS' flag of each failed trajectory of this piece
        for r in range(len(Z)):
            x, code, steps, k = self._one(Z[r, :self.nx], failures)
            Z[r, :self.nx] = x
            Z[r, self.nx] = k * self.settings.dt
            Z[r, self.nx + 1] = steps
            codes[r] = code
        if failures:
            log.warning("CVODES failed on %d of %d trajectories (outcome 'failed'): %s", len(failures), len(Z),
                        ", ".join(f"{flag} x{n}" for flag, n in sorted(Counter(failures).items())))
        return Z, codes
