"""Running a problem's estimators on each controller variant, handing back each result."""

from __future__ import annotations

import logging
from typing import Callable, Iterator, Sequence

from casroa.problems.build import Problem
from casroa.roa.grid import estimate_grid
from casroa.roa.progress import ProgressHook
from casroa.roa.rays import estimate_rays
from casroa.roa.sampling import estimate_sampling

__all__ = ["ESTIMATORS", "run_estimators"]

log = logging.getLogger(__name__)

# name -> (estimator function, the ProblemSpec attribute holding its settings)
ESTIMATORS: dict[str, tuple[Callable, str]] = {
    "rays": (estimate_rays, "rays"),
    "sampling": (estimate_sampling, "sampling"),
    "grid": (estimate_grid, "grid"),
}


def run_estimators(problem: Problem, names: Sequence[str], *, jobs: int = 1,
                   progress: Callable[[str], ProgressHook] | None = None) -> Iterator[tuple[str, object]]:
    """Yield ``(variant name, result)`` as each estimator finishes, variant by variant,
    all with the same settings (so a caller can save each one at once)."""
    for variant in problem.variants:
        if variant.failure is not None:
            log.warning("skipping '%s': %s", variant.name, variant.failure)
            continue
        sim = variant.simulator(problem.spec.simulation, jobs=jobs)
        for name in names:
            fn, attr = ESTIMATORS[name]
            settings = getattr(problem.spec, attr)
            log.info("%s / %s with %s", variant.name, name, settings)
            label = name if len(problem.variants) == 1 else f"{variant.name}/{name}"
            result = fn(sim, variant.slice, settings, progress=None if progress is None else progress(label))
            log.info("%s / %s: area %.6g in %.1f s", variant.name, name, result.area, result.wall_time)
            yield variant.name, result
