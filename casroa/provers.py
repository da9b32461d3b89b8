"""The provers' parts in worker processes (forked, or a Dask cluster's), and the proofs a translate takes, moved.

The provers (``sos``, ``interval``, ``robust`` one model at a time: :attr:`Estimator.parts`) are
pure Python and exact arithmetic, which threads cannot spread over cores; :class:`Provers` runs
their parts in processes forked from the built problem (nothing of a task is pickled; only the
certificates come back), or on the run's Dask cluster (:class:`DaskParts`: each worker builds the
problem itself once, from the problem file's spec and the trained network's files, and checks it
is the run's), longest first, and hands them back in the registry's order, so the files are those
of a run with one job.  A variant whose closed loop is an exact translate of an
earlier one's (:mod:`casroa.certificates.translate`) takes that one's certificates, moved
(:func:`translated`).
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import hashlib
import logging
import pickle
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from casroa.backends import BackendError, DaskBackend, ForkedWorkers, WorkerLost, one_blas_thread
from casroa.errors import CasroaError
from casroa.estimators import ESTIMATORS, EstimationContext
from casroa.interrupts import check as check_interrupt
from casroa.problems.build import Problem, Variant, build_problem
from casroa.problems.spec import ProblemSpec
from casroa.progress import reporting
from casroa.progress import step as report_step

__all__ = ["DaskParts", "Provers", "prove_part", "translated"]

log = logging.getLogger(__name__)


def translated(problem: Problem, variant: Variant, found: Mapping | None) -> dict:
    """The context's ``translation`` and ``source_certificates``: the translation the variant's loop
    is of an earlier variant's, and that variant's certificates found so far (by name)."""
    translation = problem.translations.get(variant.name)
    if translation is None or found is None:
        return {}
    return {"translation": translation, "source_certificates": dict(found.get(translation.source, {}))}


def prove_part(problem: Problem, variant: Variant, name: str, settings, found: Mapping | None = None) -> list:
    """One part of a prover (:attr:`Estimator.parts`), as a list: it reads the problem and the
    variant only, and ``found``, the certificates of the earlier variants by variant and name (a
    part that :attr:`Estimator.moves` takes them from there)."""
    results = ESTIMATORS[name].run(EstimationContext(problem=problem, variant=variant, settings=settings,
                                                     simulator=None, **translated(problem, variant, found)))
    return results if isinstance(results, list) else [results]


def _run_part(problem: Problem, variant: Variant, name: str, settings) -> tuple[str, object]:
    """:func:`prove_part` in a worker process: ``("ok", pickled results)``, or ``("failed", why)``
    (the part is then run again in the run's own process, where its error is raised as it is)."""
    try:
        return "ok", pickle.dumps(prove_part(problem, variant, name, settings))
    except BaseException as exc:  # noqa: BLE001 - reported, and reproduced in the parent
        return "failed", f"{type(exc).__name__}: {exc}"


# The files of a trained network's cache entry (casroa.learning.pipeline): a worker given them
# reuses the network instead of training it again.
_NETWORK_FILES = ("training.json", "network.json", "network.npz", "dataset.npz")


def _fingerprint(problem: Problem) -> str:
    """What a part's proof rests on: every usable variant's closed loop (serialized to the bit), its
    equilibrium and converged set, and the network's training key."""
    h = hashlib.sha256(getattr(problem.learning, "key", "").encode())
    for v in problem.variants:
        if v.failure is None:
            h.update(v.name.encode())
            h.update(v.closed_loop.function().serialize().encode())
            h.update(np.asarray(v.equilibrium.x_star, dtype=float).tobytes())
            h.update(repr((v.converged_set.level, np.asarray(v.converged_set.V.P, float).tolist())).encode())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class _ProblemSource:
    """What a cluster worker builds the run's problem from: the spec, the trained network's cache
    entry (its folder name and files; empty without a learned model), and the fingerprint the
    worker's build must have (:func:`_fingerprint`)."""

    spec: ProblemSpec
    network_key: str
    network: Mapping[str, bytes]
    fingerprint: str

    @classmethod
    def of(cls, problem: Problem) -> "_ProblemSource":
        learning = problem.learning
        folder = None if learning is None else learning.cache_path
        files = {} if folder is None else {f: (folder / f).read_bytes() for f in _NETWORK_FILES
                                           if (folder / f).is_file()}
        return cls(spec=problem.spec, network_key="" if learning is None else learning.key, network=files,
                   fingerprint=_fingerprint(problem))

    def build(self) -> Problem:
        """The problem, built on one BLAS thread; :class:`CasroaError` where it is not the run's (the
        worker has other versions, or had to train a network of its own)."""
        with tempfile.TemporaryDirectory(prefix="casroa-network-") as tmp, one_blas_thread():
            if self.network:
                folder = Path(tmp) / self.network_key
                folder.mkdir()
                for name, data in self.network.items():
                    (folder / name).write_bytes(data)
            problem = build_problem(self.spec, cache_dir=Path(tmp))
        if problem.learning is not None and not problem.learning.cached:
            raise CasroaError("the worker did not find the run's network and trained its own")
        if _fingerprint(problem) != self.fingerprint:
            raise CasroaError("the worker's build of the problem is not the run's (other versions of casroa, "
                              "CasADi or the user's model module on the worker?)")
        return problem


def _prove_on_cluster(source: _ProblemSource, variant_name: str, name: str, settings) -> tuple[str, object]:
    """:func:`_run_part` on a Dask worker.  The worker builds the problem once per run (kept on the
    worker, by the source's identity) and proves the part on one BLAS thread."""
    from dask.distributed import get_worker

    try:
        worker = get_worker()
        kept = getattr(worker, "casroa_problem", None)
        if kept is None or kept[0] is not source:  # the source object is the run's: a new run sends its own
            try:
                built = source.build()
            except Exception as exc:  # noqa: BLE001 - remembered, so the run's other parts do not rebuild
                built = exc
            kept = (source, built)
            worker.casroa_problem = kept  # one problem per worker (one thread each): the last run's is dropped
        if isinstance(kept[1], Exception):
            raise kept[1]
        variant = next(v for v in kept[1].variants if v.name == variant_name)
        with one_blas_thread():
            return _run_part(kept[1], variant, name, settings)
    except Exception as exc:  # noqa: BLE001 - the build's or the worker's: reported, and proven again in the parent
        return "failed", f"{type(exc).__name__}: {exc}"


class DaskParts:
    """The provers' parts on a Dask cluster, each handed back as a ``concurrent.futures.Future`` of
    ``("ok", pickled results)`` or ``("failed", why)``, as :class:`ForkedWorkers` hands them: the
    parts' source (spec and network) is sent to every worker once; a lost worker or a cancelled
    part reads ``"failed"`` and is proven again in the run's process."""

    def __init__(self, backend: DaskBackend, problem: Problem, parts: list):
        self._client = backend.client
        self._parts = parts
        self._remote = []
        try:
            self._source = self._client.scatter(_ProblemSource.of(problem), broadcast=True)
        except Exception as exc:  # noqa: BLE001 - the caller proves in the run's process instead
            raise BackendError(f"the Dask workers could not take the problem: {exc}") from exc

    def submit(self, index: int, priority: int = 0) -> cf.Future:
        v, name, part = self._parts[index]
        remote = self._client.submit(_prove_on_cluster, self._source, v.name, name, part, pure=False,
                                     priority=priority)
        self._remote.append(remote)
        handle = cf.Future()

        def done(f):
            try:
                handle.set_result(f.result())
            except BaseException as exc:  # noqa: BLE001 - a lost worker, a cancelled part
                handle.set_result(("failed", f"on the Dask cluster: {type(exc).__name__}: {exc}"))
        remote.add_done_callback(done)
        return handle

    def close(self) -> None:
        """Cancels the parts not finished.  Dask cannot stop a part already running: it runs to its
        end on its worker and its result is dropped (a LocalCluster of the run's closes with it)."""
        if self._remote:
            self._client.cancel(self._remote)
            self._remote = []


def _moved_here(problem: Problem, variant: Variant, name: str, part, variants: set) -> bool:
    """Whether a part is taken, moved, from the earlier variant the loop is a translate of (then it
    runs in the run's process, after that one's): only where that variant proves it too."""
    est, translation = ESTIMATORS[name], problem.translations.get(variant.name)
    if est.moves is None or translation is None or not est.moves(part) or translation.source not in variants:
        return False
    controllers = getattr(part, "controllers", ())  # an estimator limited to some controllers
    return not controllers or translation.source in controllers


class Provers:
    """The parts of the provers (:attr:`Estimator.parts`) of every variant, proven in worker
    processes forked after the build (or on the Dask cluster given as ``dask``), the longest kinds first (robust, then interval, then sos,
    the registry's order reversed; within a kind by :attr:`Estimator.weight`) so the last to
    finish is short; :meth:`results` waits for one estimator's parts, showing a heartbeat on its
    bar.  A part that a translate takes, moved, from
    an earlier variant (:attr:`Estimator.moves`) is not forked: :meth:`results` runs it, once the
    earlier variant's are in."""

    def __init__(self, problem: Problem, variants, names, workers: int, *, early: "Provers | None" = None,
                 dask: DaskBackend | None = None):
        self.problem = problem
        self._handles: dict[tuple[str, str], list] = {} if early is None else dict(early._handles)
        self._workers = None
        self._early = early
        if workers < 1 or (dask is None and not ForkedWorkers.available()):
            return
        parts = [(v, name, part) for name in reversed(names) if ESTIMATORS[name].parts is not None
                 for v in variants if (v.name, name) not in self._handles
                 for part in ESTIMATORS[name].parts(problem.spec.estimator_settings[name])]
        names_here = {v.name for v in variants}
        moves = [_moved_here(problem, v, name, part, names_here) for v, name, part in parts]
        forked = [p for p, m in zip(parts, moves) if not m]
        if not forked:
            return
        # Submitted longest first (by kind, then by the estimator's weight of the part: the learned
        # model's robust proof before the plant's), so the last to start is short.  Weighed before
        # the fork: nothing may fail between the fork and the handles that let close() end it.
        kinds = list(reversed(names))
        weight = [ESTIMATORS[name].weight(problem, v, part) if ESTIMATORS[name].weight else 0.0
                  for v, name, part in forked]
        order = sorted(range(len(forked)), key=lambda i: (kinds.index(forked[i][1]), -weight[i], i))
        if dask is not None:  # each submitted with its rank, so the cluster starts the longest first
            try:
                self._workers = DaskParts(dask, problem, forked)
            except BackendError as exc:
                log.warning("%s: the proofs run in this process, one after the other", exc)
                return

            def submit(i: int) -> cf.Future:
                return self._workers.submit(i, priority=len(order) - order.index(i))
        else:
            tasks = [functools.partial(_run_part, problem, v, name, part) for v, name, part in forked]
            self._workers = ForkedWorkers(tasks, min(workers, len(tasks)))
            submit = self._workers.submit
        try:
            handles = {i: submit(i) for i in order}
        except BaseException:
            self.close()
            raise
        submitted = iter(range(len(forked)))
        for (v, name, part), m in zip(parts, moves):
            handle = None if m else handles[next(submitted)]
            self._handles.setdefault((v.name, name), []).append((part, handle))

    def forked(self, variant: Variant, name: str) -> bool:
        return (variant.name, name) in self._handles

    def results(self, variant: Variant, name: str, hook, found: Mapping) -> list:
        out = []
        for part, handle in self._handles.pop((variant.name, name)):
            if handle is None:  # moved from an earlier variant's, here
                with reporting(hook):
                    out += prove_part(self.problem, variant, name, part, found)
                continue
            while not handle.done():
                check_interrupt()
                with reporting(hook):
                    report_step("in a worker process")
                cf.wait([handle], 0.5)
            try:
                status, value = handle.result()
            except WorkerLost as exc:  # killed from outside: the proof is still owed, unless the run stops
                check_interrupt()
                status, value = "lost", str(exc)
            if status == "ok":
                out += pickle.loads(value)
                continue
            check_interrupt()  # a part lost to an interrupt is not proven again
            log.info("%s / %s: the worker's proof failed (%s); proving it here", variant.name, name, value)
            with reporting(hook):
                out += prove_part(self.problem, variant, name, part)
        return out

    @staticmethod
    def workers(jobs: int, on_dask: bool) -> int:
        """How many worker processes are forked to prove beside the run: ``jobs``, none with one job
        or on Dask (the cluster's workers prove there: ``Provers(..., dask=backend)``)."""
        return 0 if jobs < 2 or on_dask else jobs

    def close(self) -> None:
        if self._workers is not None:
            self._workers.close()
        if self._early is not None:
            self._early.close()
