"""Integration settings and trajectory outcomes."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from casroa.errors import InvalidSetting

__all__ = ["ENGINES", "METHODS", "Outcome", "SimulationSettings", "count_outcomes", "step_summary"]

METHODS = ("rk4", "dopri5", "cvodes")
ENGINES = ("auto", "compiled", "casadi")
# Steps per trajectory past which a run is refused: 1e8 RK4 steps of the quadrotor are minutes for
# one trajectory, and a larger count (dt = 1e-300) would never end.
MAX_STEPS = 10**8


class Outcome(enum.IntEnum):
    """How a trajectory ended (SPEC.md, "What converged means")."""

    UNDECIDED = 0  # still outside the stopping set and inside the bound at the horizon
    CONVERGED = 1  # entered the known-inside neighbourhood of x*
    DIVERGED = 2  # left the bound or became non-finite
    FAILED = 3  # the integrator gave up (CVODES); never merged into DIVERGED


def step_summary(steps) -> dict[str, float]:
    """Mean and largest number of integrator steps per trajectory (for summaries)."""
    steps = np.asarray(steps)
    if steps.size == 0:
        return {"mean": 0.0, "max": 0}
    return {"mean": float(steps.mean()), "max": int(steps.max())}


def count_outcomes(codes) -> dict[str, int]:
    """``{"undecided": n0, "converged": n1, "diverged": n2, "failed": n3}`` for an array of outcome codes."""
    codes = np.asarray(codes)
    return {o.name.lower(): int(np.sum(codes == o)) for o in Outcome}


@dataclass(frozen=True, kw_only=True)
class SimulationSettings:
    """Fixed-step integration of the closed loop.

    Parameters
    ----------
    dt : float
        Step (s).  SPEC.md default 0.01.
    horizon : float
        Final time (s); trajectories still undecided then are counted as such. At most ``1e8``
        steps of ``dt``.
    divergence_bound : float
        A trajectory diverges when any ``|state|`` exceeds this.
    method : {"rk4", "dopri5", "cvodes"}
        The integrator used by every estimator: fixed-step RK4 (the reference),
        adaptive Dormand-Prince 5(4) with step ``dt`` as its first guess, or
        SUNDIALS CVODES (BDF, for stiff models; one trajectory at a time).
    rtol, atol : float
        Error tolerances of ``dopri5`` and ``cvodes``.
    max_dt : float
        Largest step ``dopri5`` may take (s).
    max_steps : int or None
        Step attempts after which a ``dopri5`` trajectory counts as undecided
        (default ten times the fixed-step count).
    engine : {"auto", "compiled", "casadi"}
        Where RK4/dopri5 batches are evaluated: C generated from the closed loop
        and compiled with gcc (``auto`` falls back to CasADi's VM, with a
        warning, when no compiler works), or CasADi's VM.
    fast_math : bool
        Compile with fast-math style flags (see ``casroa.c_library``); off,
        the compiled kernel reproduces CasADi's VM bit for bit, 5-10x slower.
    chunk_steps : int
        Steps done per call into CasADi between checks for finished
        trajectories; a speed knob only, results do not depend on it.
    """

    dt: float = 0.01
    horizon: float = 300.0
    divergence_bound: float = 1e4
    method: str = "rk4"
    rtol: float = 1e-6
    atol: float = 1e-6
    max_dt: float = 1.0
    max_steps: int | None = None
    engine: str = "auto"
    fast_math: bool = True
    chunk_steps: int = 100

    def __post_init__(self):
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise InvalidSetting("dt", "a positive number", self.dt)
        if not (self.horizon >= self.dt and math.isfinite(self.horizon)):
            raise InvalidSetting("horizon", f"a finite number >= dt ({self.dt})", self.horizon)
        if self.horizon / self.dt > MAX_STEPS:  # else a trajectory spins in compiled code, deaf to signals
            if self.horizon > MAX_STEPS * 1e-2:  # the horizon is what is out of scale
                raise InvalidSetting("horizon", f"at most {MAX_STEPS:.0e} steps of dt ({self.dt:g}) per "
                                     f"trajectory, so <= {MAX_STEPS * self.dt:g}", self.horizon)
            raise InvalidSetting("dt", f"at least horizon / {MAX_STEPS:.0e} = {self.horizon / MAX_STEPS:g} (at most "
                                 f"{MAX_STEPS:.0e} steps per trajectory)", self.dt)
        if not (self.divergence_bound > 0 and math.isfinite(self.divergence_bound)):
            raise InvalidSetting("divergence_bound", "a finite number > 0", self.divergence_bound)
        if self.method not in METHODS:
            raise InvalidSetting("method", f"one of {', '.join(METHODS)}", self.method)
        if self.engine not in ENGINES:
            raise InvalidSetting("engine", f"one of {', '.join(ENGINES)}", self.engine)
        for name in ("rtol", "atol", "max_dt"):
            if not getattr(self, name) > 0:
                raise InvalidSetting(name, "> 0", getattr(self, name))
        if self.max_steps is not None and not (isinstance(self.max_steps, int) and 1 <= self.max_steps <= MAX_STEPS):
            raise InvalidSetting("max_steps", f"a positive integer <= {MAX_STEPS:.0e}, or absent", self.max_steps)
        if not (isinstance(self.chunk_steps, int) and self.chunk_steps >= 1):
            raise InvalidSetting("chunk_steps", "a positive integer", self.chunk_steps)

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))

    @property
    def step_limit(self) -> int:
        """Step attempts allowed to an adaptive trajectory."""
        return 10 * self.n_steps if self.max_steps is None else self.max_steps
