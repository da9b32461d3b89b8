"""Running a problem's estimators on each controller variant, handing back each result."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Iterator, Sequence

from casroa.backends import Backend

from casroa.compiled.build import CompileError
from casroa.compiled.emit import UnsupportedExpression
from casroa.errors import ProblemFileError
from casroa.estimators import ESTIMATORS
from casroa.problems.build import Problem, Variant
from casroa.roa.checkpoint import PointCheckpoint
from casroa.roa.progress import ProgressHook
from casroa.engines import make_simulator
from casroa.simulate.target import CertifiedTarget

__all__ = ["run_estimators"]

log = logging.getLogger(__name__)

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
        state_names = problem.plant.state_names
        certificates = [variant.target.certificate(state_names)]  # the converged set is proven too
        for name in sorted(names, key=list(ESTIMATORS).index):
            est = ESTIMATORS[name]
            if not est.simulates:  # a certificate: built from the variant's model, not simulated
                # [estimators.sos|robust] controllers: the variants that program certifies
                wanted = getattr(problem.spec, name).controllers if name in ("sos", "robust") else ()
                if wanted and variant.name not in wanted:
                    continue
                results = est.run(problem, variant, sim) if est.uses_simulator else est.run(problem, variant)
                for result in results if isinstance(results, list) else [results]:  # robust: one per model
                    log.info("%s / %s: %s in %.1f s", variant.name, result.name, result.status, result.wall_time)
                    cert = result.certificate(state_names)
                    if cert is not None:
                        certificates.append(cert)
                    yield variant.name, result
                continue
            settings = getattr(problem.spec, est.settings)
            log.info("%s / %s with %s", variant.name, name, settings)
            label = name if len(problem.variants) == 1 else f"{variant.name}/{name}"
            extra = {"certificates": tuple(certificates)} if est.measures_certificates else {}
            proven = [c for c in certificates[1:] if c.proven]
            if est.measures_certificates and proven:
                # Certified sets as the converged test, in a second pass beside the ground truth.
                extra["stopping"] = make_simulator(variant.closed_loop, CertifiedTarget(base=variant.target,
                                                                                        certificates=tuple(proven)),
                                                   problem.spec.simulation, jobs=jobs, backend=backend)
            if est.checkpoints and checkpoint_dir is not None:
                extra["checkpoint"] = PointCheckpoint(Path(checkpoint_dir) / f"{variant.name}-{name}.npz",
                                                      grid_fingerprint(problem, variant))
                if not resume:
                    extra["checkpoint"].remove()
            result = est.run(sim, variant.slice, settings, progress=None if progress is None else progress(label),
                             **extra)
            if "checkpoint" in extra:
                extra["checkpoint"].remove()
            log.info("%s / %s: area %.6g in %.1f s", variant.name, name, result.area, result.wall_time)
            yield variant.name, result
