"""Where batches of trajectories run: in this process, in a local thread pool, or on a Dask cluster.

A simulator cuts every batch into independent pieces and hands them to a
:class:`Backend`; every trajectory is computed by the same code whatever runs
it, so every backend gives bit-identical results.  The thread pool is real
parallelism for the compiled engine (ctypes releases the GIL during a call).
For Dask, the simulator is sent to each worker once (it pickles as its C source
and rebuilds from the kernel cache there).
"""

from __future__ import annotations

import abc
import concurrent.futures as cf
import logging
import multiprocessing
import signal
import sys
from typing import Callable, Iterator, Sequence

from casroa.errors import CasroaError

__all__ = ["BACKENDS", "Backend", "BackendError", "DaskBackend", "ForkedWorkers", "InProcess", "ThreadPool",
           "make_backend"]

log = logging.getLogger(__name__)

BACKENDS = ("inprocess", "pool", "dask")


class BackendError(CasroaError, RuntimeError):
    """A backend could not be started (e.g. dask.distributed missing, scheduler unreachable)."""


class Backend(abc.ABC):
    """Runs ``fn(payload, item)`` for each item; yields ``(index, result)`` as they finish."""

    workers: int = 1

    @abc.abstractmethod
    def imap(self, fn: Callable, payload, items: Sequence) -> Iterator[tuple[int, object]]:
        ...

    def close(self) -> None:
        """Release workers (idempotent)."""

    def describe(self) -> dict:
        return {"backend": type(self).__name__, "workers": self.workers}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class InProcess(Backend):
    """In the calling thread, in order."""

    def imap(self, fn, payload, items):
        for i, item in enumerate(items):
            yield i, fn(payload, item)


class ThreadPool(Backend):
    """``workers`` threads of this process."""

    def __init__(self, workers: int):
        if workers < 1:
            raise BackendError(f"a thread pool needs at least 1 worker, got {workers}")
        self.workers = workers
        self._pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="casroa")

    def imap(self, fn, payload, items):
        futures = {self._pool.submit(fn, payload, item): i for i, item in enumerate(items)}
        try:
            for fut in cf.as_completed(futures):
                yield futures[fut], fut.result()
        finally:
            for fut in futures:  # interrupted: do not start the pieces still queued
                fut.cancel()

    def close(self):
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend(Backend):
    """A ``dask.distributed`` cluster: the scheduler at ``address``, or a LocalCluster of
    ``workers`` single-threaded processes started for the run (and closed with it)."""

    def __init__(self, address: str | None = None, *, workers: int = 2, timeout: float = 30.0):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:  # optional dependency
            raise BackendError("the dask backend needs dask.distributed: pip install 'casroa[cluster]'") from exc
        self._cluster = None
        try:
            if address is None:
                # No dashboard; distributed starts its HTTP server all the same (dask/distributed#8136),
                # so it gets a random loopback port rather than a clash on 8787.
                self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                             dashboard_address=":0", scheduler_kwargs={"dashboard": False},
                                             host="127.0.0.1", silence_logs=logging.WARNING)
                self._client = Client(self._cluster)
            else:
                self._client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            if self._cluster is not None:
                self._cluster.close()
            raise BackendError(f"cannot reach the Dask scheduler {address or '(local cluster)'}: {exc}") from exc
        self.address = address
        self.workers = max(1, sum(self._client.nthreads().values()))
        self._scattered: tuple | None = None

    def imap(self, fn, payload, items):
        from dask.distributed import as_completed

        if self._scattered is None or self._scattered[0] is not payload:
            # Each worker unpickles the payload (the simulator) once, not once per piece.  The
            # payload itself is kept, not its id(), which a later object could reuse.
            try:
                self._scattered = (payload, self._client.scatter(payload, broadcast=True))
            except Exception as exc:  # a worker could not unpickle it, e.g. no C compiler there
                raise BackendError(f"the Dask workers could not take the simulator: {exc}") from exc
        remote = self._scattered[1]
        futures = self._client.map(fn, [remote] * len(items), list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                try:
                    result = fut.result()
                except CasroaError:
                    raise
                except Exception as exc:  # e.g. a worker could not rebuild the simulator
                    raise BackendError(f"a Dask worker failed: {exc}") from exc
                yield index[fut.key], result
        finally:
            self._client.cancel(futures)

    def describe(self):
        return {"backend": "dask", "workers": self.workers, "scheduler": self.address or "LocalCluster"}

    def close(self):
        if getattr(self, "_client", None) is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def make_backend(kind: str = "inprocess", *, jobs: int = 1, scheduler: str | None = None) -> Backend:
    """``inprocess``, ``pool`` (``jobs`` threads) or ``dask`` (``scheduler`` address or a LocalCluster)."""
    if kind == "inprocess":
        return InProcess()
    if kind == "pool":
        return ThreadPool(jobs)
    if kind == "dask":
        return DaskBackend(scheduler, workers=jobs)
    raise BackendError(f"backend must be one of {', '.join(BACKENDS)}, got {kind!r}")


# A forked worker's tasks, set once by its initializer: a task runs by its index, so neither it nor
# what it reads is pickled.  Only ever assigned in a worker process (never in the one that forks).
_WORKER_TASKS: Sequence[Callable] = ()


def _start_worker(tasks: Sequence[Callable]) -> None:
    global _WORKER_TASKS
    _WORKER_TASKS = tasks
    # Interrupts are the parent's to handle: it ends the workers when it stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # Fresh standard streams: a thread of the parent (a progress bar) may have held the old ones'
    # locks at the fork, and a warning written through them would then never return.
    sys.stdout = open(1, "w", closefd=False, buffering=1)
    sys.stderr = open(2, "w", closefd=False, buffering=1)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.StreamHandler):
            handler.stream = sys.stderr


def _run_task(index: int):
    return _WORKER_TASKS[index]()


class ForkedWorkers:
    """``workers`` processes forked from this one, each holding ``tasks`` (callables without
    arguments) as they were at the fork; :meth:`submit` runs task ``i`` in the first free worker.
    Nothing of a task is pickled (a built problem holds compiled kernels and CasADi graphs), only
    its result, so a task may close over anything.  Pure-Python work (the exact proofs) then uses
    every core, which threads cannot give it.  Fork while no other thread of this process is busy;
    the workers ignore SIGINT and are killed when the pool is closed.  Linux only (fork)."""

    def __init__(self, tasks: Sequence[Callable], workers: int):
        self.workers = workers
        self._pool = multiprocessing.get_context("fork").Pool(workers, initializer=_start_worker,
                                                                initargs=(list(tasks),))

    @staticmethod
    def available() -> bool:
        """Linux only: macOS offers fork, but its system libraries are not safe across one."""
        return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()

    def submit(self, index: int):
        """An ``AsyncResult`` (``ready()``, ``wait(timeout)``, ``get()``) of task ``index``."""
        return self._pool.apply_async(_run_task, (index,))

    def close(self) -> None:
        """Kill the workers (idempotent): an interrupted run must not leave proofs running."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
