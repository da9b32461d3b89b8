"""The ``lyapunov`` estimator: a polynomial ``V`` searched with the variant's simulations and proven
for its closed loop (:mod:`casroa.certificates.lyapunov`)."""

from __future__ import annotations

import dataclasses

from casroa.certificates.certificate import CertificateStatus
from casroa.certificates.lyapunov.estimator import LyapunovSettings, certify_lyapunov
from casroa.errors import ProblemFileError
from casroa.estimators.base import Estimator, FigureStyle
from casroa.estimators.loops import certificate_matrix
from casroa.formatting import area, percent

__all__ = ["ESTIMATOR"]


def _run(ctx):
    """Starting from the quadratic the other certificates use; trained on the volume estimator's
    domain unless ``[estimators.lyapunov] domain`` names one."""
    settings = ctx.settings
    volume = ctx.problem.spec.estimator_settings["volume"]
    if settings.domain is None and volume.domain is not None:
        settings = dataclasses.replace(settings, domain=volume.domain)
    P, _ = certificate_matrix(ctx.problem, ctx.variant)
    return certify_lyapunov(ctx.variant.closed_loop, ctx.variant.equilibrium.x_star, P, ctx.simulator, settings,
                            slice_indices=ctx.variant.slice.indices)


def _validate(ctx) -> None:
    if "volume" in ctx.run and ctx.settings["volume"].domain is None:
        return  # the volume estimator's missing domain is the one to report: this one follows from it
    if "lyapunov" in ctx.run and ctx.settings["lyapunov"].domain is None and ctx.settings["volume"].domain is None:
        raise ProblemFileError(ctx.path, "estimators.lyapunov.domain", "one [low, high] per state (where the search "
                               "simulates), or an [estimators.volume] domain", detail="the key is missing")


def _cell(e, sc) -> str:
    sr = e.get("search") or {}
    found = (f"V of degree {sr['degree']} ({sr['path']}; {percent(sr['covered'])} of the training samples that "
             f"converge inside its set, found in {sr['time_s']:.1f} s)") if sr else "no V"
    if e["status"] != CertificateStatus.PROVEN:
        return f"no level ({e['status']}): {e['message']}; {found}"
    return (f"level = {e['level']:.4g} of the candidate's 1 (proven): {found}; {e['how']}; sampled Vdot >= 0 in "
            f"the shell: {e.get('sampled_violations', 0)} of {e.get('sampled_points', 0)} drawn")


ESTIMATOR = Estimator(
    name="lyapunov", settings=LyapunovSettings, run=_run, proves=True, cell=_cell,
    area_cell=lambda e, sc: area(e["area"], sc), validate=_validate,
    by_default=lambda settings: False,  # minutes in 6 states: asked for by name
    figure=FigureStyle(title="polynomial V certificate", colour="tab:red", linestyle="-", width=1.8, zorder=5.7,
                       short="polynomial V"),
)
