"""Where batches of trajectories run: in this process, in a local thread pool, or on a Dask cluster.

A simulator cuts every batch into independent pieces and hands them to a
:class:`Backend`; every trajectory is computed by the same code whatever runs
it, so every backend gives bit-identical results.  The thread pool is real
parallelism for the compiled engine (ctypes releases the GIL during a call).
For Dask, the simulator is sent to each worker once (it pickles as its C source
and rebuilds from the kernel cache there).

A run's parallelism is its backend's and its forked provers' (``--jobs``): BLAS is held to one
thread per process while a run lasts (:func:`one_blas_thread`).
"""

from __future__ import annotations

import abc
import concurrent.futures as cf
import contextlib
import functools
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from typing import Callable, Iterator, Sequence

from casroa.errors import CasroaError
from casroa.interrupts import check as check_interrupt

__all__ = ["BACKENDS", "Backend", "BackendError", "DaskBackend", "ForkedBackend", "ForkedWorkers", "InProcess",
           "ThreadPool", "WorkerLost", "make_backend", "one_blas_thread"]

log = logging.getLogger(__name__)

BACKENDS = ("inprocess", "pool", "dask")


@contextlib.contextmanager
def one_blas_thread():
    """numpy's and scipy's BLAS on one thread each for the block, restored after; torch's OpenMP
    threads are left alone (the training sets its own).  casroa's matrices are small: OpenBLAS's
    extra threads only spin (the planar quadrotor's robust proof of the nominal loop: 34.5 s on one
    BLAS thread, 35.3 s on two, which burnt 62 s of CPU, the same level and rho*), and beside the
    run's own workers they take cores from them.  Forked workers inherit the limit."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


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
            done = as_completed(futures)
            while not done.is_empty():
                # The pieces can wait long for a worker (a prover's part holds it for a minute):
                # an interrupt is taken while waiting, not when the next piece ends.
                if not done.has_ready():
                    check_interrupt()
                    time.sleep(0.1)
                    continue
                fut = next(done)
                try:
                    result = fut.result()
                except CasroaError:
                    raise
                except Exception as exc:  # e.g. a worker could not rebuild the simulator
                    raise BackendError(f"a Dask worker failed: {exc}") from exc
                yield index[fut.key], result
        finally:
            self._client.cancel(futures)

    @property
    def client(self):
        """The ``dask.distributed`` client (the provers submit their parts through it)."""
        return self._client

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


class ForkedBackend(Backend):
    """``workers`` processes forked for each :meth:`imap`, which hold ``fn``, ``payload`` and the items as
    they were at the fork (nothing of them is pickled, only the results): for pure-Python and numpy
    work whose calls are too short to let go of the GIL, where threads give nothing (the validated
    integration's steps).  The workers are killed when the map ends, finished or interrupted.  Linux
    only (:meth:`ForkedWorkers.available`)."""

    def __init__(self, workers: int):
        if workers < 1:
            raise BackendError(f"forked workers need at least 1 worker, got {workers}")
        self.workers = workers

    def imap(self, fn, payload, items):
        items = list(items)
        if not items:
            return
        pool = ForkedWorkers([functools.partial(fn, payload, item) for item in items], min(self.workers, len(items)))
        try:
            futures = {pool.submit(i): i for i in range(len(items))}
            pending = set(futures)
            while pending:
                check_interrupt()
                done, pending = cf.wait(pending, timeout=0.2, return_when=cf.FIRST_COMPLETED)
                for fut in sorted(done, key=futures.get):
                    yield futures[fut], fut.result()
        finally:
            pool.close()


class WorkerLost(CasroaError, RuntimeError):
    """A forked worker ended (killed from outside, or crashed) before it returned its task's result."""


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to kill this process when its parent dies (``PR_SET_PDEATHSIG``): a parent killed
    with SIGKILL (the OOM killer, ``kill -9``) cannot close its workers itself.  A parent that died
    before the request was made is seen by the changed parent pid."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux's libc: the pipes' end-of-file still ends the loop
        pass
    if os.getppid() != parent_pid:
        os._exit(0)


def _start_worker(inherited, parent_pid: int | None) -> None:
    """A worker's start: only the parent handles interrupts; no pipe end of the parent's stays open
    here (else the worker would never see end-of-file when the parent goes).  ``parent_pid``: set
    when the main thread forked (Linux sends the death signal when the forking *thread* ends)."""
    from casroa import interrupts

    if parent_pid is not None:
        _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    interrupts._active.clear()  # a request pending at the fork is the parent's, not this worker's
    for conn in inherited:
        conn.close()
    # Fresh standard streams: a thread of the parent (a progress bar) may have held the old ones'
    # locks at the fork, and a warning written through them would then never return.
    sys.stdout = open(1, "w", closefd=False, buffering=1)
    sys.stderr = open(2, "w", closefd=False, buffering=1)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.StreamHandler):
            handler.stream = sys.stderr


def _worker_loop(conn, tasks: Sequence[Callable], inherited, parent_pid: int | None) -> None:
    """Run task indices received on ``conn`` until ``None`` or end-of-file; send back ``(ok, result
    or error)``.  ``tasks`` are as they were at the fork: neither they nor what they read is
    pickled, only results are; ``inherited``: the parent's pipe ends this worker must close."""
    _start_worker(inherited, parent_pid)
    while True:
        try:
            index = conn.recv()
        except EOFError:  # the parent is gone
            return
        if index is None:
            return
        try:
            out = (True, tasks[index]())
        except BaseException as exc:  # the parent re-raises it from the task's handle
            out = (False, exc)
        try:
            conn.send(out)
        except OSError:  # the parent is gone
            return
        except Exception as exc:  # an unpicklable result or error: say so, in a form that travels
            conn.send((False, RuntimeError(f"task {index}: its result could not be sent back: {exc!r}")))


class ForkedWorkers:
    """``workers`` processes forked from this one, each holding ``tasks`` (callables without
    arguments) as they were at the fork; :meth:`submit` runs task ``i`` in the first free worker.
    Nothing of a task is pickled (a built problem holds compiled kernels and CasADi graphs), only
    its result, so a task may close over anything.  Pure-Python work (the exact proofs) then uses
    every core, which threads cannot give it.  Fork while no other thread of this process is busy;
    the workers ignore SIGINT and are killed when the pool is closed.  Linux only (fork).

    Each worker has a pipe of its own and no lock is shared: ``multiprocessing.Pool`` shares one
    queue lock among its workers, and a worker killed while holding it (``pkill``, a job runner
    stopping the whole process group) hung the parent's close forever.  Here a lost worker's task
    raises :class:`WorkerLost` from its handle, and closing kills what is left."""

    def __init__(self, tasks: Sequence[Callable], workers: int):
        self.workers = workers
        ctx = multiprocessing.get_context("fork")
        self._conns, self._procs = [], []
        self._queue: list[tuple[int, cf.Future]] = []
        self._busy: dict[int, cf.Future] = {}  # worker -> the future of the task it runs
        self._lock = threading.Lock()
        self._stopping = threading.Event()  # tells the dispatcher to end
        self._closed = False  # every step of close() done
        self._dispatcher = None
        tie = os.getpid() if threading.current_thread() is threading.main_thread() else None
        tasks = list(tasks)
        try:
            for _ in range(workers):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker_loop, args=(child, tasks, [*self._conns, parent], tie),
                                   daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            self._dispatcher = threading.Thread(target=self._dispatch, name="casroa-forked-workers", daemon=True)
            self._dispatcher.start()
        except BaseException:  # a failed fork or an interrupt here: no worker may outlive the pool
            self.close()
            raise

    @staticmethod
    def available() -> bool:
        """Linux only: macOS offers fork, but its system libraries are not safe across one."""
        return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def submit(self, index: int) -> cf.Future:
        """The future result of task ``index`` (a lost worker's: :class:`WorkerLost`)."""
        handle = cf.Future()
        with self._lock:
            self._queue.append((index, handle))
            self._start_queued()
        return handle

    def _start_queued(self) -> None:  # with the lock held
        for w, conn in enumerate(self._conns):
            if not self._queue:
                return
            if w in self._busy or conn is None:
                continue
            index, handle = self._queue[0]
            try:
                conn.send(index)
            except OSError:  # the worker died while idle: the task waits for another
                self._conns[w] = None
                continue
            self._queue.pop(0)
            self._busy[w] = handle
        if all(c is None for c in self._conns):  # no worker left: nothing queued can run
            for index, handle in self._queue:
                handle.set_exception(WorkerLost(f"no worker left for task {index}"))
            self._queue.clear()

    def _dispatch(self) -> None:
        """Collect results as they come, and hand the queued tasks to the workers they free.  If this
        loop ends for any reason, no handle is left waiting."""
        try:
            self._collect()
        finally:
            self._fail_outstanding("the workers' dispatcher stopped before this task finished")

    def _collect(self) -> None:
        from multiprocessing.connection import wait

        while not self._stopping.is_set():
            with self._lock:
                live = {conn: w for w, conn in enumerate(self._conns) if conn is not None and w in self._busy}
            if not live:
                self._stopping.wait(0.05)
                continue
            for conn in wait(list(live), timeout=0.2):
                w = live[conn]
                try:
                    ok, value = conn.recv()
                except (EOFError, OSError):
                    ok, value = False, WorkerLost(f"worker {w} (pid {self._procs[w].pid}) ended before returning "
                                                  "its result")
                    with self._lock:
                        self._conns[w] = None
                except Exception as exc:  # a result that pickled but does not unpickle here
                    ok, value = False, RuntimeError(f"worker {w}'s result could not be read: {exc!r}")
                with self._lock:
                    handle = self._busy.pop(w)
                    if ok:
                        handle.set_result(value)
                    else:
                        handle.set_exception(value)
                    self._start_queued()

    def _fail_outstanding(self, why: str) -> None:
        with self._lock:
            for handle in [*self._busy.values(), *(h for _, h in self._queue)]:
                if not handle.done():
                    handle.set_exception(WorkerLost(why))
            self._busy.clear()
            self._queue.clear()

    def close(self) -> None:
        """Kill the workers: an interrupted run must not leave proofs running.  Every step may be
        repeated (a second Ctrl-C can interrupt the first close; the caller's retry finishes it)."""
        if self._closed:
            return
        self._stopping.set()
        for proc in self._procs:
            if proc.exitcode is None:
                proc.kill()
        for proc in self._procs:
            proc.join()
        if self._dispatcher is not None:
            self._dispatcher.join()
        self._fail_outstanding("the workers were closed before this task finished")
        with self._lock:
            for conn in self._conns:
                if conn is not None:
                    conn.close()
            self._conns = [None] * len(self._conns)
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
