"""``summary.json`` and ``table.md`` for a problem run."""

from __future__ import annotations

import json
import platform
from typing import Mapping

import numpy as np

from casroa import __version__
from casroa.problems.build import Problem

__all__ = ["problem_summary", "markdown_table", "to_json"]


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, complex) or isinstance(obj, np.complexfloating):
        return {"re": float(obj.real), "im": float(obj.imag)}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def to_json(summary: Mapping) -> str:
    return json.dumps(_jsonable(summary), indent=2) + "\n"


def problem_summary(problem: Problem, *, estimates: Mapping[str, dict], jobs: int, status: str) -> dict:
    """Everything a reader needs to interpret the areas: settings, x*, LQR, estimates."""
    spec = problem.spec
    eq = problem.equilibrium
    out = {
        "problem": {"name": spec.name, "description": spec.description, "file": spec.path.name, "seed": spec.seed},
        "status": status,
        "casroa_version": __version__,
        "machine": {"python": platform.python_version(), "jobs": jobs},
        "settings": {
            "plant": problem.plant.name,
            "plant_parameters": dict(problem.plant.parameters),
            "controller": problem.closed_loop.controller.describe(),
            "simulation": {"dt": spec.simulation.dt, "horizon": spec.simulation.horizon,
                           "divergence_bound": spec.simulation.divergence_bound, "method": spec.simulation.method},
            "slice": {"states": list(spec.slice_states), "through": "x*"},
            "converged_set": problem.target.describe(),
            "area_units": "product of the slice states' units (m^2 for x, y)",
        },
        "equilibrium": {
            "state_names": list(problem.plant.state_names),
            "x_star": eq.x_star,
            "x_des": eq.x_des,
            "offset": eq.offset,
            "residual": eq.residual,
            "poles": eq.poles,
        },
        "lqr": None if problem.lqr is None else {
            "K": problem.lqr.K, "S": problem.lqr.S, "poles": problem.lqr.poles, "u_eq": problem.u_eq,
            "A": problem.lqr.A, "B": problem.lqr.B,
        },
        "estimates": dict(estimates),
    }
    return _jsonable(out)


def _fmt(v: float) -> str:
    return f"{v:,.6g}" if abs(v) < 1e5 else f"{v:,.0f}"


def markdown_table(summary: Mapping) -> str:
    """The estimates as a Markdown table, with x* and the settings that matter."""
    names = summary["equilibrium"]["state_names"]
    offset = summary["equilibrium"]["offset"]
    off = ", ".join(f"{n} {o:+.4g}" for n, o in zip(names, offset) if abs(o) > 1e-9) or "none"
    lines = [
        f"# {summary['problem']['name']}",
        "",
        summary["problem"]["description"],
        "",
        f"- plant: `{summary['settings']['plant']}`",
        f"- equilibrium x* offset from x_des: {off}",
        f"- slice: {' - '.join(summary['settings']['slice']['states'])} through x*; "
        f"RK4 dt = {summary['settings']['simulation']['dt']} s, horizon {summary['settings']['simulation']['horizon']} s",
        f"- status: {summary['status']}",
        "",
        "| estimator | area | bounds / spread | converged | diverged | undecided | simulated | wall time (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, e in summary["estimates"].items():
        if "area_lower" in e:
            spread = f"[{_fmt(e['area_lower'])}, {_fmt(e['area_upper'])}]"
        elif "area_std" in e:
            spread = f"± {_fmt(e['area_std'])} (sd over {len(e['areas_by_seed'])} seeds; " \
                     f"min {_fmt(e['area_min'])}, max {_fmt(e['area_max'])})"
        else:
            spread = ""
        c = e["counts"]
        lines.append(f"| {name} | {_fmt(e['area'])} | {spread} | {c['converged']} | {c['diverged']} | "
                     f"{c['undecided']} | {e['n_simulated']} | {e['wall_time_s']:.1f} |")
    notes = []
    for name, e in summary["estimates"].items():
        if name == "rays":
            notes.append(f"- rays: {e['settings']['n_rays']} rays, tolerance {e['settings']['tolerance']}, "
                         f"max radius {e['settings']['max_radius']}; {100 * e['fraction_reached_max_radius']:.1f} % "
                         f"of rays reached the max radius (the area is then of the ROA inside that disk); "
                         f"{e['rays_with_multiple_crossings']} rays with more than one crossing.")
        if name == "grid":
            clip = e["settings"]["clip_radius"]
            notes.append(f"- grid: finest cell {e['finest_cell']:.4g}, {e['n_boundary_cells']} boundary cells"
                         + (f", clipped to radius {clip}" if clip else "") + ".")
        if name == "sampling":
            notes.append(f"- sampling: area is the mean over seeds of the convex hull of converged points "
                         f"({e['settings']['n_initial']} + {e['settings']['n_boundary']} per seed, box "
                         f"{e['settings']['box']}).")
    return "\n".join(lines + [""] + notes) + "\n"
