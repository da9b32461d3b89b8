"""Batch rollouts with classification and early termination.

Every estimator simulates through a :class:`BatchSimulator`.  An *engine*
(CasADi's VM here, compiled C in :mod:`casroa.compiled`) evaluates the
stepper of :mod:`casroa.simulate.steppers`, whose step freezes a trajectory
once it is decided, so the outcome is exact to the step however rarely the
engine looks; a *backend* (:mod:`casroa.backends`) decides where the pieces of
a batch run.  The CasADi engine looks every ``chunk_steps`` steps and drops
finished trajectories from the batch then.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from casroa.backends import Backend, InProcess
from casroa.control.controllers import ClosedLoop
from casroa.errors import ModelError
from casroa.interrupts import check as check_interrupt
from casroa.simulate.settings import Outcome, SimulationSettings, count_outcomes
from casroa.simulate.steppers import build_stepper
from casroa.simulate.stopping import StoppingSet

__all__ = ["BatchResult", "BatchSimulator", "CasadiBatchSimulator", "run_piece"]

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


def run_piece(simulator: "BatchSimulator", Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Module-level so a backend can ship it (Dask pickles the function by reference)."""
    return simulator.simulate_piece(Z)


class BatchSimulator(abc.ABC):
    """Simulates many initial states of one closed loop and classifies them.

    ``run`` cuts a batch into pieces, hands them to the backend and reassembles
    the results in order; an engine implements ``simulate_piece`` on augmented
    states (see :mod:`casroa.simulate.steppers`).
    """

    settings: SimulationSettings
    stopping: StoppingSet
    nx: int
    backend: Backend
    max_piece: int = 1024
    min_piece: int = 16

    @abc.abstractmethod
    def initial(self, X0: np.ndarray) -> np.ndarray:
        """Augmented initial states (rows)."""

    @abc.abstractmethod
    def simulate_piece(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Final augmented states and outcome codes of the rows of ``Z``."""

    @property
    @abc.abstractmethod
    def steps_index(self) -> int:
        """Column of the augmented state that counts steps."""

    def describe(self) -> dict:
        return {"engine": type(self).__name__, "method": self.settings.method, **self.backend.describe()}

    def _pieces(self, n: int) -> list[tuple[int, int]]:
        size = int(np.clip(-(-n // (4 * self.backend.workers)), self.min_piece, self.max_piece))
        return [(a, min(a + size, n)) for a in range(0, n, size)]

    def run(self, X0, *, progress: Progress | None = None) -> BatchResult:
        """Simulate the rows of ``X0`` (shape ``(N, nx)``)."""
        X0 = self._check(X0)
        n = X0.shape[0]
        Z = self.initial(X0)
        outcome = np.zeros(n, dtype=np.int8)
        spans = self._pieces(n)
        for i, (Zf, code) in self.backend.imap(run_piece, self, [Z[a:b] for a, b in spans]):
            a, b = spans[i]
            Z[a:b] = Zf
            outcome[a:b] = code
            if progress is not None:
                progress(b - a)
            check_interrupt()
        return BatchResult(outcome=outcome, final=Z[:, :self.nx].copy(),
                           steps=np.rint(Z[:, self.steps_index]).astype(np.int64))

    def _check(self, X0) -> np.ndarray:
        X0 = np.asarray(X0, dtype=float)
        if X0.ndim == 1:
            X0 = X0[None, :]
        if X0.ndim != 2 or X0.shape[1] != self.nx:
            raise ModelError(f"initial states: expected shape (N, {self.nx}), got {np.shape(X0)}")
        return X0


class CasadiBatchSimulator(BatchSimulator):
    """The stepper in CasADi's SX virtual machine, mapped over a batch in ``jobs`` threads.

    The reference engine, and the fallback where no C compiler works.
    """

    def __init__(self, closed_loop: ClosedLoop, stopping: StoppingSet, settings: SimulationSettings, *,
                 jobs: int = 1, batch_size: int = 256, backend: Backend | None = None):
        if jobs < 1 or batch_size < 1:
            raise ModelError(f"jobs and batch_size must be >= 1, got {jobs}, {batch_size}")
        self.stopping = stopping
        self.settings = settings
        self.nx = closed_loop.nx
        self.jobs = jobs
        self.batch_size = batch_size
        self.backend = backend or InProcess()
        self.stepper = build_stepper(closed_loop, stopping, settings)
        self._chunk = self._build_chunk()
        self._mapped: dict[int, ca.Function] = {}
        self.max_piece = max(self.max_piece, batch_size * jobs)

    def _build_chunk(self) -> ca.Function:
        st = self.stepper
        zc = ca.SX.sym("z", st.nz)
        out = st.step.mapaccum("casroa_chunk_accum", self.settings.chunk_steps)(zc)[0][:, -1]
        code, running = st.status(out)
        return ca.Function("casroa_chunk", [zc], [out, code, running], ["z0"], ["z", "outcome", "running"])

    def initial(self, X0):
        return self.stepper.initial(X0)

    @property
    def steps_index(self) -> int:
        return self.stepper.steps_index

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_mapped"] = {}
        return state

    def _mapped_chunk(self, n: int) -> ca.Function:
        if n not in self._mapped:
            mode = "thread" if self.jobs > 1 else "serial"
            self._mapped[n] = self._chunk.map(n, mode, self.jobs) if mode == "thread" else self._chunk.map(n)
        return self._mapped[n]

    def simulate_piece(self, Z):
        Z = np.array(Z, dtype=float).T  # columns are trajectories
        n = Z.shape[1]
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
                running[sel] = np.asarray(run).ravel()[:sel.size] > 0.5
        return Z.T, outcome
