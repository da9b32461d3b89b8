"""Running a problem's estimators, one after another, handing back each result."""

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
                   progress: Callable[[str], ProgressHook] | None = None) -> Iterator:
    """Yield each estimator's result as it finishes (so a caller can save it at once)."""
    sim = problem.simulator(jobs=jobs)
    for name in names:
        fn, attr = ESTIMATORS[name]
        log.info("estimating '%s' with %s", name, getattr(problem.spec, attr))
        result = fn(sim, problem.slice, getattr(problem.spec, attr), progress=None if progress is None else progress(name))
        log.info("%s: area %.6g in %.1f s", name, result.area, result.wall_time)
        yield result
