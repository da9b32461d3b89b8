"""A problem run in one call: :func:`run_problem` (what ``casroa run`` does), :func:`run_benchmarks`
(``casroa bench``) and :func:`rewrite_table` (``casroa report``).

A run loads and builds the problem, runs its estimators on every controller variant (each slice
of ``[[slice.also]]`` too), and, given a results folder, writes ``summary.json``, ``table.md`` and
``roa.png`` after each estimator, so an interrupted run keeps what finished: it then raises
:class:`RunInterrupted` (a ``KeyboardInterrupt``) carrying the report of what was saved.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator, Mapping, Sequence

from casroa.backends import Backend, DaskBackend, make_backend, one_blas_thread
from casroa.cache_dirs import network_cache_dir
from casroa.certificates.certificate import Certificate
from casroa.c_library import CompileError
from casroa.compiled.emit import UnsupportedExpression
from casroa.engines import make_simulator
from casroa.errors import ProblemFileError
from casroa.estimators import ESTIMATORS, EstimationContext
from casroa.interrupts import check as check_interrupt
from casroa.jsonable import loads
from casroa.problems import build_problem, load_problem
from casroa.problems.build import Problem, Variant, on_slice
from casroa.problems.loader import check_estimators
from casroa.problems.spec import ProblemSpec
from casroa.progress import ProgressFactory, reporting
from casroa.provers import Provers, translated
from casroa.report.bench import bench_rows, bench_table
from casroa.report.results_folder import ResultsFolder
from casroa.report.slices import (
    certificate_slice_areas,
    slices_from_folder,
    slices_section,
)
from casroa.report.summary import problem_summary, to_json
from casroa.report.table import markdown_table
from casroa.roa.checkpoint import PointCheckpoint
from casroa.simulate.stopping import UnionOfSets

__all__ = ["BenchReport", "RunInterrupted", "RunReport", "estimate", "interrupt_inside", "rewrite_table",
           "run_benchmarks", "run_estimators", "run_problem"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, eq=False)
class RunReport:
    """What a run found: ``status`` (``complete``, or how far an interrupted run got), the summary
    (the content of ``summary.json``), every result per controller variant (simulation estimates
    and :class:`~casroa.certificates.Certificate`), the problem, and the folder written (or None)."""

    status: str
    summary: Mapping
    results: Mapping[str, Sequence]
    problem: Problem
    out: Path | None = None
    slices: tuple["RunReport", ...] = ()  # the [[slice.also]] runs, in the file's order

    @property
    def certificates(self) -> dict[str, list[Certificate]]:
        """Every certificate of each variant, the converged set first."""
        return {v.name: [v.converged_set] + [r for r in self.results.get(v.name, ()) if isinstance(r, Certificate)]
                for v in self.problem.variants if v.failure is None}

    @property
    def table(self) -> str:
        """``table.md`` as written (with every slice's section when the run has more slices)."""
        text = markdown_table(self.summary)
        if self.slices:
            text += "\n" + slices_section(*_slice_tables(self))
        return text

    @property
    def warnings(self) -> list[tuple[str, str]]:
        """``(controller, warning)`` for every warning of the summary."""
        blocks = self.summary.get("controllers") or {self.problem.main.name: self.summary}
        return [(name, w) for name, block in blocks.items() for w in block.get("warnings", [])]


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM during a run: ``report`` holds what finished (and was saved), ``message``
    says where.  The original interrupt is the ``__cause__``."""

    def __init__(self, report: RunReport | None, message: str, *, bench: "BenchReport | None" = None):
        super().__init__(message)
        self.report = report
        self.message = message
        self.bench = bench  # run_benchmarks: the table of the problems that finished


def interrupt_inside(exc: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM that ``exc`` wraps, if any: raised while CasADi's SWIG layer was calling
    back into Python (``DM.__array__``), the interrupt surfaces as a SystemError "returned a result
    with an exception set", with the interrupt as its context."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def grid_fingerprint(problem: Problem, variant: Variant) -> str:
    """A hash of everything that decides a grid point's outcome, to tag its checkpoint: the closed
    loop as CasADi serializes it (every constant to the bit, unlike its printed form), the
    converged set, the slice and the settings."""
    c = variant.converged_set
    text = json.dumps({
        "grid": asdict(problem.spec.estimator_settings["grid"]), "simulation": asdict(problem.spec.simulation),
        "slice": [list(variant.slice.indices), variant.slice.centre.tolist()],
        "target": c.export(),
        "closed_loop": hashlib.sha256(variant.closed_loop.function().serialize().encode()).hexdigest(),
    }, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _simulator(problem: Problem, variant: Variant, *, jobs: int, backend: Backend | None):
    try:
        return variant.simulator(problem.spec.simulation, jobs=jobs, backend=backend)
    except (UnsupportedExpression, CompileError) as exc:  # engine = "compiled" and no way to compile
        raise ProblemFileError(problem.spec.path, "simulation.engine", "'auto' or 'casadi' (the closed loop "
                               f"'{variant.name}' cannot be compiled)", problem.spec.simulation.engine,
                               detail=str(exc)) from None


def _context(problem: Problem, variant: Variant, name: str, sim, certificates, *, jobs: int,
             backend: Backend | None, progress, checkpoint=None, found: Mapping | None = None) -> EstimationContext:
    def stopping_simulator(parts):
        return make_simulator(variant.closed_loop, UnionOfSets(parts=tuple(parts)), problem.spec.simulation,
                              jobs=jobs, backend=backend)

    return EstimationContext(problem=problem, variant=variant, settings=problem.spec.estimator_settings[name],
                             simulator=sim, progress=progress, certificates=tuple(certificates),
                             stopping_simulator=stopping_simulator, checkpoint=checkpoint,
                             **translated(problem, variant, found))


def estimate(problem: Problem, name: str, variant: Variant | None = None, *, certificates: Sequence = (),
             jobs: int = 1, backend: Backend | None = None, progress=None) -> list:
    """The results of one estimator (the problem's settings for it) on one controller variant
    (default: the main one), as a list (the robust estimator gives one per model).
    ``certificates``: certified sets found before it, measured by the volume estimator (the
    variant's converged set is always the first)."""
    variant = variant or problem.main
    sim = _simulator(problem, variant, jobs=jobs, backend=backend)
    ctx = _context(problem, variant, name, sim, [variant.converged_set, *certificates], jobs=jobs, backend=backend,
                   progress=progress)
    with one_blas_thread():  # the digits of run_problem's, whoever calls
        results = ESTIMATORS[name].run(ctx)
    return results if isinstance(results, list) else [results]


def run_estimators(problem: Problem, names: Sequence[str], *, jobs: int = 1, backend: Backend | None = None,
                   progress: ProgressFactory | None = None, checkpoint_dir: Path | None = None,
                   resume: bool = False, early: "Provers | None" = None) -> Iterator[tuple[str, object]]:
    """Yield ``(variant name, result)`` as each estimator finishes, variant by variant, in the
    registry's order (so a caller can save each one at once).

    With ``jobs`` > 1 (and a backend in this machine) the provers' parts run in forked worker
    processes from the start, beside the simulations, and on a Dask backend on its cluster
    (whatever ``jobs``); the results come in the same order, so the files are the same as a run
    with one job.  Every estimator runs on one BLAS thread (:func:`one_blas_thread`).  With ``checkpoint_dir`` a resumable estimator saves
    its finished work there (removed when it completes); ``resume`` continues from it instead of
    starting afresh.  ``early``: provers started while the problem was built (the first variant's,
    during the training), whose parts are not forked again; closed with the rest.
    """
    variants = []
    for variant in problem.variants:
        if variant.failure is not None:
            log.warning("skipping '%s': %s", variant.name, variant.failure)
        else:
            variants.append(variant)
    order = [n for n in ESTIMATORS if n in names]
    dask = backend if isinstance(backend, DaskBackend) else None
    provers = Provers(problem, variants, order, dask.workers if dask is not None else Provers.workers(jobs, False),
                      early=early, dask=dask)
    sims, certificates, later = {}, {}, {}
    found: dict[str, dict[str, Certificate]] = {}  # variant -> certificate name -> it, for its translates
    kw = dict(jobs=jobs, backend=backend, progress=progress, checkpoint_dir=checkpoint_dir, resume=resume,
              found=found)
    try:
        # First every variant's estimators up to its first one proven in a worker (the simulations),
        # while the workers prove; then the rest, variant by variant, in the registry's order.
        for variant in variants:
            sims[variant.name] = sim = _simulator(problem, variant, jobs=jobs, backend=backend)
            log.info("%s: simulating with %s", variant.name, sim.describe())
            certificates[variant.name] = [variant.converged_set]  # the converged set is a certificate too
            names_here = list(order)
            while names_here and not provers.forked(variant, names_here[0]):
                yield from _one_estimator(problem, variant, names_here.pop(0), sim, certificates[variant.name],
                                          provers, **kw)
            later[variant.name] = names_here
        for variant in variants:
            for name in later[variant.name]:
                yield from _one_estimator(problem, variant, name, sims[variant.name], certificates[variant.name],
                                          provers, **kw)
    finally:
        provers.close()


def _one_estimator(problem, variant, name, sim, certificates, provers: Provers, *, jobs, backend, progress,
                   checkpoint_dir, resume, found) -> Iterator[tuple[str, object]]:
    est = ESTIMATORS[name]
    label = name if len(problem.variants) == 1 else f"{variant.name}/{name}"
    checkpoint = None
    if est.checkpoints and checkpoint_dir is not None:
        checkpoint = PointCheckpoint(Path(checkpoint_dir) / f"{variant.name}-{name}.npz",
                                     grid_fingerprint(problem, variant))
        if not resume:
            checkpoint.remove()
    log.info("%s / %s with %s", variant.name, name, problem.spec.estimator_settings[name])
    hook = None if progress is None else progress(label)
    if hook is not None and est.proves:  # a prover's steps are counted, not its trajectories
        hook.plan(None, label, unit="steps")
    check_interrupt()  # a signal recorded during the last estimator lands here at the latest
    with one_blas_thread():  # as in the workers, for a part proven again here too
        if provers.forked(variant, name):
            results = provers.results(variant, name, hook, found)
        else:
            ctx = _context(problem, variant, name, sim, certificates, jobs=jobs, backend=backend,
                           checkpoint=checkpoint, progress=None if est.proves else hook, found=found)
            with reporting(hook if est.proves else None):
                results = est.run(ctx)
    check_interrupt()
    if checkpoint is not None:
        checkpoint.remove()
    for result in results if isinstance(results, list) else [results]:  # robust: one per model
        if isinstance(result, Certificate):
            log.info("%s / %s: %s in %.1f s", variant.name, result.name, result.status.value, result.wall_time)
            found.setdefault(variant.name, {})[result.name] = result
            if result.of_plant and result.certified:  # measured by the volume estimator
                certificates.append(result)
        else:
            log.info("%s / %s: area %.6g in %.1f s", variant.name, name, result.area, result.wall_time)
            proven_cells = getattr(result, "certificate", None)  # validated cells spanning the state
            if proven_cells is not None and proven_cells.certified:
                certificates.append(proven_cells)
        yield variant.name, result


def _summary_of(result, variant: Variant) -> dict:
    return result.summary(variant.slice) if isinstance(result, Certificate) else result.summary()


@dataclass(kw_only=True)
class _SliceRun:
    """One slice's estimates as they finish, and their files."""

    problem: Problem
    folder: ResultsFolder | None
    started: float
    jobs: int
    backend: Backend
    results: dict = field(init=False)  # variant -> results, as they finish
    estimates: dict = field(init=False)  # variant -> estimator -> its summary
    last_plot: float = 0.0  # when the figure was last drawn, and how long that took
    plot_time: float = 0.0

    def __post_init__(self):
        self.results = {v.name: [] for v in self.problem.variants}
        self.estimates = {v.name: {} for v in self.problem.variants}

    def summary(self, status: str) -> dict:
        return problem_summary(self.problem, estimates=self.estimates, jobs=self.jobs, status=status,
                               backend=self.backend.describe(), run_wall_time_s=time.perf_counter() - self.started)

    def save(self, status: str) -> dict:
        summary = self.summary(status)
        if self.folder is not None:
            self.folder.write_summary(summary)
            self.folder.write_table(markdown_table(summary))
        return summary

    def plot(self, trajectories: bool) -> None:
        # The figure follows the estimates as they finish, but costs at most a tenth of the run: it
        # is redrawn once ten times its last drawing's time (at least 5 s) has passed since then
        # (the run's process draws while the provers' workers need both cores); trajectories,
        # simulated again for it, only on the final one.
        from casroa.plots.roa import plot_comparison, plot_roa
        from casroa.roa.figure_trajectories import figure_trajectories

        now = time.perf_counter()
        if self.folder is None or (not trajectories and now - self.last_plot < max(5.0, 10 * self.plot_time)):
            return
        problem, spec = self.problem, self.problem.spec
        shown = {v.name: figure_trajectories(v, self.results[v.name], spec.simulation, spec.plot_trajectories)
                 for v in problem.variants if v.failure is None} if trajectories else {}
        if len(problem.variants) == 1:
            plot_roa(problem.main, self.results[problem.main.name], self.folder.figure,
                     trajectories=shown.get(problem.main.name, ()), title_prefix=spec.name)
        else:
            plot_comparison(problem, self.results, self.folder.figure, trajectories=shown)
        self.last_plot = time.perf_counter()
        self.plot_time = self.last_plot - now


def _run_slice(problem: Problem, names, folder: ResultsFolder | None, *, started: float, jobs: int,
               backend: Backend, progress: ProgressFactory | None, resume: bool, early=None) -> RunReport:
    """One slice's estimates, saved as each finishes; :class:`RunInterrupted` (what finished saved)
    on an interrupt."""
    run = _SliceRun(problem=problem, folder=folder, started=started, jobs=jobs, backend=backend)
    if folder is not None:
        folder.path.mkdir(parents=True, exist_ok=True)
    total = len(names) * len(problem.variants)  # a robust certificate per model counts as one more when it comes
    done = 0
    run.save(f"running: 0 of {total} estimates done")
    # Closed on the way out whatever happens, so the provers' workers end with the run, not when
    # the generator is collected (a traceback keeps it alive).
    estimates = contextlib.closing(run_estimators(problem, names, jobs=jobs, backend=backend, progress=progress,
                                                  checkpoint_dir=None if folder is None else folder.checkpoints,
                                                  resume=resume, early=early))
    try:
        with estimates as results:
            for variant_name, result in results:
                variant = next(v for v in problem.variants if v.name == variant_name)
                run.results[variant_name].append(result)
                run.estimates[variant_name][result.name] = _summary_of(result, variant)
                done += 1
                total = max(total, done)
                run.save(f"running: {done} of {total} estimates done")
                run.plot(trajectories=False)
        run.plot(trajectories=True)
        status = "complete"
        summary = run.save(status)
    except OSError as exc:  # a full disk, a folder made read-only: keep what is saved, say why if it can
        status = f"failed: {done} of {total} estimates done, then {type(exc).__name__}: {exc.strerror or exc}"
        try:
            run.save(status)
        except OSError:
            log.error("could not record the failure in the summary either: it still reads 'running'")
        raise
    except (KeyboardInterrupt, SystemError) as caught:
        exc = interrupt_inside(caught)
        if exc is None:
            raise
        status = f"interrupted: {done} of {total} estimates done"
        report = RunReport(status=status, summary=run.save(status), results=run.results, problem=problem,
                           out=None if folder is None else folder.path)
        where = f"; the {done} finished estimate(s) are saved in {folder.path}" if folder is not None else ""
        raise RunInterrupted(report, f"interrupted{where}") from exc
    return RunReport(status=status, summary=summary, results=run.results, problem=problem,
                     out=None if folder is None else folder.path)


def _slice_tables(report: RunReport) -> tuple[list, list]:
    """Every slice's summary and each certificate's cut by it, for the every-slice section."""
    reports = [report, *report.slices]
    areas = [{v.name: certificate_slice_areas([r for r in report.results.get(v.name, ()) if isinstance(r, Certificate)],
                                              v.slice)
              for v in r.problem.variants if v.failure is None} for r in reports]
    return [r.summary for r in reports], areas


def _run_more_slices(first: RunReport, names, folder: ResultsFolder | None, *, started: float, jobs: int,
                     backend: Backend, progress: ProgressFactory | None, resume: bool) -> RunReport:
    """The simulation estimators again on each ``[[slice.also]]`` (into ``slices/<a>-<b>/``), the
    certificates' cuts by every slice, and the first slice's summary and table extended with both."""
    problem = first.problem
    spec = problem.spec
    simulated = [n for n in names if ESTIMATORS[n].per_slice]
    folders = ["."] + [f"slices/{e.label}" for e in spec.more_slices]
    reports, interrupted = [], None
    for i, extra in enumerate(spec.more_slices):
        sub = on_slice(problem, i)
        try:
            reports.append(_run_slice(sub, simulated, None if folder is None else folder.sub(folders[i + 1]),
                                      started=started, jobs=jobs, backend=backend, progress=progress, resume=resume))
        except RunInterrupted as exc:
            reports.append(exc.report)
            done = ", ".join(f"'{f}'" for f in folders[:i + 1])
            interrupted = (exc, f"{exc.message}; the {i + 1} slice(s) before it are complete"
                                + (f" in {folder.path} ({done})" if folder is not None else ""))
            break
    # The first slice's results carry the certificates; each slice cuts them by its own plane.
    combined = RunReport(status=first.status, summary=first.summary, results=first.results, problem=problem,
                         out=first.out, slices=tuple(reports))
    summaries, areas = _slice_tables(combined)
    status = first.status if interrupted is None else f"interrupted on slice {len(reports) + 1} of {len(folders)}"
    summary = {**first.summary, "status": status, "slices": [
        {"states": s["settings"]["slice"]["states"], "folder": f, "status": s["status"], "certificate_areas": a}
        for s, a, f in zip(summaries, areas, folders)]}
    summary["machine"] = {**summary["machine"], "run_wall_time_s": time.perf_counter() - started}
    report = dataclasses.replace(combined, status=status, summary=summary)
    if folder is not None:
        folder.write_summary(summary)
        folder.write_table(report.table)
    if interrupted is not None:
        exc, message = interrupted
        raise RunInterrupted(report, message) from exc.__cause__
    return report


def _names(spec: ProblemSpec, estimators) -> tuple[str, ...]:
    if estimators is None:
        return spec.estimators
    names = tuple(estimators)
    bad = [n for n in names if n not in ESTIMATORS]
    if bad or not names:
        raise ProblemFileError(spec.path, "--estimators", f"a comma-separated list drawn from {list(ESTIMATORS)}",
                               ",".join(names))
    check_estimators(spec, names)
    return names


def run_problem(problem: str | os.PathLike | ProblemSpec, out: str | os.PathLike | None = None, *,
                estimators: Sequence[str] | None = None, jobs: int = 1, backend: str | Backend | None = None,
                scheduler: str | None = None, engine: str | None = None, seed: int | None = None,
                resume: bool = False, retrain: bool = False, cache_dir: str | os.PathLike | None = None,
                progress: ProgressFactory | None = None) -> RunReport:
    """Run a problem file (a path, or a :class:`ProblemSpec` from :func:`casroa.load_problem`).

    Parameters
    ----------
    out : path, optional
        The results folder (``summary.json``, ``table.md``, ``roa.png``; for a learned model
        ``network.npz``, ``network.json``, ``loss.png``; ``slices/`` for more slices), written
        after every estimator; None writes nothing.
    estimators : list of str, optional
        The estimators to run (default: the file's ``[estimators] run``).
    jobs : int
        Workers for the batch simulations (threads, or Dask processes).
    backend : {"inprocess", "pool", "dask"} or Backend, optional
        Where batches run (default: ``pool`` with ``jobs > 1``, ``dask`` with a scheduler, else
        in-process).  A Backend instance is used as given (and not closed).
    scheduler : str, optional
        A running Dask scheduler's address (default with ``dask``: a LocalCluster of ``jobs``).
    engine : {"auto", "compiled", "casadi"}, optional
        Overrides ``[simulation] engine``.
    seed : int, optional
        Overrides ``problem.seed`` for the estimators' random draws (a path only).
    resume : bool
        Continue an interrupted grid estimate from its checkpoint in ``out/checkpoints``.
    retrain, cache_dir
        Retrain the learned model even if cached; where trained networks are cached
        (default ``$CASROA_NETWORK_CACHE`` or ``~/.cache/casroa/networks``).
    progress : callable, optional
        ``progress(label) -> hook`` with ``plan(total, label, unit)`` and ``advance(n, note)`` for each
        long piece of work; None: silent.

    Raises :class:`~casroa.errors.ProblemFileError` for a bad file or argument (before any work),
    and :class:`RunInterrupted` on Ctrl-C or SIGTERM (what finished is saved in ``out``).
    """
    started = time.perf_counter()  # the run's wall time, problem building and training included
    spec = problem if isinstance(problem, ProblemSpec) else load_problem(problem, seed=seed)
    names = _names(spec, estimators)
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ProblemFileError(spec.path, "--jobs", "an integer >= 1", jobs)
    if engine:
        spec = dataclasses.replace(spec, simulation=dataclasses.replace(spec.simulation, engine=engine))
    kind = None if isinstance(backend, Backend) else backend or ("dask" if scheduler else "pool" if jobs > 1
                                                                   else "inprocess")
    if scheduler and kind != "dask":
        raise ProblemFileError(spec.path, "--scheduler", "to be used with --backend dask", scheduler)
    folder = None if out is None else ResultsFolder(out)
    if folder is not None:
        folder.check_writable(spec.path)
        folder.check_owner(spec.path, spec.name)
    # The lock changes no result: a run refused while building leaves them as they were.
    with contextlib.nullcontext() if folder is None else folder.lock(), one_blas_thread():
        return _build_and_run(spec, names, folder, started=started, jobs=jobs, backend=backend, kind=kind,
                              scheduler=scheduler, resume=resume, retrain=retrain, cache_dir=cache_dir,
                              progress=progress)


def _build_and_run(spec, names, folder, *, started, jobs, backend, kind, scheduler, resume, retrain, cache_dir,
                   progress) -> RunReport:
    early = []
    workers = Provers.workers(jobs, isinstance(backend, DaskBackend) or kind == "dask")

    def prove_early(first: Problem) -> None:
        # The first variant's proofs start in a worker while this process trains the network on
        # one core (the proofs are the same wherever they run: results come in the same order).
        # The pool forked after the build then inherits this pool's idle helper threads (as it
        # does the simulation pool's): its workers touch neither, and the locks that a fork must
        # not copy held (the import lock, logging's, malloc's) are reset across fork.
        # Only the longest kind (the first a pool proves): more would run on beside the full pool.
        kinds = [n for n in ESTIMATORS if n in names and ESTIMATORS[n].parts is not None][-1:]
        early.append(Provers(first, first.variants, kinds, workers - 1))

    try:
        problem = build_problem(spec, cache_dir=Path(cache_dir) if cache_dir else network_cache_dir(),
                                retrain=retrain, jobs=jobs, progress=progress,
                                before_training=prove_early if workers > 1 else None)
    except KeyboardInterrupt as exc:
        for provers in early:
            provers.close()
        raise RunInterrupted(None, "interrupted while building the problem; no results written") from exc
    except BaseException:
        for provers in early:
            provers.close()
        raise
    try:
        return _run_built(problem, names, folder, started=started, jobs=jobs, backend=backend, kind=kind,
                          scheduler=scheduler, resume=resume, progress=progress, early=early[0] if early else None)
    finally:
        for provers in early:
            provers.close()


def _run_built(problem, names, folder, *, started, jobs, backend, kind, scheduler, resume, progress,
               early) -> RunReport:
    if folder is not None:  # everything a run can refuse has been checked: now it replaces what is there
        folder.mark_superseded(problem.spec.name)
    for v in problem.variants:
        if v.equilibrium is not None:  # a design that failed has none
            log.info("%s: x* = %s (offset %s)", v.name, v.equilibrium.x_star, v.equilibrium.offset)
    if problem.learning is not None and folder is not None:
        folder.write_network(problem.learning)
    if isinstance(backend, Backend):
        return _run_all(problem, names, folder, started=started, jobs=jobs, backend=backend, progress=progress,
                        resume=resume, early=early)
    with make_backend(kind, jobs=jobs, scheduler=scheduler) as made:
        return _run_all(problem, names, folder, started=started, jobs=jobs, backend=made, progress=progress,
                        resume=resume, early=early)


def _run_all(problem, names, folder, *, early, **kw) -> RunReport:
    report = _run_slice(problem, names, folder, early=early, **kw)
    if problem.spec.more_slices:
        report = _run_more_slices(report, names, folder, **kw)
    return report


@dataclass(frozen=True, kw_only=True)
class BenchReport:
    """``casroa bench``'s outcome: the table's rows, its text, and the status."""

    rows: list
    text: str
    status: str
    total_wall_time_s: float


def run_benchmarks(folder: str | os.PathLike, out: str | os.PathLike, *, jobs: int = 2,
                   cache_dir: str | os.PathLike | None = None, progress: ProgressFactory | None = None,
                   on_problem=None) -> BenchReport:
    """Run every problem file of ``folder`` into ``out/<problem name>/`` and write the benchmark table
    beside the peers' numbers (``out/table.md``, ``out/table.json``).  Every file is checked before
    any is run.  ``on_problem(k, n, name, seconds)`` is told of each problem that finished; an
    interrupt writes the table of those and raises :class:`RunInterrupted`."""
    folder, out = Path(folder), Path(out)
    files = sorted(folder.glob("*.toml")) if folder.is_dir() else []
    if not files:
        raise ProblemFileError(folder, "", "a folder of problem files (*.toml)",
                               detail="no such folder" if not folder.is_dir() else "it holds no .toml file")
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ProblemFileError(folder, "--jobs", "an integer >= 1", jobs)
    specs = [load_problem(f) for f in files]
    seen = {}
    for spec in specs:  # each problem has its own folder under out: two of one name would share it
        if spec.name in seen:
            raise ProblemFileError(spec.path, "problem.name", f"a name no other file of {folder} has",
                                   spec.name, detail=f"{seen[spec.name].name} has it too")
        seen[spec.name] = spec.path
    for spec in specs:
        ResultsFolder(out / spec.name).check_writable(spec.path)
    t0 = time.perf_counter()
    entries, status, stopped = [], "complete", None
    for k, spec in enumerate(specs, 1):
        t1 = time.perf_counter()
        try:
            check_interrupt()
            named = None if progress is None else (  # the bar names the problem running, and where it is
                lambda label, k=k, name=spec.name: progress(f"[{k}/{len(specs)}] {name}: {label}"))
            report = run_problem(spec, out / spec.name, jobs=jobs, cache_dir=cache_dir, progress=named)
        except KeyboardInterrupt as exc:  # during a problem, or between two problems' estimates
            status = f"interrupted during {spec.name}: {len(entries)} of {len(specs)} problems"
            stopped = (exc, f"interrupted during {spec.name}; the table has the {len(entries)} problems that finished")
            break
        entries.append((spec.benchmark, loads(to_json(report.summary))))  # as the summary.json file reads
        if on_problem is not None:
            on_problem(k, len(specs), spec.name, time.perf_counter() - t1)
    rows = bench_rows(entries)
    total = time.perf_counter() - t0
    shown = os.path.relpath(folder)  # no path of this machine in the table
    shown = shown if not shown.startswith("..") else folder.name
    machine = f"Python {platform.python_version()}, {os.cpu_count()} cores, --jobs {jobs}"
    text = bench_table(rows, total_s=total, machine=machine, folder=shown, status=status)
    from casroa.atomic import write_text_atomic

    write_text_atomic(out / "table.json", to_json({"rows": rows, "total_wall_time_s": total, "machine": machine,
                                                    "folder": shown, "status": status}))
    write_text_atomic(out / "table.md", text)
    result = BenchReport(rows=rows, text=text, status=status, total_wall_time_s=total)
    if stopped is not None:
        exc, message = stopped
        cause = exc.__cause__ if isinstance(exc, RunInterrupted) else exc
        raise RunInterrupted(None, message, bench=result) from cause
    return result


def _rewrite_bench_table(folder: Path) -> str:
    """``casroa bench``'s ``table.md`` again from its ``table.json`` (no problem is run)."""
    from casroa.atomic import write_text_atomic

    try:
        d = loads((folder / "table.json").read_text())
        text = bench_table(d["rows"], total_s=d["total_wall_time_s"], machine=d["machine"], folder=d["folder"],
                           status=d["status"])
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ProblemFileError(folder / "table.json", "", "a table.json written by casroa bench",
                               detail=f"{type(exc).__name__}: {exc}") from None
    write_text_atomic(folder / "table.md", text)
    return text


def rewrite_table(folder: str | os.PathLike) -> str:
    """Rewrite ``folder/table.md`` from its ``summary.json`` (no simulation), and the summaries (its
    own and its slices') as strict JSON, the same content; returns the table's text.  A folder of
    ``casroa bench`` (a ``table.json``, no summary) gets its benchmark table rewritten."""
    folder = Path(folder)
    if not (folder / "summary.json").exists() and (folder / "table.json").exists():
        return _rewrite_bench_table(folder)
    try:
        summary = loads((folder / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise ProblemFileError(folder / "summary.json", "", "a summary.json written by casroa run",
                               detail=str(exc)) from None
    try:
        if not isinstance(summary, dict):
            raise TypeError(f"its top level is a {type(summary).__name__}, not an object")
        text = markdown_table(summary)
    except (KeyError, TypeError, AttributeError, IndexError, ValueError) as exc:
        raise ProblemFileError(folder / "summary.json", "", "a summary.json written by casroa run",
                               detail=f"{type(exc).__name__}: {exc}") from None
    results = ResultsFolder(folder)
    if summary.get("slices"):
        try:
            subs, areas = slices_from_folder(summary, folder)
        except (OSError, ValueError, KeyError) as exc:
            raise ProblemFileError(folder / "summary.json", "slices", "the slices' summaries beside it",
                                   detail=str(exc)) from None
        text += "\n" + slices_section(subs, areas)
        for entry, sub in zip(summary["slices"][1:], subs[1:]):
            results.sub(entry["folder"]).write_summary(sub)
    results.write_summary(summary)
    results.write_table(text)
    return text
