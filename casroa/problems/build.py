"""From a :class:`ProblemSpec` to the objects the estimators need."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from casroa.control import (
    ClosedLoop, Equilibrium, LinearStateFeedback, LQRDesign, NoInput, close_loop, design_lqr, find_equilibrium,
    linearize, trim_input,
)
from casroa.errors import CasroaError, ProblemFileError
from casroa.problems.registry import BUILTIN_SYSTEMS, BUILTIN_TERMS, build_component
from casroa.problems.spec import ProblemSpec
from casroa.roa.slice import Slice2D
from casroa.simulate import CasadiBatchSimulator, TargetSet, local_target
from casroa.systems.base import AdditiveTerm, ControlSystem

__all__ = ["Problem", "build_problem"]


@dataclass(frozen=True, kw_only=True, eq=False)
class Problem:
    """A problem ready to estimate: plant, controller, closed loop, x*, target set, slice."""

    spec: ProblemSpec
    model: ControlSystem
    plant: ControlSystem
    lqr: LQRDesign | None
    u_eq: np.ndarray | None
    closed_loop: ClosedLoop
    equilibrium: Equilibrium
    target: TargetSet
    slice: Slice2D

    def simulator(self, *, jobs: int = 1) -> CasadiBatchSimulator:
        return CasadiBatchSimulator(self.closed_loop, self.target, self.spec.simulation, jobs=jobs)


def _vec(spec: ProblemSpec, key: str, value, n: int, what: str):
    if value is None:
        return None
    if len(value) != n:
        raise ProblemFileError(spec.path, f"controller.{key}", f"{n} values ({what})", list(value))
    return np.array(value, dtype=float)


def _controller(spec: ProblemSpec, model: ControlSystem, plant: ControlSystem):
    c = spec.controller
    if c.kind == "none":
        if plant.nu:
            raise ProblemFileError(spec.path, "controller.kind", "'lqr' for a model with inputs", c.kind)
        return NoInput(), None, None, np.zeros(plant.nx)
    if plant.nu == 0:
        raise ProblemFileError(spec.path, "controller.kind", "'none' for a model without inputs", c.kind)
    nx, nu = plant.nx, plant.nu
    x_des = _vec(spec, "x_des", c.x_des, nx, f"one per state {list(plant.state_names)}")
    x_des = np.zeros(nx) if x_des is None else x_des
    Q = _vec(spec, "Q", c.Q, nx, f"the diagonal of Q, one per state {list(plant.state_names)}")
    R = _vec(spec, "R", c.R, nu, f"the diagonal of R, one per input {list(plant.input_names)}")
    design = model if c.design_model == "nominal" else plant
    u_eq = _vec(spec, "u_eq", c.u_eq, nu, f"one per input {list(plant.input_names)}")
    if u_eq is None:
        rows = c.trim_rows
        if rows is None:
            raise ProblemFileError(spec.path, "controller.trim_rows",
                                   f"{nu} state names whose rows fix the trim input (or give u_eq)")
        if len(rows) != nu or any(r not in design.state_names for r in rows):
            raise ProblemFileError(spec.path, "controller.trim_rows",
                                   f"{nu} names from {list(design.state_names)}", list(rows))
        guess = _vec(spec, "trim_guess", c.trim_guess, nu, "an initial guess per input")
        try:
            u_eq = trim_input(design, x_des, rows, guess=guess)
        except CasroaError as exc:
            raise ProblemFileError(spec.path, "controller.trim_rows", "rows with a trim solution", list(rows),
                                   detail=str(exc)) from None
    A, B = linearize(design, x_des, u_eq)
    try:
        lqr = design_lqr(A, B, Q, R)
    except CasroaError as exc:
        raise ProblemFileError(spec.path, "controller", "an LQR design that exists", detail=str(exc)) from None
    ctrl = LinearStateFeedback(K=lqr.K, u_eq=u_eq, x_des=x_des,
                               u_min=_vec(spec, "u_min", c.u_min, nu, "one per input"),
                               u_max=_vec(spec, "u_max", c.u_max, nu, "one per input"))
    return ctrl, lqr, u_eq, x_des


def build_problem(spec: ProblemSpec) -> Problem:
    """Build model, plant (model + disturbance), controller, x*, target set and slice."""
    model = build_component(spec.path, spec.model, BUILTIN_SYSTEMS, "system", ControlSystem)
    plant = model
    if spec.disturbance is not None:
        term = build_component(spec.path, spec.disturbance, BUILTIN_TERMS, "term", AdditiveTerm)
        try:
            plant = model.add(term)
        except CasroaError as exc:
            raise ProblemFileError(spec.path, spec.disturbance.key, "a term that fits the model",
                                   detail=str(exc)) from None
    controller, lqr, u_eq, x_des = _controller(spec, model, plant)
    cl = close_loop(plant, controller)
    try:
        eq = find_equilibrium(cl, x_des)
        target = local_target(cl, eq, safety_factor=spec.target_safety_factor, seed=spec.seed)
    except CasroaError as exc:
        raise ProblemFileError(spec.path, "controller", "a closed loop with a stable equilibrium near x_des",
                               detail=str(exc)) from None
    try:
        slice_ = Slice2D.through(spec.slice_states, plant.state_names, eq.x_star)
    except CasroaError as exc:
        raise ProblemFileError(spec.path, "slice.states", f"two of {list(plant.state_names)}",
                               list(spec.slice_states)) from None
    return Problem(spec=spec, model=model, plant=plant, lqr=lqr, u_eq=u_eq, closed_loop=cl, equilibrium=eq,
                   target=target, slice=slice_)
