"""``table.md`` of a problem run: one row per estimate, each estimator's own cell and notes (from
the registry), then the comparison of controllers and the paper's table where the run has them."""

from __future__ import annotations

import math
from typing import Mapping

from casroa.estimators import estimator_of
from casroa.formatting import area
from casroa.report.comparison import comparison_table
from casroa.report.notes import Notes, brief_of_certificate, brief_of_text
from casroa.report.paper import paper_table
from casroa.report.scale import area_heading, table_scale

__all__ = ["markdown_table"]

BRIEF = 60  # characters a cell may hold before its text becomes a note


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
        f"{summary['settings']['simulation'].get('method', 'rk4').upper()} dt = {summary['settings']['simulation']['dt']} s, horizon {summary['settings']['simulation']['horizon']} s",
        f"- status: {summary['status']}",
        _converged_set_line(summary["settings"]["converged_set"]),
        "",
        f"| estimator | area{area_heading(summary)} | bounds, spread or level | converged | diverged | undecided | failed | simulated | "
        "wall time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    sc = table_scale(summary["estimates"].values())
    cited = Notes()
    for name, e in summary["estimates"].items():
        est = estimator_of(name, e)
        spread = est.cell(e, sc)
        if est.proves or len(spread) > BRIEF:  # the paragraph goes below the table
            short = brief_of_certificate(e) if est.proves else brief_of_text(spread, BRIEF)
            spread = short + cited.cite(f"{name}: {spread}")
        c = e["counts"]
        sims = (" - | - | - | - | - |" if not e["n_simulated"] else  # a certificate simulates nothing
                f" {c['converged']} | {c['diverged']} | {c['undecided']} | {c.get('failed', 0)} | {e['n_simulated']} |")
        cell = "-" if not math.isfinite(e["area"]) else area(e["area"], None if not e["n_simulated"] else sc)
        lines.append(f"| {name} | {cell} | {spread} |{sims} "
                     f"{e['wall_time_s']:.1f} |")
    notes = cited.lines()
    notes += [""] if notes else []
    notes += [f"- **Warning**: {w}." for w in summary.get("warnings", [])]
    for name, e in summary["estimates"].items():
        notes += estimator_of(name, e).notes(e, summary)
    steps = {n: e["steps_per_trajectory"] for n, e in summary["estimates"].items() if "steps_per_trajectory" in e}
    if steps:
        sim = summary["settings"]["simulation"]
        notes.append(f"- integrator steps per trajectory ({sim['method']}, {sim.get('engine', 'casadi')} engine): "
                     + "; ".join(f"{n} mean {v['mean']:.0f}, max {v['max']}" for n, v in steps.items()) + ".")
    text = "\n".join(lines + [""] + notes) + "\n"
    if "controllers" in summary:
        text += "\n" + comparison_table(summary)
    if summary["problem"].get("paper_table"):
        text += "\n" + paper_table(summary)
    return text


def _converged_set_line(c: Mapping) -> str:
    return (f"- converged set: (x-x*)^T P (x-x*) <= {c['level']:.6g}, P from {c['P_source']}; level proven by "
            f"{c['proof_method']} in {c['proof_time_s']:.1f} s ({c['how']})")
