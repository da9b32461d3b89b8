"""The ``sampling`` estimator: the paper's graphical method, the convex hull of the converged random
initial states, over several seeds (:mod:`casroa.roa.sampling`)."""

from __future__ import annotations

from casroa.estimators.base import Estimator
from casroa.formatting import area
from casroa.roa.sampling import SamplingSettings, estimate_sampling
from casroa.toml_tables import settings_from_table

__all__ = ["ESTIMATOR"]


def _run(ctx):
    return estimate_sampling(ctx.simulator, ctx.variant.slice, ctx.settings, progress=ctx.progress)


def _read(reader, seed: int) -> SamplingSettings:
    """``n_seeds`` (default 5) seeds from the problem's: ``seed, seed + 1, ...``."""
    n_seeds = reader.number("n_seeds", 5, integer=True)
    if not 1 <= n_seeds <= 1000:  # each seed is a full draw of n_points: more would never finish
        raise reader.fail("n_seeds", "an integer in [1, 1000]", n_seeds)
    return settings_from_table(SamplingSettings, reader, fixed={"seeds": tuple(range(seed, seed + n_seeds))})


def _cell(e, sc) -> str:
    return (f"± {area(e['area_std'], sc)} (sd over {len(e['areas_by_seed'])} seeds; "
            f"min {area(e['area_min'], sc)}, max {area(e['area_max'], sc)})")


def _area_cell(e, sc) -> str:
    return f"{area(e['area'], sc)} ± {area(e['area_std'], sc)}"


def _notes(e, summary) -> list[str]:
    return [f"- sampling: area is the mean over seeds of the convex hull of converged points "
            f"({e['settings']['n_initial']} + {e['settings']['n_boundary']} per seed, box "
            f"{e['settings']['box']})."]


ESTIMATOR = Estimator(name="sampling", settings=SamplingSettings, run=_run, proves=False, cell=_cell,
                      area_cell=_area_cell, notes=_notes, read=_read, per_slice=True)
