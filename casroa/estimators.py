"""The one registry of estimators: name -> where its settings are -> the function -> its result.

Every result has ``name``, ``area``, ``counts``, ``wall_time`` and one ``summary()``.  The
simulation estimators are called ``run(simulator, slice, settings, progress=..., **extra)``;
a certificate (``simulates = False``) is called ``run(problem, variant)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

from casroa.control import close_loop, find_equilibrium
from casroa.errors import CasroaError, NonPolynomialError
from casroa.roa.grid import estimate_grid
from casroa.roa.rays import estimate_rays
from casroa.roa.sampling import estimate_sampling
from casroa.sos.certify import SosResult, certify_roa

__all__ = ["ESTIMATORS", "Estimator", "estimate_sos"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Estimator:
    """``settings``: the :class:`~casroa.problems.spec.ProblemSpec` attribute holding its settings;
    ``checkpoints``: it takes a ``checkpoint=`` to save finished work (``--resume``)."""

    name: str
    settings: str
    run: Callable
    simulates: bool = True
    checkpoints: bool = False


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
    # V = x^T S x with the LQR's S; without an LQR, the P of the linearisation's Lyapunov equation.
    S = variant.lqr.S if variant.lqr is not None else variant.target.P
    try:
        return certify_roa(loop, x_star, S, spec.settings, slice_indices=variant.slice.indices)
    except CasroaError as exc:
        log.warning("%s / sos: %s", variant.name, exc)
        return SosResult(levels=(), rho=0.0, verified=False, rho_upper=float("nan"), upper_point=None, S=S,
                         centre=x_star, slice_indices=variant.slice.indices, area=float("nan"),
                         approximation="", polynomial_error=float("nan"), equilibrium_residual=float("nan"),
                         symmetry=[], wall_time=0.0, settings=spec.settings,
                         status="not_polynomial" if isinstance(exc, NonPolynomialError) else "failed",
                         message=str(exc))


ESTIMATORS: dict[str, Estimator] = {e.name: e for e in (
    Estimator(name="rays", settings="rays", run=estimate_rays),
    Estimator(name="sampling", settings="sampling", run=estimate_sampling),
    Estimator(name="grid", settings="grid", run=estimate_grid, checkpoints=True),
    Estimator(name="sos", settings="sos", run=estimate_sos, simulates=False),
)}
