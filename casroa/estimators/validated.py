"""The ``validated`` estimator: cells of the slice proven to converge by validated integration into
a proven certificate (:mod:`casroa.roa.validated`, :mod:`casroa.interval.flow`)."""

from __future__ import annotations

from casroa.estimators.base import Estimator, check_controllers, for_variant
from casroa.formatting import area
from casroa.roa.validated import ValidatedSettings, certify_cells

__all__ = ["ESTIMATOR"]


def _run(ctx):
    v = ctx.variant
    if not for_variant(ctx.settings, v):
        return []
    return certify_cells(v.closed_loop, v.slice, v.converged_set, ctx.certificates, ctx.simulator, ctx.settings,
                         horizon=ctx.problem.spec.simulation.horizon, jacobian=v.equilibrium.jacobian,
                         progress=ctx.progress)


def _cell(e, sc) -> str:
    return (f"certified {area(e['area_certified'], sc)} (proven), undecided {area(e['area_undecided'], sc)}, "
            f"boundary {area(e['area_boundary'], sc)}; {e['n_certified']} of {e['n_cells']} cells")


def _notes(e, summary) -> list[str]:
    rays = summary["estimates"].get("rays")
    share = (f" ({100 * e['area_certified'] / rays['area']:.1f} % of the rays area)"
             if rays and rays.get("area") else "")
    stopped = ", ".join(f"{k} {v}" for k, v in sorted(e["stopped"].items()))
    fails = e["check_failures"]
    return [f"- validated: certified area {e['area_certified']:.6g}{share}, a proof: every initial state of "
            f"{e['n_certified']} cells reaches a proven set ({', '.join(f'{k} {v}' for k, v in e['entered'].items())})"
            f" in at most {e['time_to_enter_max'] or 0:.3g} s, by validated integration; {e['n_integrated']} cells "
            f"integrated ({stopped}), {e['splits']} split, finest cell {e['finest_cell']:.4g}; "
            f"{e['check_points']} simulated points in the certified cells, "
            + (f"**{fails} did not converge: a proof is wrong**" if fails else "all converged") + "; "
            f"{e['time_integrating_s']:.1f} s integrating, {e['time_simulating_s']:.1f} s simulating."]


ESTIMATOR = Estimator(name="validated", settings=ValidatedSettings, run=_run, proves=False, cell=_cell,
                      area_cell=lambda e, sc: area(e["area_certified"], sc), notes=_notes,
                      validate=lambda fc: check_controllers(fc, "validated"),
                      by_default=lambda settings: False)
