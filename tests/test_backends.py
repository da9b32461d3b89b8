"""Every backend gives the same results, including a real Dask LocalCluster on loopback;
the grid checkpoint resumes an interrupted run to the same result."""

import os
import pickle

import numpy as np
import pytest

from casroa.backends import (
    BackendError,
    DaskBackend,
    ForkedBackend,
    ForkedWorkers,
    InProcess,
    ThreadPool,
    WorkerLost,
    make_backend,
)
from casroa.certificates.converged_set import prove_converged_set
from casroa.compiled.simulator import CompiledBatchSimulator
from casroa.engines import make_simulator
from casroa.roa import GridSettings, RaySettings, estimate_grid, estimate_rays
from casroa.roa.checkpoint import PointCheckpoint
from casroa.roa.slice import Slice2D
from casroa.simulate import CasadiBatchSimulator, SimulationSettings

SETTINGS = SimulationSettings(dt=0.01, horizon=300.0)
RAYS = RaySettings(n_rays=24, tolerance=1.0, max_radius=400.0, n_scan=8)


@pytest.fixture(scope="module")
def case(payload_loop):
    cl, eq = payload_loop
    target = prove_converged_set(cl, eq)
    slice_ = Slice2D.through(["x", "y"], cl.state_names, eq.x_star)
    X0 = slice_.lift(eq.x_star[[0, 2]] + np.random.default_rng(4).uniform(-350, 350, (200, 2)))
    return cl, target, slice_, X0


def _run_all(sim_factory, case):
    cl, target, slice_, X0 = case
    outs = {}
    backends = {"inprocess": InProcess(), "pool": ThreadPool(2)}
    try:
        backends["dask"] = DaskBackend(workers=2)
    except BackendError as exc:  # pragma: no cover - dask is a test dependency
        pytest.fail(str(exc))
    try:
        for name, b in backends.items():
            sim = sim_factory(b)
            outs[name] = (sim.run(X0), estimate_rays(sim, slice_, RAYS))
    finally:
        for b in backends.values():
            b.close()
    return outs


def test_compiled_results_identical_on_every_backend(case):
    cl, target, slice_, X0 = case
    outs = _run_all(lambda b: make_simulator(cl, target, SETTINGS, backend=b), case)
    ref_batch, ref_rays = outs["inprocess"]
    assert len(set(ref_batch.outcome.tolist())) >= 2
    for name, (batch, rays) in outs.items():
        assert np.array_equal(batch.outcome, ref_batch.outcome), name
        assert np.array_equal(batch.steps, ref_batch.steps), name
        np.testing.assert_allclose(batch.final, ref_batch.final, rtol=1e-9, atol=0, err_msg=name)
        assert np.array_equal(rays.points, ref_rays.points) and rays.area == ref_rays.area, name


def test_casadi_engine_pickles_and_matches_on_a_pool(case):
    cl, target, slice_, X0 = case
    sim = CasadiBatchSimulator(cl, target, SETTINGS)
    clone = pickle.loads(pickle.dumps(sim))
    a = sim.run(X0[:20])
    with ThreadPool(2) as pool:
        clone.backend = pool
        b = clone.run(X0[:20])
    assert np.array_equal(a.outcome, b.outcome) and np.array_equal(a.final, b.final)


def test_compiled_simulator_pickles_as_source(case):
    cl, target, slice_, X0 = case
    sim = CompiledBatchSimulator(cl, target, SETTINGS)
    blob = pickle.dumps(sim)
    assert b"casroa_run" in blob and len(blob) < 1_000_000  # the C source, not the library
    clone = pickle.loads(blob)
    assert np.array_equal(clone.run(X0[:10]).final, sim.run(X0[:10]).final)


def test_unknown_backend_and_unreachable_scheduler_are_clear_errors():
    with pytest.raises(BackendError, match="inprocess, pool, dask"):
        make_backend("mpi")
    with pytest.raises(BackendError, match="tcp://127.0.0.1:9"):
        DaskBackend("tcp://127.0.0.1:9", timeout=2)


class _StopAfter:
    """A progress hook that interrupts the run after ``n`` trajectories, like Ctrl-C."""

    def __init__(self, n):
        self.n, self.done = n, 0

    def plan(self, total, label):
        pass

    def advance(self, k):
        self.done += k
        if self.done >= self.n:
            raise KeyboardInterrupt


def test_grid_resumes_from_its_checkpoint(tmp_path, strip_case):
    sim, slice_ = strip_case
    settings = GridSettings(half_width=2.0, initial_cells=4, max_depth=3, clip_radius=2.0)
    full = estimate_grid(sim, slice_, settings)
    ck = PointCheckpoint(tmp_path / "grid.npz", "fingerprint-1")
    with pytest.raises(KeyboardInterrupt):
        estimate_grid(sim, slice_, settings, checkpoint=ck, tile_size=16, progress=_StopAfter(40))
    saved = ck.load()
    assert 0 < len(saved) < full.points.shape[0]
    counter = _StopAfter(10**9)
    resumed = estimate_grid(sim, slice_, settings, checkpoint=ck, tile_size=16, progress=counter)
    assert counter.done == full.points.shape[0] - sum(1 for code, _ in saved.values() if code >= 0)
    assert resumed.area == full.area and np.array_equal(resumed.cells, full.cells)
    assert np.array_equal(resumed.points, full.points) and np.array_equal(resumed.outcomes, full.outcomes)
    assert np.array_equal(resumed.steps, full.steps) and full.steps.max() > 0
    # A checkpoint written for other settings is ignored, not mixed in.
    assert PointCheckpoint(tmp_path / "grid.npz", "fingerprint-2").load() == {}


@pytest.fixture(scope="module")
def strip_case():
    from casroa.control import NoInput, close_loop, find_equilibrium
    from casroa.systems import cubic_strip

    cl = close_loop(cubic_strip(), NoInput())
    eq = find_equilibrium(cl, [0, 0])
    sim = make_simulator(cl, prove_converged_set(cl, eq), SimulationSettings(dt=0.01, horizon=20.0))
    return sim, Slice2D.through(["x", "y"], cl.state_names, eq.x_star)


def test_one_dask_cluster_runs_successive_simulators_each_with_its_own_model(case):
    """The runner hands one backend a new simulator per controller: none may run a stale one."""
    cl, target, slice_, X0 = case
    import dataclasses

    with DaskBackend(workers=1) as dask:
        results = []
        for horizon in (300.0, 50.0, 20.0):
            s = dataclasses.replace(SETTINGS, horizon=horizon)
            results.append((make_simulator(cl, target, s, backend=dask).run(X0[:32]),
                            make_simulator(cl, target, s).run(X0[:32])))
    for remote, local in results:
        assert np.array_equal(remote.steps, local.steps) and np.array_equal(remote.final, local.final)
    assert results[0][0].steps.max() > results[2][0].steps.max()


def test_a_worker_without_a_compiler_is_a_clear_error(strip_case, monkeypatch):
    sim, slice_ = strip_case
    monkeypatch.setenv("CC", "")  # inherited by the LocalCluster's worker processes
    local = sim.backend
    with DaskBackend(workers=1) as dask:
        sim.backend = dask
        try:
            with pytest.raises(BackendError, match="no C compiler"):
                sim.run(np.zeros((3, 2)))
        finally:
            sim.backend = local


def test_casadi_vm_on_a_thread_pool_uses_casadis_own_threads(payload_loop):
    """The VM holds the GIL: Python threads would run its pieces serially, CasADi's map does not."""
    from casroa.certificates.converged_set import prove_converged_set
    from casroa.engines import make_simulator
    from casroa.simulate import CasadiBatchSimulator, SimulationSettings

    cl, eq = payload_loop
    target = prove_converged_set(cl, eq)
    settings = SimulationSettings(engine="casadi", horizon=20.0)
    with ThreadPool(2) as pool:
        sim = make_simulator(cl, target, settings, backend=pool)
    assert isinstance(sim, CasadiBatchSimulator) and sim.jobs == 2 and isinstance(sim.backend, InProcess)
    X0 = eq.x_star + np.array([[5.0, 0, 3.0, 0, 0, 0], [-4.0, 0, 2.0, 0, 0, 0]])
    ref = make_simulator(cl, target, settings).run(X0)
    assert np.array_equal(sim.run(X0).outcome, ref.outcome)


def test_a_truncated_grid_checkpoint_is_ignored_with_a_warning(tmp_path, caplog):
    import logging

    from casroa.roa.checkpoint import PointCheckpoint

    cp = PointCheckpoint(tmp_path / "grid.npz", "fp")
    cp.save({(0, 1): (1, 10), (2, 3): (2, 20)})
    assert cp.load() == {(0, 1): (1, 10), (2, 3): (2, 20)}
    path = tmp_path / "grid.npz"
    path.write_bytes(path.read_bytes()[:40])
    with caplog.at_level(logging.WARNING):
        assert cp.load() == {}
    assert "ignoring unreadable checkpoint" in caplog.text


_FORKED_SOLVE = r"""
import numpy as np, cvxpy as cp
from casroa.backends import ForkedWorkers
from casroa.sdp.solve import solve

def sdp(n):
    X = cp.Variable((n, n), symmetric=True)
    C = np.random.default_rng(0).normal(size=(n, n))
    return cp.Problem(cp.Minimize(cp.trace((C + C.T) @ X)), [X >> 0, cp.trace(X) == 1])

# A user's own solve with Clarabel's defaults starts its rayon pool in this process first.
sdp(80).solve(solver="CLARABEL", direct_solve_method="faer")
with ForkedWorkers([lambda: solve(sdp(80), "CLARABEL", direct_solve_method="faer")], 1) as workers:
    print(workers.submit(0).result(timeout=90))
"""


@pytest.mark.slow
@pytest.mark.skipif(not ForkedWorkers.available(), reason="forked workers are Linux only")
def test_a_forked_worker_solves_a_large_sdp_after_the_parent_used_clarabel():
    """Clarabel's faer solver runs on a rayon pool whose threads a forked child lacks; casroa's
    solves ask for one thread, so a worker's large SDP does not wait for them forever."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _FORKED_SOLVE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "optimal"


def _slow(seconds):
    import time

    time.sleep(seconds)
    return seconds


@pytest.mark.skipif(not ForkedWorkers.available(), reason="forked workers are Linux only")
def test_forked_workers_survive_a_worker_killed_from_outside_and_close_at_once():
    """``pkill`` or a job runner's SIGTERM to the whole process group reaches the workers too: a
    worker killed while it waits for work (multiprocessing.Pool's workers then held its queue
    lock, and closing the pool hung forever) or while it works must not hang the run."""
    import os
    import signal
    import threading
    import time

    def boom():
        raise ValueError("a task's own error")

    with ForkedWorkers([lambda: _slow(30), lambda: 2 + 2, boom, lambda: "after"], 2) as workers:
        busy, quick = workers.submit(0), workers.submit(1)
        assert quick.result(timeout=20) == 4
        with pytest.raises(ValueError, match="a task's own error"):
            workers.submit(2).result(timeout=20)
        os.kill(workers.pids[0], signal.SIGTERM)  # the worker running the 30 s task
        with pytest.raises(WorkerLost):
            busy.result(timeout=10)
        assert workers.submit(3).result(timeout=20) == "after"  # the other worker still serves
    idle = ForkedWorkers([lambda: 1], 2)
    assert idle.submit(0).result(timeout=20) == 1
    for pid in idle.pids:
        os.kill(pid, signal.SIGTERM)  # both killed while waiting for work
    time.sleep(0.2)
    with pytest.raises(WorkerLost):  # a task submitted now finds no worker, and says so
        idle.submit(0).result(timeout=10)
    closing = threading.Thread(target=idle.close)
    t = time.perf_counter()
    closing.start()
    closing.join(timeout=10)
    assert not closing.is_alive() and time.perf_counter() - t < 10


def _refuse_to_load():
    raise ValueError("this object cannot be rebuilt here")


class _NoUnpickling:
    """Pickles, but its reconstruction fails (as an exception whose ``__init__`` takes other
    arguments than its ``args`` does)."""

    def __reduce__(self):
        return (_refuse_to_load, ())


def _unreadable_result():
    return _NoUnpickling()


@pytest.mark.skipif(not ForkedWorkers.available(), reason="forked workers are Linux only")
def test_forked_workers_route_around_a_dead_idle_worker_and_survive_an_unreadable_result():
    import os
    import signal
    import time

    with ForkedWorkers([lambda: os.getpid(), _unreadable_result], 2) as workers:
        os.kill(workers.pids[0], signal.SIGKILL)  # idle: noticed only when a task is handed to it
        time.sleep(0.2)
        assert [workers.submit(0).result(timeout=20) for _ in range(3)] == [workers.pids[1]] * 3
        with pytest.raises(RuntimeError, match="could not be read"):
            workers.submit(1).result(timeout=20)
        assert workers.submit(0).result(timeout=20) == workers.pids[1]  # the dispatcher lives on
        procs = list(workers._procs)
    assert all(p.exitcode is not None for p in procs)  # closed: every worker reaped


def _running(pid: int) -> bool:
    """Alive and not a zombie (an orphan's zombie is reaped by init, not by us)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


_ORPHAN = r"""
import time
from casroa.backends import ForkedWorkers
workers = ForkedWorkers([lambda: time.sleep(60)], 2)
workers.submit(0)
print(*workers.pids, flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not ForkedWorkers.available(), reason="forked workers are Linux only")
def test_workers_end_when_their_parent_is_killed_with_sigkill():
    """A parent killed with SIGKILL cannot close its pool: its workers must not live on."""
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", _ORPHAN], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 10
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [p for p in pids if _running(p)]
    assert not alive, alive


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info

    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_a_run_holds_blas_to_one_thread_and_gives_the_threads_back(monkeypatch):
    import os

    import scipy.linalg  # noqa: F401 - scipy's own OpenBLAS loaded too

    from casroa.backends import one_blas_thread

    before = _blas_threads()
    with one_blas_thread():
        assert _blas_threads() and set(_blas_threads()) == {1}
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # a forked prover keeps the limit
            os.write(w, bytes(_blas_threads()))
            os._exit(0)
        os.waitpid(pid, 0)
        assert set(os.read(r, 64)) == {1}
    assert _blas_threads() == before
    import casroa.run

    seen = []
    monkeypatch.setattr(casroa.run, "_build_and_run", lambda *a, **k: seen.append(_blas_threads()))
    casroa.run.run_problem(str(__import__("pathlib").Path(__file__).parent.parent / "problems" /
                               "van_der_pol_reversed.toml"), estimators=["rays"])
    assert seen and set(seen[0]) == {1}


@pytest.mark.slow
def test_an_interrupt_lands_while_the_dask_pieces_wait_for_a_busy_worker():
    import os
    import signal
    import threading
    import time

    from casroa.interrupts import Interrupted, deferred_interrupts

    with DaskBackend(workers=1) as dask, deferred_interrupts():
        # The one worker is held by the first piece for 30 s, as a prover's part holds it.
        threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()
        t0 = time.perf_counter()
        with pytest.raises(Interrupted):
            list(dask.imap(lambda payload, item: __import__("time").sleep(30) or item, None, [1, 2]))
        assert time.perf_counter() - t0 < 5  # taken while waiting, not when the piece ends


def _slow_square(payload, item):
    """A task that holds the GIL (pure Python), as the validated integration's short numpy calls do."""
    if item == payload["bad"]:
        raise ValueError(f"item {item} is bad")
    total = 0
    for k in range(20_000):
        total += k % 7
    return os.getpid(), item * item + total * 0


def test_forked_backend_maps_in_processes_of_its_own_and_gives_every_result_and_error():
    backend = ForkedBackend(2)
    out = dict(backend.imap(_slow_square, {"bad": None}, list(range(7))))
    assert {k: v[1] for k, v in out.items()} == {k: k * k for k in range(7)}
    pids = {v[0] for v in out.values()}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2  # forked workers, at most two
    with pytest.raises(ValueError, match="item 3 is bad"):
        dict(backend.imap(_slow_square, {"bad": 3}, list(range(7))))
    assert list(backend.imap(_slow_square, {"bad": None}, [])) == []
    with pytest.raises(BackendError, match="at least 1"):
        ForkedBackend(0)
