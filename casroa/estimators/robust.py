"""The ``robust`` estimator: the largest level of the quadratic ``V`` proven by SOS robust to a proven
Taylor-model remainder, for loops that are not polynomial (:mod:`casroa.certificates.robust`); for
the plant, or the learned or nominal model under the same controller."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import casadi as ca

from casroa.certificates.certificate import CertificateStatus
from casroa.certificates.converged_set import certificate_candidate
from casroa.certificates.robust import RobustSosSettings, certify_robust
from casroa.errors import InvalidSetting, ProblemFileError
from casroa.estimators.base import (
    Estimator,
    FigureStyle,
    check_controllers,
    for_variant,
)
from casroa.estimators.loops import certificate_matrix, model_loop
from casroa.formatting import area
from casroa.interval.kinks import count_kinks

__all__ = ["ESTIMATOR", "ROBUST_MODELS", "RobustSpec", "shell_cost"]

log = logging.getLogger(__name__)

ROBUST_MODELS = ("plant", "learned", "nominal")


@dataclass(frozen=True, kw_only=True)
class RobustSpec:
    """The ``[estimators.robust]`` table.

    Parameters
    ----------
    settings : RobustSosSettings
        The proof's settings (their keys sit in the same table).
    models : list of str
        One certificate per model: ``plant`` certifies the variant's own closed loop (result
        ``robust``); ``learned`` closes its controller around the learned model (nominal model +
        network, the model the learned designs rest on; result ``robust_learned``); ``nominal``
        around the model without the disturbance (``robust_nominal``).
    controllers : list of str
        The controller variants to certify (empty: all).
    """

    settings: RobustSosSettings = field(default_factory=RobustSosSettings)
    models: tuple[str, ...] = ("plant",)
    controllers: tuple[str, ...] = ()

    def __post_init__(self):
        bad = [m for m in self.models if m not in ROBUST_MODELS]
        if bad or not self.models:
            raise InvalidSetting("models", f"a non-empty list drawn from {list(ROBUST_MODELS)}", list(self.models))


def _validate(ctx) -> None:
    check_controllers(ctx, "robust")
    spec = ctx.settings["robust"]
    if "learned" in spec.models and not ctx.learning:
        raise ProblemFileError(ctx.path, "estimators.robust.models", "'plant' or 'nominal' (no [learning] table: "
                               "there is no learned model)", list(spec.models))


def _run(ctx):
    """One certificate per model listed (the learned model only under a design that uses it: the
    compensated and re-designed ones).  On another model than the plant, ``V`` is the file's
    ``[certificate] P``, else the LQR's ``S`` where it is a Lyapunov matrix of that loop (else the
    shifted one, as for the converged set)."""
    spec, problem, variant = ctx.settings, ctx.problem, ctx.variant
    if not for_variant(spec, variant):
        return []
    out = []
    for model in spec.models:
        rests_on_it = variant.recipe is not None and "learned" in (variant.recipe.gains, variant.recipe.trim)
        if model == "learned" and not rests_on_it:
            log.info("%s / robust: the learned model is certified only under the designs that use it", variant.name)
            continue
        loop, eq = model_loop(problem, variant, model)
        moved = None if model != "plant" else ctx.moved("robust", n_check_points=spec.settings.n_check_points,
                                                        seed=spec.settings.seed)
        if moved is not None:  # the loop is an exact translate of one proven before: the same proof
            out.append(moved)
            continue
        if model == "plant" or problem.spec.certificate_P is not None:
            P, source = certificate_matrix(problem, variant)
        else:
            P, source = certificate_candidate(eq, None if variant.lqr is None else variant.lqr.S,
                                              "the LQR's S" if variant.lqr is not None else "")
        out.append(certify_robust(loop, eq.x_star, P, P_source=source, settings=spec.settings, model=model))
    return out


def shell_cost(loop: ca.Function) -> float:
    """About how many seconds one shell of a closed loop's robust proof costs: one SDP per kink
    region (``2^kinks``, the loop's ``|v|``, ``fmin`` and ``fmax``; about 1 s each on the planar
    quadrotor) and a Taylor-model replay that grows with the loop's instructions (about 1 s per
    2,000: the learned model's 2,088, a tanh network inside)."""
    return 2.0 ** min(count_kinks(loop), 8) + loop.n_instructions() / 2000  # 8: taylor_models' 256 regions at most


def _weight(problem, variant, spec) -> float:
    """:func:`shell_cost` of the part's loops, so the longest parts are forked first.  Measured on the
    paper's problem: the re-designed plant loop (110 instructions, 2 kinks) took 57 s, its learned
    loop 42 s; by instructions alone the plant's was forked last and ran on alone for the last 35 s
    of the main job (165 s; 149 s with this order)."""
    return sum(shell_cost(model_loop(problem, variant, m)[0].function()) for m in spec.models
               if m != "learned" or problem.learned_model is not None)


def _cell(e, sc) -> str:
    if e["status"] != CertificateStatus.PROVEN:
        return f"no level: {e['message']}"
    p = e["proof"]
    whose = "" if e.get("certifies", "plant") == "plant" else f" for the {e['certifies']} (not the plant simulated)"
    up = e.get("rho_upper", float("nan"))
    bound = f"; rho* <= {up:.5g} (level/rho* >= {e['level'] / up:.3f})" if up and math.isfinite(up) else ""
    return (f"level = {e['level']:.5g} (proven{whose}){bound}: {p['method']}; P from {e['P_source']}; sampled "
            f"Vdot >= 0: {e.get('sampled_violations', 0)} of {e.get('sampled_points', 0)}")


ESTIMATOR = Estimator(
    name="robust", settings=RobustSpec, run=_run, proves=True, cell=_cell, area_cell=lambda e, sc: area(e["area"], sc),
    validate=_validate, by_default=lambda settings: False,  # minutes in 6 states: asked for by name
    parts=lambda spec: [replace(spec, models=(model,)) for model in spec.models],  # one proof per model
    moves=lambda spec: spec.models == ("plant",),
    weight=_weight,
    figure=FigureStyle(title="robust SOS certificate", colour="tab:brown", linestyle=":", width=1.8, zorder=5.6,
                       short="robust SOS"),
)
