"""Choosing the batch simulator for a closed loop: compiled C, CasADi's VM or CVODES."""

from __future__ import annotations

import logging

from casroa.backends import Backend, InProcess, ThreadPool
from casroa.c_library import FAST_FLAGS, STRICT_FLAGS, CompileError
from casroa.compiled.emit import UnsupportedExpression
from casroa.compiled.simulator import CompiledBatchSimulator
from casroa.control.controllers import ClosedLoop
from casroa.simulate.batch import BatchSimulator, CasadiBatchSimulator
from casroa.simulate.cvodes import CvodesBatchSimulator
from casroa.simulate.settings import SimulationSettings
from casroa.simulate.stopping import StoppingSet

__all__ = ["make_simulator"]

log = logging.getLogger(__name__)


def make_simulator(closed_loop: ClosedLoop, stopping: StoppingSet, settings: SimulationSettings, *,
                   backend: Backend | None = None, jobs: int = 1) -> BatchSimulator:
    """The simulator ``settings`` asks for.

    ``engine = "auto"`` compiles and, when that is impossible (no compiler, an
    operation the emitter does not translate), logs a warning and uses CasADi's VM,
    which gives the same classifications.  ``jobs`` threads are used by the CasADi
    engine when the backend is in-process.
    """
    backend = backend or InProcess()
    if settings.method == "cvodes":
        return CvodesBatchSimulator(closed_loop, stopping, settings, backend=backend)
    if settings.engine in ("auto", "compiled"):
        flags = FAST_FLAGS if settings.fast_math else STRICT_FLAGS
        try:
            return CompiledBatchSimulator(closed_loop, stopping, settings, backend=backend, flags=flags)
        except (CompileError, UnsupportedExpression) as exc:
            if settings.engine == "compiled":
                raise
            log.warning("using CasADi's VM instead of compiled C (10-50x slower): %s", exc)
    if isinstance(backend, ThreadPool):
        # CasADi's VM holds the GIL, so Python threads would run its pieces one after another;
        # its own thread map runs them in parallel.
        log.info("CasADi's VM: the %d pool threads are replaced by CasADi's own %d-thread map",
                 backend.workers, backend.workers)
        jobs, backend = backend.workers, InProcess()
    internal = jobs if isinstance(backend, InProcess) else 1
    return CasadiBatchSimulator(closed_loop, stopping, settings, jobs=internal, backend=backend)
