"""From a :class:`ProblemSpec` to the objects the estimators need.

A problem has one plant and one or more *variants*: controller designs closed
around that plant (``[compare] controllers``), each with its own equilibrium,
converged set and slice.  With a ``[learning]`` table the learned model is
built first (data from the first variant's closed loop, a network trained on
it, cached), so the recipes can use it.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from casroa.control import (
    BUILTIN_RECIPES, ClosedLoop, Controller, DesignModels, Equilibrium, LQRDesign, NoInput, Recipe, close_loop,
    design_controller, find_equilibrium,
)
from casroa.errors import CasroaError, NotLinearisable, ProblemFileError
from casroa.problems.registry import BUILTIN_SYSTEMS, BUILTIN_TERMS, build_component, resolve_factory
from casroa.problems.spec import ProblemSpec, SliceSpec
from casroa.progress import reporting
from casroa.roa.slice import Slice2D
from casroa.backends import Backend
from casroa.certificates.certificate import Certificate
from casroa.certificates.converged_set import prove_converged_set
from casroa.certificates.translate import Translation, exact_translation
from casroa.engines import make_simulator
from casroa.simulate import BatchSimulator
from casroa.systems.base import AdditiveTerm, ControlSystem

__all__ = ["Problem", "Variant", "build_problem", "build_variant", "on_slice"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, eq=False)
class Variant:
    """One controller closed around the plant, with its x*, converged set (a proven
    :class:`~casroa.certificates.Certificate`, where trajectories stop as converged) and slice."""

    name: str
    recipe: Recipe | None
    lqr: LQRDesign | None
    u_eq: np.ndarray | None
    closed_loop: ClosedLoop | None
    equilibrium: Equilibrium | None
    converged_set: Certificate | None
    slice: Slice2D | None
    failure: str | None = None  # why this design has no ROA to estimate (e.g. unstable x*)

    def simulator(self, settings, *, jobs: int = 1, backend: Backend | None = None) -> BatchSimulator:
        """The batch simulator ``settings`` asks for (see :func:`casroa.engines.make_simulator`)."""
        return make_simulator(self.closed_loop, self.converged_set, settings, jobs=jobs, backend=backend)


@dataclass(frozen=True, kw_only=True, eq=False)
class Problem:
    """Model, plant, optional learned model and the controller variants to estimate."""

    spec: ProblemSpec
    model: ControlSystem
    plant: ControlSystem
    variants: tuple[Variant, ...]
    learned_model: ControlSystem | None = None
    learning: object | None = None  # casroa.learning.pipeline.LearnedDisturbanceModel
    # variant name -> how its closed loop is an exact translate of an earlier variant's (whose
    # proofs of the plant loop it reuses, moved): casroa.certificates.translate
    translations: Mapping[str, Translation] = dataclasses.field(default_factory=dict)

    # The first variant with a ROA stands for the problem where one is enough
    # (single-controller files, the top level of summary.json).
    @property
    def main(self) -> Variant:
        return next(v for v in self.variants if v.failure is None)

    @property
    def lqr(self) -> LQRDesign | None:
        return self.main.lqr

    @property
    def u_eq(self):
        return self.main.u_eq

    @property
    def closed_loop(self) -> ClosedLoop:
        return self.main.closed_loop

    @property
    def equilibrium(self) -> Equilibrium:
        return self.main.equilibrium

    @property
    def converged_set(self) -> Certificate:
        return self.main.converged_set

    @property
    def slice(self) -> Slice2D:
        return self.main.slice

    def simulator(self, *, jobs: int = 1, backend: Backend | None = None) -> BatchSimulator:
        return self.main.simulator(self.spec.simulation, jobs=jobs, backend=backend)


def _vec(spec: ProblemSpec, key: str, value, n: int, what: str):
    if value is None:
        return None
    if len(value) != n:
        raise ProblemFileError(spec.path, f"controller.{key}", f"{n} values ({what})", list(value))
    return np.array(value, dtype=float)


def design_models(spec: ProblemSpec, model: ControlSystem, plant: ControlSystem,
                  learned: ControlSystem | None) -> DesignModels:
    c = spec.controller
    nx, nu = plant.nx, plant.nu
    x_des = _vec(spec, "x_des", c.x_des, nx, f"one per state {list(plant.state_names)}")
    rows = c.trim_rows
    if c.u_eq is None:
        if rows is None:
            raise ProblemFileError(spec.path, "controller.trim_rows",
                                   f"{nu} state names whose rows fix the trim input (or give u_eq)")
        if len(rows) != nu or any(r not in plant.state_names for r in rows):
            raise ProblemFileError(spec.path, "controller.trim_rows", f"{nu} names from {list(plant.state_names)}",
                                   list(rows))
    return DesignModels(
        nominal=model, plant=plant, learned=learned,
        x_des=np.zeros(nx) if x_des is None else x_des,
        Q=_vec(spec, "Q", c.Q, nx, f"the diagonal of Q, one per state {list(plant.state_names)}"),
        R=_vec(spec, "R", c.R, nu, f"the diagonal of R, one per input {list(plant.input_names)}"),
        trim_rows=None if rows is None else tuple(rows),
        trim_guess=_vec(spec, "trim_guess", c.trim_guess, nu, "an initial guess per input"),
        u_eq=_vec(spec, "u_eq", c.u_eq, nu, f"one per input {list(plant.input_names)}"),
        u_min=_vec(spec, "u_min", c.u_min, nu, "one per input"),
        u_max=_vec(spec, "u_max", c.u_max, nu, "one per input"),
    )


def _model_key(spec: ProblemSpec) -> str:
    """The key a fault of the model itself is reported at."""
    return f"{spec.model.key}.equations" if spec.model.equations is not None else spec.model.key


def _finish_variant(spec: ProblemSpec, name: str, plant: ControlSystem, controller: Controller, x_des,
                    recipe=None, lqr=None, u_eq=None) -> Variant:
    cl = close_loop(plant, controller)
    eq, converged_set, failure = None, None, None
    key, expected = "controller", f"a closed loop ('{name}') with a stable equilibrium near x_des"
    try:
        eq = find_equilibrium(cl, x_des)
        if eq.stable:
            key, expected = "target.method", f"a method that proves a converged set for '{name}'"
        elif eq.non_hyperbolic:  # the method plays no part: only the SOS proof of V can succeed
            expected = f"a closed loop ('{name}') whose equilibrium near x_des can be proven stable"
        P, source = (lqr.S, "the LQR's S") if lqr is not None else (None, "")
        if eq.non_hyperbolic and spec.certificate_P is not None:  # no Lyapunov equation to solve there
            P, source = np.array(spec.certificate_P, dtype=float), "the problem file ([certificate] P)"
        converged_set = prove_converged_set(cl, eq, P=P, P_source=source, settings=spec.target)
    except NotLinearisable as exc:  # the model's fault, whatever the controller: name the model
        failure, key, expected = str(exc), _model_key(spec), "a model that can be linearised at its equilibrium"
    except CasroaError as exc:
        failure = str(exc)
    if failure is not None and len(spec.controllers) == 1:
        raise ProblemFileError(spec.path, key, expected, spec.target.method if key == "target.method" else None,
                               detail=failure)
    if failure is not None:
        # In a comparison an unstable design is a result, not an error: it is reported as such.
        log.warning("controller '%s' has no stable equilibrium near x_des: %s", name, failure)
        return Variant(name=name, recipe=recipe, lqr=lqr, u_eq=u_eq, closed_loop=cl, equilibrium=eq, converged_set=None,
                       slice=None, failure=failure)
    _check_divergence_bound(spec, eq, converged_set)
    try:
        slice_ = Slice2D.through(spec.slice_states, plant.state_names, eq.x_star)
    except CasroaError:
        raise ProblemFileError(spec.path, "slice.states", f"two of {list(plant.state_names)}",
                               list(spec.slice_states)) from None
    return Variant(name=name, recipe=recipe, lqr=lqr, u_eq=u_eq, closed_loop=cl, equilibrium=eq, converged_set=converged_set,
                   slice=slice_)


def _check_divergence_bound(spec: ProblemSpec, eq, converged_set) -> None:
    """A bound that the converged set itself crosses would call every trajectory diverged."""
    V = converged_set.V
    if getattr(V, "P", None) is None:
        return
    reach = float(np.max(np.abs(eq.x_star) + np.sqrt(converged_set.level * np.diag(np.linalg.inv(V.P)))))
    if not spec.simulation.divergence_bound > reach:
        raise ProblemFileError(spec.path, "simulation.divergence_bound",
                               f"a bound above the converged set's largest |state| ({reach:.4g})",
                               spec.simulation.divergence_bound,
                               detail="a trajectory diverges when any |state| exceeds it, so every one would")


def build_variant(spec: ProblemSpec, name: str, models: DesignModels | None, plant: ControlSystem) -> Variant:
    """Design the controller ``name`` (a recipe, ``"main"``, or a custom recipe) and close the loop."""
    c = spec.controller
    if c.kind == "none":
        x_des = _vec(spec, "x_des", c.x_des, plant.nx, f"one per state {list(plant.state_names)}")
        return _finish_variant(spec, name, plant, NoInput(), np.zeros(plant.nx) if x_des is None else x_des)
    if name == "main":
        recipe = Recipe(gains=c.design_model, trim=c.design_model)
    elif name in BUILTIN_RECIPES:
        recipe = BUILTIN_RECIPES[name]
    else:
        comp = spec.custom_recipes[name]
        fn = resolve_factory(spec.path, comp, {}, "recipe")
        try:
            controller = fn(models)
        except (CasroaError, ValueError, TypeError) as exc:
            raise ProblemFileError(spec.path, f"{comp.key}.factory", "a recipe that designs a controller",
                                   comp.factory, detail=f"{type(exc).__name__}: {exc}") from None
        if not isinstance(controller, Controller):
            raise ProblemFileError(spec.path, f"{comp.key}.factory", "a function returning a casroa Controller",
                                   type(controller).__name__)
        return _finish_variant(spec, name, plant, controller, models.x_des)
    try:
        design = design_controller(models, recipe)
    except CasroaError as exc:
        if isinstance(exc, NotLinearisable) and len(spec.controllers) == 1:
            raise ProblemFileError(spec.path, _model_key(spec), "a model that can be linearised at x_des",
                                   detail=str(exc)) from None
        if len(spec.controllers) == 1:
            raise ProblemFileError(spec.path, "controller", f"a controller design '{name}' that exists",
                                   detail=str(exc)) from None
        log.warning("controller '%s' could not be designed: %s", name, exc)
        return Variant(name=name, recipe=recipe, lqr=None, u_eq=None, closed_loop=None, equilibrium=None,
                       converged_set=None, slice=None, failure=f"design failed: {exc}")
    return _finish_variant(spec, name, plant, design.controller, models.x_des, recipe=design.recipe,
                           lqr=design.lqr, u_eq=design.u_eq)


def build_problem(spec: ProblemSpec, *, cache_dir: Path | None = None, retrain: bool = False, jobs: int = 1,
                  progress: Callable | None = None, before_training: Callable | None = None) -> Problem:
    """Build model, plant (model + disturbance), the learned model if any, and every variant.
    ``before_training(problem)``: told of the problem as far as it is built before the network is
    trained (model, plant and the nominal variant, whose loop gives the data), so its caller can
    start that variant's work meanwhile."""
    model = build_component(spec.path, spec.model, BUILTIN_SYSTEMS, "system", ControlSystem)
    plant = model
    if spec.disturbance is not None:
        term = build_component(spec.path, spec.disturbance, BUILTIN_TERMS, "term", AdditiveTerm)
        try:
            plant = model.add(term)
        except CasroaError as exc:
            raise ProblemFileError(spec.path, spec.disturbance.key, "a term that fits the model",
                                   detail=str(exc)) from None
    names = list(plant.state_names)
    domain = spec.estimator_settings["volume"].domain
    if domain is not None and len(domain) != plant.nx:
        raise ProblemFileError(spec.path, "estimators.volume.domain", f"one [low, high] per state {names}",
                               [list(s) for s in domain])
    if spec.certificate_P is not None and len(spec.certificate_P) != plant.nx:
        raise ProblemFileError(spec.path, "certificate.P", f"a {plant.nx} x {plant.nx} matrix (states {names})",
                               [list(r) for r in spec.certificate_P])
    c = spec.controller
    if c.kind == "none" and plant.nu:
        raise ProblemFileError(spec.path, "controller.kind", "'lqr' for a model with inputs", c.kind)
    if c.kind != "none" and plant.nu == 0:
        raise ProblemFileError(spec.path, "controller.kind", "'none' for a model without inputs", c.kind)
    models = None if c.kind == "none" else design_models(spec, model, plant, None)

    def variant(name: str, models) -> Variant:  # its converged set's proof reports its steps
        label = f"{name}: converged set"
        hook = None if progress is None else progress(label)
        if hook is not None:
            hook.plan(None, label, unit="steps")
        with reporting(hook):
            return build_variant(spec, name, models, plant)

    built: dict[str, Variant] = {}
    learned, learning = None, None
    if spec.learning is not None:
        from casroa.learning.pipeline import learn_disturbance

        # SPEC.md: the training data come from the nominal controller, whatever is compared.
        built["nominal"] = variant("nominal", models)
        if before_training is not None and built["nominal"].failure is None and "nominal" in spec.controllers:
            before_training(Problem(spec=spec, model=model, plant=plant, variants=(built["nominal"],)))
        learning = learn_disturbance(spec, model, built["nominal"], cache_dir=cache_dir, retrain=retrain, jobs=jobs,
                                     progress=progress)
        learned = learning.model
        models = design_models(spec, model, plant, learned)
    for i, extra in enumerate(spec.more_slices):  # a typo is an error now, not after the first slice's work
        if any(n not in plant.state_names for n in extra.states):
            raise ProblemFileError(spec.path, f"slice.also[{i}].states", f"two of {names}", list(extra.states))
    variants = [built.get(n) or variant(n, models) for n in spec.controllers]
    if all(v.failure is not None for v in variants):
        raise ProblemFileError(spec.path, "compare.controllers", "at least one design with a stable equilibrium",
                               list(spec.controllers), detail="; ".join(f"{v.name}: {v.failure}" for v in variants))
    return Problem(spec=spec, model=model, plant=plant, variants=tuple(variants), learned_model=learned,
                   learning=learning, translations=_translations(variants))


def _translations(variants) -> dict[str, Translation]:
    """Each variant whose closed loop is an exact translate of an earlier one's, with the first such."""
    out = {}
    usable = [v for v in variants if v.failure is None]
    for k, v in enumerate(usable):
        for source in usable[:k]:
            t = exact_translation(source.closed_loop, v.closed_loop, source.name)
            if t is not None:
                log.info("%s: its closed loop is %s", v.name, t.describe(v.closed_loop.state_names))
                out[v.name] = t
                break
    return out


def on_slice(problem: Problem, index: int) -> Problem:
    """The same problem (models, controllers, converged sets) measured on ``[[slice.also]]`` entry
    ``index``: its slice through each variant's x* and its estimator settings."""
    extra: SliceSpec = problem.spec.more_slices[index]
    names = problem.plant.state_names
    try:
        variants = tuple(v if v.failure is not None else
                         dataclasses.replace(v, slice=Slice2D.through(extra.states, names, v.equilibrium.x_star))
                         for v in problem.variants)
    except CasroaError:
        raise ProblemFileError(problem.spec.path, f"slice.also[{index}].states", f"two of {list(names)}",
                               list(extra.states)) from None
    spec = dataclasses.replace(problem.spec, slice_states=extra.states, more_slices=(),
                               estimator_settings={**problem.spec.estimator_settings, **extra.settings})
    return dataclasses.replace(problem, spec=spec, variants=variants)
