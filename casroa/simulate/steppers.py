"""One integration step with its stopping rule, as a CasADi SX function of an augmented state.

Every batch engine (CasADi's VM, the compiled C kernel, the exported C) runs the
same two functions, so they agree to rounding:

* ``step(z) -> (z_next, running)``: one step of the integrator that leaves
  ``z`` unchanged (*frozen*) once the trajectory has entered the stopping set, left the
  bound, gone non-finite or used up the horizon; so an outcome is decided at the
  exact step it happens whenever the engine looks.  ``running`` is that of ``z``
  (0: ``z_next`` is ``z``), so the stopping rule is evaluated once per step.
* ``status(z) -> (code, running)``: the :class:`Outcome` code of a state.

The augmented state is ``z = [x; k]`` for fixed-step RK4 (``k`` steps taken) and
``z = [x; t; h; k]`` for adaptive Dormand-Prince 5(4) (time, next step size,
steps attempted, rejected ones included).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.control.controllers import ClosedLoop
from casroa.errors import ModelError
from casroa.simulate.rk4 import rk4_step
from casroa.simulate.settings import Outcome, SimulationSettings
from casroa.simulate.stopping import StoppingSet

__all__ = ["StateLayout", "Stepper", "build_stepper"]

# Dormand-Prince 5(4) tableau (Hairer, Norsett & Wanner, table 5.2).
_DP_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
]
_DP_B5 = [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0]
_DP_B4 = [5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40]


@dataclass(frozen=True, kw_only=True)
class StateLayout:
    """What the augmented state holds: ``nz`` entries, the states first, the step count at
    ``steps_index``; for ``dopri5`` the first step size ``initial_h`` after the time."""

    nx: int
    nz: int
    steps_index: int
    method: str
    initial_h: float

    def initial(self, X0: np.ndarray) -> np.ndarray:
        """Augmented initial states, one row per trajectory."""
        n = X0.shape[0]
        Z = np.zeros((n, self.nz))
        Z[:, :self.nx] = X0
        if self.method == "dopri5":
            Z[:, self.nx + 1] = self.initial_h
        return Z


@dataclass(frozen=True, kw_only=True, eq=False)
class Stepper(StateLayout):
    """The step and status functions of one closed loop, stopping set and settings."""

    step: ca.Function
    status: ca.Function

    def layout(self) -> StateLayout:
        """The layout alone (small and picklable without the CasADi functions)."""
        return StateLayout(nx=self.nx, nz=self.nz, steps_index=self.steps_index, method=self.method,
                           initial_h=self.initial_h)


def _finite_and_bounded(x: ca.SX, bound: float) -> ca.SX:
    ok = 1
    for i in range(x.numel()):
        ok = ok * (ca.fabs(x[i]) <= bound)  # false for NaN too (every comparison with NaN is)
    return ok


def _status(x, stopping: StoppingSet, bound: float, more_time):
    inside = _finite_and_bounded(x, bound)
    conv = inside * (stopping.expression(x) <= stopping.level)
    code = ca.if_else(conv, float(Outcome.CONVERGED), ca.if_else(inside, float(Outcome.UNDECIDED),
                                                                   float(Outcome.DIVERGED)))
    running = inside * (1 - conv) * more_time
    return code, running


def _rk4(closed_loop: ClosedLoop, stopping: StoppingSet, s: SimulationSettings) -> Stepper:
    nx = closed_loop.nx
    f = closed_loop.function()
    z = ca.SX.sym("z", nx + 1)
    x, k = z[:nx], z[nx]
    code, running = _status(x, stopping, s.divergence_bound, k < s.n_steps)
    z_next = ca.if_else(running, ca.vertcat(rk4_step(f, x, s.dt), k + 1), z)
    step = ca.Function("casroa_step", [z], [z_next, running], ["z"], ["z_next", "running"])
    status = ca.Function("casroa_status", [z], [code, running], ["z"], ["code", "running"])
    return Stepper(step=step, status=status, nx=nx, nz=nx + 1, steps_index=nx, method="rk4", initial_h=s.dt)


def _dopri5(closed_loop: ClosedLoop, stopping: StoppingSet, s: SimulationSettings) -> Stepper:
    nx = closed_loop.nx
    f = closed_loop.function()
    z = ca.SX.sym("z", nx + 3)
    x, t, h, k = z[:nx], z[nx], z[nx + 1], z[nx + 2]
    T = float(s.horizon)
    # A step that would end within a millionth of dt of the horizon ends on it.
    more_time = (T - t > 1e-6 * s.dt) * (k < s.step_limit)
    code, running = _status(x, stopping, s.divergence_bound, more_time)
    hs = ca.fmin(h, T - t)
    ks = []
    for a in _DP_A:
        xi = x
        for aj, kj in zip(a, ks):
            if aj:
                xi = xi + hs * aj * kj
        ks.append(f(xi))
    x5 = x + hs * sum(b * kk for b, kk in zip(_DP_B5, ks) if b)
    err_vec = hs * sum((b5 - b4) * kk for b5, b4, kk in zip(_DP_B5, _DP_B4, ks) if b5 != b4)
    scale = s.atol + s.rtol * ca.fmax(ca.fabs(x), ca.fabs(x5))
    err = ca.sqrt(ca.sumsqr(err_vec / scale) / nx)
    accept = err <= 1
    # Standard controller: safety 0.9, growth limited to [0.2, 5]; err = 0 grows by 5.
    fac = ca.fmin(5.0, ca.fmax(0.2, 0.9 * err ** (-1 / 5)))
    fac = ca.if_else(err == 0, 5.0, fac)
    h_new = ca.fmin(hs * fac, s.max_dt)
    x_new = ca.if_else(accept, x5, x)
    t_new = ca.if_else(accept, t + hs, t)
    z_try = ca.vertcat(x_new, t_new, h_new, k + 1)
    z_next = ca.if_else(running, z_try, z)
    step = ca.Function("casroa_step", [z], [z_next, running], ["z"], ["z_next", "running"])
    status = ca.Function("casroa_status", [z], [code, running], ["z"], ["code", "running"])
    return Stepper(step=step, status=status, nx=nx, nz=nx + 3, steps_index=nx + 2, method="dopri5",
                   initial_h=s.dt)


def build_stepper(closed_loop: ClosedLoop, stopping: StoppingSet, settings: SimulationSettings) -> Stepper:
    """The stepper for ``settings.method`` (``rk4`` or ``dopri5``)."""
    if settings.method == "rk4":
        return _rk4(closed_loop, stopping, settings)
    if settings.method == "dopri5":
        return _dopri5(closed_loop, stopping, settings)
    raise ModelError(f"method '{settings.method}' has no batch stepper (expected 'rk4' or 'dopri5')")
