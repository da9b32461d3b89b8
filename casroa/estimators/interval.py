"""The ``interval`` estimator: the largest level of the quadratic ``V`` proven by interval arithmetic
for the closed loop itself (:mod:`casroa.certificates.interval`)."""

from __future__ import annotations

from casroa.certificates.certificate import CertificateStatus
from casroa.certificates.interval import IntervalCertificateSettings, prove_certificate
from casroa.estimators.base import Estimator, FigureStyle
from casroa.estimators.loops import certificate_matrix
from casroa.formatting import area

__all__ = ["ESTIMATOR"]


def _run(ctx):
    moved = ctx.moved("interval", n_check_points=ctx.settings.n_check_points, seed=ctx.settings.seed)
    if moved is not None:  # the loop is an exact translate of one proven before: the same proof
        return moved
    P, source = certificate_matrix(ctx.problem, ctx.variant)
    return prove_certificate(ctx.variant.closed_loop, ctx.variant.equilibrium.x_star, P, P_source=source,
                             settings=ctx.settings)


def _cell(e, sc) -> str:
    if e["status"] != CertificateStatus.PROVEN:
        return f"no level: {e['message']}"
    return (f"level = {e['level']:.5g} (proven), P from {e['P_source']}; sampled Vdot >= 0: "
            f"{e.get('sampled_violations', 0)} of {e.get('sampled_points', 0)}")


ESTIMATOR = Estimator(
    name="interval", settings=IntervalCertificateSettings, run=_run, proves=True, cell=_cell,
    area_cell=lambda e, sc: area(e["area"], sc), parts=lambda settings: [settings],
    moves=lambda settings: True,
    figure=FigureStyle(title="interval certificate", colour="tab:orange", linestyle="-.", width=1.4, zorder=5.5,
                       short="interval"),
)
