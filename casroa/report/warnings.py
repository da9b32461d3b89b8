"""What the estimates of one closed loop say against each other, as small typed warnings: code asks
the predicate it needs (:func:`rays_and_grid_disagree`), never the text."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Mapping

from casroa.formatting import area

__all__ = ["RunWarning", "UNDECIDED_WARNING", "WarningKind", "consistency_warnings", "rays_and_grid_disagree"]

UNDECIDED_WARNING = 0.1  # the fraction of undecided uniform samples that a summary warns about


class WarningKind(str, enum.Enum):
    RAYS_AND_GRID_DISAGREE = "rays_and_grid_disagree"
    CERTIFICATE_CONTRADICTED = "certificate_contradicted"
    MANY_UNDECIDED = "many_undecided"
    INTEGRATOR_FAILED = "integrator_failed"
    TIME_LIMITED = "time_limited"


@dataclass(frozen=True)
class RunWarning:
    kind: WarningKind
    text: str


def rays_and_grid_disagree(estimates: Mapping[str, Mapping]) -> bool:
    """Rays and grid bound the same area only where the slice ROA is star-shaped from x* (at their
    resolutions): their brackets do not overlap otherwise."""
    r, g = estimates.get("rays"), estimates.get("grid")
    return r is not None and g is not None and (r["area_upper"] < g["area_lower"] or g["area_upper"] < r["area_lower"])


def _time_limited(record, depth: int = 3) -> bool:
    """Whether a time limit (``time_budget_s``) stopped some part of an estimate (its record's
    ``time_limited`` flags, in the estimate or in the parts it reports)."""
    if not isinstance(record, Mapping) or depth < 0:
        return False
    return record.get("time_limited") is True or any(_time_limited(v, depth - 1) for v in record.values())


def consistency_warnings(estimates: Mapping[str, Mapping]) -> list[RunWarning]:
    out = []
    for name, e in estimates.items():
        if _time_limited(e):
            out.append(RunWarning(WarningKind.TIME_LIMITED,
                                  f"{name}: stopped by its time limit (time_budget_s), not by the work it was given: "
                                  "this result depends on how fast and how busy the machine was; without the limit "
                                  "(the default) it repeats on any machine"))
    if rays_and_grid_disagree(estimates):
        r, g = estimates["rays"], estimates["grid"]
        out.append(RunWarning(WarningKind.RAYS_AND_GRID_DISAGREE,
                              f"rays [{area(r['area_lower'])}, {area(r['area_upper'])}] and grid "
                              f"[{area(g['area_lower'])}, {area(g['area_upper'])}] disagree beyond their bounds: the "
                              "slice ROA is not star-shaped from x* (rays measure the part reachable along rays up to "
                              "the first crossing), or it has features finer than the rays' spacing or the grid's "
                              "finest cell"))
    entered = (estimates.get("validated") or {}).get("entered", {})
    for name, c in (estimates.get("volume") or {}).get("certificates", {}).items():
        if c["samples_inside_not_converged"]:
            rests = (f"; the {entered[name]} validated cells that entered it rest on it too"
                     if entered.get(name) else "")
            out.append(RunWarning(WarningKind.CERTIFICATE_CONTRADICTED,
                                  f"{c['samples_inside_not_converged']} volume samples inside the '{name}' certificate "
                                  f"(V <= {c['level']:.6g}) did not converge, e.g. {c['first_contradictions'][0]}: "
                                  + ("the certificate is unsound, or the simulation is wrong there" if c["proven"] else
                                     "it certifies an approximation of the model, not the model") + rests))
    for name in ("sampling", "volume"):  # uniform draws: rays and grid crowd their points at the boundary,
        counts = (estimates.get(name) or {}).get("counts") or {}  # where undecided ones are the rule
        total, undecided = sum(counts.values()), counts.get("undecided", 0)
        if total and undecided > UNDECIDED_WARNING * total:
            out.append(RunWarning(WarningKind.MANY_UNDECIDED,
                                  f"{name}: {undecided} of {total} simulated points ({100 * undecided / total:.0f} %) "
                                  "were still undecided when the horizon ran out and count as not converged: either "
                                  "they never converge (a bounded motion that does not reach x*) or the horizon is "
                                  "too short for them (a run with a longer simulation.horizon tells which)"))
    failed = {n: e["counts"].get("failed", 0) for n, e in estimates.items() if e.get("counts", {}).get("failed")}
    if failed:
        out.append(RunWarning(WarningKind.INTEGRATOR_FAILED,
                              "the integrator failed on " + ", ".join(f"{v} {n} points" for n, v in failed.items())
                              + " (outcome 'failed', not counted as diverged; see the log for SUNDIALS' flags)"))
    return out
