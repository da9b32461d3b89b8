"""Batch rollouts with classification and early termination.

Every estimator simulates through a :class:`BatchSimulator`; a faster backend
(compiled C, a cluster) implements the same ``run`` and nothing else changes.

The CasADi backend builds one step of the augmented state ``z = [x; k]`` (``k``
counts steps taken) that *freezes* once the trajectory has entered the target,
left the bound, gone non-finite or used up the horizon.  So the outcome is
decided at the exact step it happens, even though Python only looks at the
batch every ``chunk_steps`` steps, and finished trajectories are dropped from
the batch between chunks.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from casroa.control.controllers import ClosedLoop
from casroa.errors import ModelError
from casroa.simulate.rk4 import rk4_step
from casroa.simulate.settings import Outcome, SimulationSettings, count_outcomes
from casroa.simulate.target import TargetSet

__all__ = ["BatchResult", "BatchSimulator", "CasadiBatchSimulator"]

log = logging.getLogger(__name__)

Progress = Callable[[int], None]


@dataclass(frozen=True, kw_only=True, eq=False)
class BatchResult:
    """Per trajectory: ``outcome`` (:class:`Outcome` codes), ``final`` state, ``steps`` taken."""

    outcome: np.ndarray
    final: np.ndarray
    steps: np.ndarray

    @property
    def converged(self) -> np.ndarray:
        return self.outcome == Outcome.CONVERGED

    def counts(self) -> dict[str, int]:
        return count_outcomes(self.outcome)


class BatchSimulator(abc.ABC):
    """Simulates many initial states of one closed loop and classifies them."""

    settings: SimulationSettings
    target: TargetSet
    nx: int

    @abc.abstractmethod
    def run(self, X0, *, progress: Progress | None = None) -> BatchResult:
        """Simulate the rows of ``X0`` (shape ``(N, nx)``)."""

    def _check(self, X0) -> np.ndarray:
        X0 = np.asarray(X0, dtype=float)
        if X0.ndim == 1:
            X0 = X0[None, :]
        if X0.ndim != 2 or X0.shape[1] != self.nx:
            raise ModelError(f"initial states: expected shape (N, {self.nx}), got {np.shape(X0)}")
        return X0


class CasadiBatchSimulator(BatchSimulator):
    """RK4 in CasADi's SX virtual machine, mapped over a batch in ``jobs`` threads."""

    def __init__(self, closed_loop: ClosedLoop, target: TargetSet, settings: SimulationSettings, *,
                 jobs: int = 1, batch_size: int = 256):
        if jobs < 1 or batch_size < 1:
            raise ModelError(f"jobs and batch_size must be >= 1, got {jobs}, {batch_size}")
        self.closed_loop = closed_loop
        self.target = target
        self.settings = settings
        self.nx = closed_loop.nx
        self.jobs = jobs
        self.batch_size = batch_size
        self._chunk = self._build_chunk()
        self._mapped: dict[int, ca.Function] = {}

    def _build_chunk(self) -> ca.Function:
        s = self.settings
        nx = self.nx
        f = self.closed_loop.function()
        z = ca.SX.sym("z", nx + 1)
        x, k = z[:nx], z[nx]
        v = self.target.expression(x)
        finite = 1
        for i in range(nx):
            finite = finite * (x[i] - x[i] == 0)  # false for NaN and +-inf
        inside_bound = finite * (ca.mmax(ca.fabs(x)) <= s.divergence_bound)
        active = (v > self.target.level) * inside_bound * (k < s.n_steps)
        step = ca.Function("rk4_freeze_step", [z], [ca.vertcat(ca.if_else(active, rk4_step(f, x, s.dt), x), k + active)],
                           ["z"], ["z_next"])
        zc = ca.SX.sym("z", nx + 1)
        out = step.mapaccum("rk4_chunk_accum", s.chunk_steps)(zc)[:, -1]
        xo, ko = out[:nx], out[nx]
        fin = 1
        for i in range(nx):
            fin = fin * (xo[i] - xo[i] == 0)
        conv = fin * (self.target.expression(xo) <= self.target.level)
        div = 1 - fin * (ca.mmax(ca.fabs(xo)) <= s.divergence_bound)
        running = (1 - conv) * (1 - div) * (ko < s.n_steps)
        code = ca.if_else(conv, float(Outcome.CONVERGED), ca.if_else(div, float(Outcome.DIVERGED), float(Outcome.UNDECIDED)))
        return ca.Function("rk4_chunk", [zc], [out, code, running], ["z0"], ["z", "outcome", "running"])

    def _mapped_chunk(self, n: int) -> ca.Function:
        if n not in self._mapped:
            mode = "thread" if self.jobs > 1 else "serial"
            self._mapped[n] = self._chunk.map(n, mode, self.jobs) if mode == "thread" else self._chunk.map(n)
        return self._mapped[n]

    def run(self, X0, *, progress: Progress | None = None) -> BatchResult:
        X0 = self._check(X0)
        n = X0.shape[0]
        Z = np.hstack([X0, np.zeros((n, 1))]).T.copy()  # columns are trajectories
        outcome = np.zeros(n, dtype=np.int8)
        running = np.ones(n, dtype=bool)
        B = self.batch_size
        while running.any():
            idx = np.flatnonzero(running)
            for start in range(0, idx.size, B):
                sel = idx[start:start + B]
                # Pad to a fixed width so the mapped Function is reused.
                width = B if idx.size > B else max(1, sel.size)
                Zin = np.repeat(Z[:, sel[:1]], width, axis=1)
                Zin[:, :sel.size] = Z[:, sel]
                zo, code, run = self._mapped_chunk(width)(Zin)
                Z[:, sel] = np.asarray(zo)[:, :sel.size]
                outcome[sel] = np.asarray(code).ravel()[:sel.size]
                still = np.asarray(run).ravel()[:sel.size] > 0.5
                if progress is not None and (~still).any():
                    progress(int((~still).sum()))
                running[sel] = still
        return BatchResult(outcome=outcome, final=Z[:-1].T.copy(), steps=Z[-1].astype(np.int64))
