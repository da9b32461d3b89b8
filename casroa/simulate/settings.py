"""Integration settings and trajectory outcomes."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from casroa.errors import ModelError

__all__ = ["Outcome", "SimulationSettings", "count_outcomes"]


class Outcome(enum.IntEnum):
    """How a trajectory ended (SPEC.md, "What converged means")."""

    UNDECIDED = 0  # still outside the target and inside the bound at the horizon
    CONVERGED = 1  # entered the known-inside neighbourhood of x*
    DIVERGED = 2  # left the bound or became non-finite


def count_outcomes(codes) -> dict[str, int]:
    """``{"undecided": n0, "converged": n1, "diverged": n2}`` for an array of outcome codes."""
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
        Final time (s); trajectories still undecided then are counted as such.
    divergence_bound : float
        A trajectory diverges when any ``|state|`` exceeds this.
    method : {"rk4"}
        The integrator used by every estimator.
    chunk_steps : int
        Steps done per call into CasADi between checks for finished
        trajectories; a speed knob only, results do not depend on it.
    """

    dt: float = 0.01
    horizon: float = 300.0
    divergence_bound: float = 1e4
    method: str = "rk4"
    chunk_steps: int = 100

    def __post_init__(self):
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ModelError(f"dt must be a positive number, got {self.dt!r}")
        if not (self.horizon >= self.dt):
            raise ModelError(f"horizon must be >= dt ({self.dt}), got {self.horizon!r}")
        if not self.divergence_bound > 0:
            raise ModelError(f"divergence_bound must be > 0, got {self.divergence_bound!r}")
        if self.method not in ("rk4",):
            raise ModelError(f"method must be 'rk4', got {self.method!r}")
        if not (isinstance(self.chunk_steps, int) and self.chunk_steps >= 1):
            raise ModelError(f"chunk_steps must be a positive integer, got {self.chunk_steps!r}")

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))
