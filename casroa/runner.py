"""Running a problem's estimators on each controller variant, handing back each result."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Iterator, Sequence

from casroa.backends import Backend

from casroa.control import close_loop, find_equilibrium
from casroa.compiled.build import CompileError
from casroa.compiled.emit import UnsupportedExpression
from casroa.errors import CasroaError, NonPolynomialError, ProblemFileError
from casroa.problems.build import Problem, Variant
from casroa.roa.checkpoint import PointCheckpoint
from casroa.roa.grid import estimate_grid
from casroa.roa.progress import ProgressHook
from casroa.roa.rays import estimate_rays
from casroa.roa.sampling import estimate_sampling
from casroa.sos.certify import SosResult, certify_roa

__all__ = ["ESTIMATORS", "estimate_sos", "run_estimators"]

log = logging.getLogger(__name__)

# name -> (estimator function, the ProblemSpec attribute holding its settings)
ESTIMATORS: dict[str, tuple[Callable, str]] = {
    "rays": (estimate_rays, "rays"),
    "sampling": (estimate_sampling, "sampling"),
    "grid": (estimate_grid, "grid"),
}


def estimate_sos(problem: Problem, variant: Variant) -> SosResult:
    """The SOS certificate for one variant (``V`` from its LQR's S), as an estimator result.

    A model that is not polynomial is a result (status ``not_polynomial``), not an error.
    """
    spec = problem.spec.sos
    loop = variant.closed_loop
    x_star = variant.equilibrium.x_star
    if spec.model == "nominal":
        loop = close_loop(problem.model, variant.closed_loop.controller)
        x_star = find_equilibrium(loop, variant.equilibrium.x_des).x_star
    # V = x^T S x with the LQR's S; without an LQR, the P of the linearisation's Lyapunov equation.
    S = variant.lqr.S if variant.lqr is not None else variant.target.P
    try:
        return certify_roa(loop, x_star, S, spec.settings, slice_indices=variant.slice.indices)
    except CasroaError as exc:
        log.warning("%s / sos: %s", variant.name, exc)
        return SosResult(levels=(), rho=0.0, verified=False, rho_upper=float("nan"), upper_point=None, S=S,
                         centre=x_star, slice_indices=variant.slice.indices, area=float("nan"),
                         approximation="", polynomial_error=float("nan"), equilibrium_residual=float("nan"),
                         symmetry=[], wall_time=0.0, settings=spec.settings,
                         status="not_polynomial" if isinstance(exc, NonPolynomialError) else "failed",
                         message=str(exc))


def grid_fingerprint(problem: Problem, variant: Variant) -> str:
    """A hash of everything that decides a grid point's outcome, to tag its checkpoint: the closed
    loop as CasADi serializes it (every constant to the bit, unlike its printed form), the
    converged set, the slice and the settings."""
    t = variant.target
    text = json.dumps({
        "grid": asdict(problem.spec.grid), "simulation": asdict(problem.spec.simulation),
        "slice": [list(variant.slice.indices), variant.slice.centre.tolist()],
        "target": {"centre": t.centre.tolist(), "P": t.P.tolist(), "level": t.level},
        "closed_loop": hashlib.sha256(variant.closed_loop.function().serialize().encode()).hexdigest(),
    }, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def run_estimators(problem: Problem, names: Sequence[str], *, jobs: int = 1, backend: Backend | None = None,
                   progress: Callable[[str], ProgressHook] | None = None, checkpoint_dir: Path | None = None,
                   resume: bool = False) -> Iterator[tuple[str, object]]:
    """Yield ``(variant name, result)`` as each estimator finishes, variant by variant,
    all with the same settings (so a caller can save each one at once).

    With ``checkpoint_dir`` the grid estimator saves its finished tiles there (removed
    when it completes); ``resume`` continues from them instead of starting afresh.
    """
    for variant in problem.variants:
        if variant.failure is not None:
            log.warning("skipping '%s': %s", variant.name, variant.failure)
            continue
        try:
            sim = variant.simulator(problem.spec.simulation, jobs=jobs, backend=backend)
        except (UnsupportedExpression, CompileError) as exc:  # engine = "compiled" and no way to compile
            raise ProblemFileError(problem.spec.path, "simulation.engine", "'auto' or 'casadi' (the closed loop "
                                   f"'{variant.name}' cannot be compiled)", problem.spec.simulation.engine,
                                   detail=str(exc)) from None
        log.info("%s: simulating with %s", variant.name, sim.describe())
        for name in names:
            if name == "sos":
                wanted = problem.spec.sos.controllers
                if wanted and variant.name not in wanted:
                    continue
                result = estimate_sos(problem, variant)
                log.info("%s / sos: rho %.6g (%s) in %.1f s", variant.name, result.rho, result.status,
                         result.wall_time)
                yield variant.name, result
                continue
            fn, attr = ESTIMATORS[name]
            settings = getattr(problem.spec, attr)
            log.info("%s / %s with %s", variant.name, name, settings)
            label = name if len(problem.variants) == 1 else f"{variant.name}/{name}"
            extra = {}
            if name == "grid" and checkpoint_dir is not None:
                extra["checkpoint"] = PointCheckpoint(Path(checkpoint_dir) / f"{variant.name}-grid.npz",
                                                      grid_fingerprint(problem, variant))
                if not resume:
                    extra["checkpoint"].remove()
            result = fn(sim, variant.slice, settings, progress=None if progress is None else progress(label),
                        **extra)
            if "checkpoint" in extra:
                extra["checkpoint"].remove()
            log.info("%s / %s: area %.6g in %.1f s", variant.name, name, result.area, result.wall_time)
            yield variant.name, result
