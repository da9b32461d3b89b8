"""The batch simulator that runs the stepper as generated, gcc-compiled C through ctypes."""

from __future__ import annotations

import ctypes
import logging

import numpy as np

from casroa.backends import Backend, InProcess
from casroa.c_library import FAST_FLAGS, Library, build_library
from casroa.compiled.kernel import LANES, kernel_source
from casroa.control.controllers import ClosedLoop
from casroa.simulate.batch import BatchSimulator
from casroa.simulate.settings import SimulationSettings
from casroa.simulate.steppers import build_stepper
from casroa.simulate.stopping import StoppingSet

__all__ = ["CompiledBatchSimulator"]

log = logging.getLogger(__name__)

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class CompiledBatchSimulator(BatchSimulator):
    """Stepper compiled to a vectorised C kernel (see :mod:`casroa.compiled.kernel`).

    Raises :class:`~casroa.c_library.CompileError` or
    :class:`~casroa.compiled.emit.UnsupportedExpression` when it cannot be built;
    :func:`casroa.compiled.make_simulator` turns that into the CasADi fallback.
    Pickles as its C source, so a Dask worker rebuilds it from its own kernel cache.
    """

    min_piece = LANES

    def __init__(self, closed_loop: ClosedLoop, stopping: StoppingSet, settings: SimulationSettings, *,
                 backend: Backend | None = None, flags: tuple[str, ...] = FAST_FLAGS):
        stepper = build_stepper(closed_loop, stopping, settings)
        self.settings = settings
        self.stopping = stopping
        self.nx = stepper.nx
        self.backend = backend or InProcess()
        self.flags = tuple(flags)
        self.layout = stepper.layout()
        self.source = kernel_source(stepper)
        self._load()

    def _load(self):
        self.library: Library = build_library(self.source, "casroa_kernel", self.flags)
        lib = ctypes.CDLL(str(self.library.path))
        lib.casroa_run.argtypes = [ctypes.c_long, _DOUBLE_P]
        lib.casroa_run.restype = None
        lib.casroa_status.argtypes = [ctypes.c_long, _DOUBLE_P, _DOUBLE_P, _DOUBLE_P]
        lib.casroa_status.restype = None
        if lib.casroa_nz() != self.layout.nz:
            raise RuntimeError(f"{self.library.path} does not match its source")  # a corrupted cache
        self._lib = lib

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_lib"], state["library"]
        state["backend"] = None  # the workers run pieces in-process
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.backend = InProcess()
        self._load()

    @property
    def steps_index(self) -> int:
        return self.layout.steps_index

    @property
    def compile_seconds(self) -> float:
        return self.library.compile_seconds

    def initial(self, X0):
        return self.layout.initial(X0)

    def simulate_piece(self, Z):
        Z = np.array(Z, dtype=np.float64, order="C")  # the kernel writes in place
        n = Z.shape[0]
        self._lib.casroa_run(n, Z.ctypes.data_as(_DOUBLE_P))
        code = np.empty(n)
        running = np.empty(n)
        self._lib.casroa_status(n, Z.ctypes.data_as(_DOUBLE_P), code.ctypes.data_as(_DOUBLE_P),
                                running.ctypes.data_as(_DOUBLE_P))
        return Z, code.astype(np.int8)
