"""The one registry of estimators: name -> where its settings are -> the function -> its result.

Every result has ``name``, ``area``, ``counts``, ``wall_time`` and one ``summary()``.  The
simulation estimators are called ``run(simulator, slice, settings, progress=..., **extra)``;
a certificate (``simulates = False``) is called ``run(problem, variant)``.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from casroa.control import close_loop, find_equilibrium
from casroa.errors import CasroaError, NonPolynomialError
from casroa.interval.certificate import IntervalCertificate, prove_certificate
from casroa.roa.grid import estimate_grid
from casroa.roa.rays import estimate_rays
from casroa.roa.sampling import estimate_sampling
from casroa.roa.volume import estimate_volume
from casroa.simulate.target import certificate_candidate
from casroa.sos.certify import SosResult, certify_roa
from casroa.sos.lyapunov import LyapunovResult, certify_lyapunov
from casroa.sos.robust import RobustSosResult, certify_robust
from casroa.sos.size import SdpTooLarge

__all__ = ["ESTIMATORS", "Estimator", "certificate_matrix", "estimate_interval", "estimate_lyapunov", "estimate_robust", "estimate_sos"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Estimator:
    """``settings``: the :class:`~casroa.problems.spec.ProblemSpec` attribute holding its settings;
    ``checkpoints``: it takes a ``checkpoint=`` to save finished work (``--resume``);
    ``measures_certificates``: it takes the certificates found before it (``certificates=``)."""

    name: str
    settings: str
    run: Callable
    simulates: bool = True
    checkpoints: bool = False
    measures_certificates: bool = False
    uses_simulator: bool = False  # a certificate that simulates to search (``run(problem, variant, simulator)``)


def certificate_matrix(problem, variant) -> tuple[np.ndarray, str]:
    """The ``P`` of ``V = (x-x*)^T P (x-x*)`` both certificates use: the file's ``[certificate] P``;
    else the converged set's ``P``: the LQR's ``S`` where it is a Lyapunov matrix at x*, and
    ``J^T P + P J = -I`` at x* without a controller (what Drake's RegionOfAttraction and LyZNet use)."""
    P = problem.spec.certificate_P
    if P is not None:
        return np.array(P, dtype=float), "the problem file ([certificate] P)"
    # The converged set's P is the LQR's S wherever S is a Lyapunov matrix at x*, and otherwise the
    # shifted Lyapunov equation's solution (a re-designed loop on the plant): both certificates follow it.
    return variant.target.P, variant.target.P_source


def estimate_sos(problem, variant) -> SosResult:
    """The SOS certificate for one variant (``V`` from its LQR's S), as an estimator result.

    A model that is not polynomial is a result (status ``not_polynomial``), not an error.
    """
    spec = problem.spec.sos
    loop, eq = _model_loop(problem, variant, spec.model)
    x_star = eq.x_star
    S, _ = certificate_matrix(problem, variant)
    certifies = "plant" if spec.model == "plant" else "nominal model"
    try:
        return dataclasses.replace(certify_roa(loop, x_star, S, spec.settings, slice_indices=variant.slice.indices),
                                   certifies=certifies)
    except CasroaError as exc:
        # A result, not an error: the table says not_polynomial (and the interval certificate needs no polynomial).
        log.log(logging.INFO if isinstance(exc, NonPolynomialError) else logging.WARNING, "%s / sos: %s",
                variant.name, exc)
        return SosResult(levels=(), rho=0.0, verified=False, rho_upper=float("nan"), upper_point=None, S=S,
                         centre=x_star, slice_indices=variant.slice.indices, area=float("nan"),
                         approximation="", polynomial_error=float("nan"), equilibrium_residual=float("nan"),
                         symmetry=[], wall_time=0.0, settings=spec.settings,
                         status="not_polynomial" if isinstance(exc, NonPolynomialError) else
                         "too_large" if isinstance(exc, SdpTooLarge) else "failed",
                         message=str(exc), certifies=certifies)


def _model_loop(problem, variant, model: str):
    """The variant's controller around ``model`` ("plant": its own closed loop; "nominal": the model
    without the disturbance; "learned": the learned model), with that loop's equilibrium."""
    if model == "plant":
        return variant.closed_loop, variant.equilibrium
    system = problem.model if model == "nominal" else problem.learned_model
    loop = close_loop(system, variant.closed_loop.controller)
    return loop, find_equilibrium(loop, variant.equilibrium.x_des)


def estimate_robust(problem, variant) -> list[RobustSosResult]:
    """The largest level of the same ``V`` proven by SOS robust to a proven Taylor-model remainder
    (any closed loop the interval evaluator replays: trig, kinks, networks), one per model listed
    (the learned model only under a design that uses it: the compensated and re-designed ones).
    On another model than the plant, ``V`` is the file's ``[certificate] P``, else the LQR's ``S``
    where it is a Lyapunov matrix of that loop (else the shifted one, as for the converged set)."""
    spec = problem.spec.robust
    out = []
    for model in spec.models:
        rests_on_it = variant.recipe is not None and "learned" in (variant.recipe.gains, variant.recipe.trim)
        if model == "learned" and not rests_on_it:
            log.info("%s / robust: the learned model is certified only under the designs that use it", variant.name)
            continue
        loop, eq = _model_loop(problem, variant, model)
        if model == "plant" or problem.spec.certificate_P is not None:
            P, source = certificate_matrix(problem, variant)
        else:
            P, source = certificate_candidate(eq, None if variant.lqr is None else variant.lqr.S,
                                              "the LQR's S" if variant.lqr is not None else "")
        out.append(certify_robust(loop, eq.x_star, P, P_source=source, settings=spec.settings, model=model,
                                  slice_indices=variant.slice.indices))
    return out


def estimate_interval(problem, variant) -> IntervalCertificate:
    """The largest level of the same ``V`` proven by interval arithmetic, for the model itself
    (trig, saturation and networks included; no Taylor truncation)."""
    P, source = certificate_matrix(problem, variant)
    return prove_certificate(variant.closed_loop, variant.equilibrium.x_star, P, P_source=source,
                             settings=problem.spec.interval, slice_indices=variant.slice.indices)


def estimate_lyapunov(problem, variant, simulator) -> LyapunovResult:
    """A polynomial ``V`` searched with the variant's simulations and proven for its closed loop,
    starting from the quadratic the other certificates use; trained on the volume estimator's
    domain unless ``[estimators.lyapunov] domain`` names one."""
    settings = problem.spec.lyapunov
    if settings.domain is None and problem.spec.volume.domain is not None:
        settings = dataclasses.replace(settings, domain=problem.spec.volume.domain)
    P, _ = certificate_matrix(problem, variant)
    return certify_lyapunov(variant.closed_loop, variant.equilibrium.x_star, P, simulator, settings,
                            slice_indices=variant.slice.indices)


# In the order a run does them: the volume estimator measures the certificates found before it.
ESTIMATORS: dict[str, Estimator] = {e.name: e for e in (
    Estimator(name="rays", settings="rays", run=estimate_rays),
    Estimator(name="sampling", settings="sampling", run=estimate_sampling),
    Estimator(name="grid", settings="grid", run=estimate_grid, checkpoints=True),
    Estimator(name="sos", settings="sos", run=estimate_sos, simulates=False),
    Estimator(name="interval", settings="interval", run=estimate_interval, simulates=False),
    Estimator(name="robust", settings="robust", run=estimate_robust, simulates=False),
    Estimator(name="lyapunov", settings="lyapunov", run=estimate_lyapunov, simulates=False, uses_simulator=True),
    Estimator(name="volume", settings="volume", run=estimate_volume, measures_certificates=True),
)}
