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
from casroa.sos.certify import SosResult, certify_roa

__all__ = ["ESTIMATORS", "Estimator", "certificate_matrix", "estimate_interval", "estimate_sos"]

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
    loop = variant.closed_loop
    x_star = variant.equilibrium.x_star
    if spec.model == "nominal":
        loop = close_loop(problem.model, variant.closed_loop.controller)
        x_star = find_equilibrium(loop, variant.equilibrium.x_des).x_star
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
                         status="not_polynomial" if isinstance(exc, NonPolynomialError) else "failed",
                         message=str(exc), certifies=certifies)


def estimate_interval(problem, variant) -> IntervalCertificate:
    """The largest level of the same ``V`` proven by interval arithmetic, for the model itself
    (trig, saturation and networks included; no Taylor truncation)."""
    P, source = certificate_matrix(problem, variant)
    return prove_certificate(variant.closed_loop, variant.equilibrium.x_star, P, P_source=source,
                             settings=problem.spec.interval, slice_indices=variant.slice.indices)


# In the order a run does them: the volume estimator measures the certificates found before it.
ESTIMATORS: dict[str, Estimator] = {e.name: e for e in (
    Estimator(name="rays", settings="rays", run=estimate_rays),
    Estimator(name="sampling", settings="sampling", run=estimate_sampling),
    Estimator(name="grid", settings="grid", run=estimate_grid, checkpoints=True),
    Estimator(name="sos", settings="sos", run=estimate_sos, simulates=False),
    Estimator(name="interval", settings="interval", run=estimate_interval, simulates=False),
    Estimator(name="volume", settings="volume", run=estimate_volume, measures_certificates=True),
)}
