"""``summary.json`` of a problem run: everything a reader needs to interpret the estimates, as plain
(strict-in-shape) JSON types."""

from __future__ import annotations

import os
import platform
from typing import Mapping

from casroa._version import __version__
from casroa.certificates.converged_set import describe_converged_set
from casroa.formatting import area_unit
from casroa.jsonable import dumps, jsonable
from casroa.report.warnings import consistency_warnings

__all__ = ["problem_summary", "to_json"]


def to_json(summary: Mapping) -> str:
    """Strict JSON text (non-finite numbers as the strings of :mod:`casroa.jsonable`)."""
    return dumps(summary, indent=2) + "\n"


def _variant_block(variant, estimates: Mapping[str, dict]) -> dict:
    eq = variant.equilibrium
    return {
        "recipe": None if variant.recipe is None else {"gains": variant.recipe.gains, "trim": variant.recipe.trim},
        "controller": None if variant.closed_loop is None else variant.closed_loop.controller.describe(),
        "failure": variant.failure,
        "equilibrium": None if eq is None else {"x_star": eq.x_star, "x_des": eq.x_des, "offset": eq.offset,
                                                "residual": eq.residual, "poles": eq.poles, "stable": eq.stable},
        "lqr": None if variant.lqr is None else {
            "K": variant.lqr.K, "S": variant.lqr.S, "poles": variant.lqr.poles, "u_eq": variant.u_eq,
            "A": variant.lqr.A, "B": variant.lqr.B,
        },
        "converged_set": None if variant.converged_set is None else describe_converged_set(variant.converged_set),
        "estimates": dict(estimates),
        "warnings": [w.text for w in consistency_warnings(estimates)],
    }


def problem_summary(problem, *, estimates: Mapping[str, Mapping[str, dict]], jobs: int,
                    status: str, backend: Mapping | None = None, run_wall_time_s: float | None = None) -> dict:
    """Everything a reader needs to interpret the areas: settings, x*, LQR, estimates.

    ``estimates`` maps variant name -> estimator name -> that estimator's summary.
    The first variant's blocks are also given at the top level.
    """
    spec = problem.spec
    main = problem.main
    blocks = {v.name: _variant_block(v, estimates.get(v.name, {})) for v in problem.variants}
    first = blocks[main.name]
    out = {
        "problem": {"name": spec.name, "description": spec.description, "file": spec.path.name, "seed": spec.seed,
                    "paper_table": spec.paper_table},
        "status": status,
        "casroa_version": __version__,
        "machine": {"python": platform.python_version(), "jobs": jobs, "cores": os.cpu_count(),
                    "run_wall_time_s": run_wall_time_s,
                    **(dict(backend) if backend else {})},
        "settings": {
            "plant": problem.plant.name,
            "plant_parameters": dict(problem.plant.parameters),
            "input_names": list(problem.plant.input_names),
            "controller": main.closed_loop.controller.describe(),
            "simulation": {"dt": spec.simulation.dt, "horizon": spec.simulation.horizon,
                           "divergence_bound": spec.simulation.divergence_bound, "method": spec.simulation.method,
                           "engine": spec.simulation.engine, "fast_math": spec.simulation.fast_math},
            "slice": {"states": list(spec.slice_states), "through": "x*",
                      "units": [problem.plant.unit(n) for n in spec.slice_states]},
            "converged_set": describe_converged_set(main.converged_set),
            "sos_model": spec.estimator_settings["sos"].model,
            "area_units": area_unit([problem.plant.unit(n) for n in spec.slice_states]),
        },
        "equilibrium": {"state_names": list(problem.plant.state_names), **first["equilibrium"],
                        "poles": main.equilibrium.poles},
        "lqr": first["lqr"],
        "estimates": first["estimates"],
        "warnings": first["warnings"],
    }
    if len(problem.variants) > 1:
        out["controllers"] = blocks
    if problem.learning is not None:
        out["learning"] = problem.learning.summary()
    return jsonable(out)

