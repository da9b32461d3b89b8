from pathlib import Path

import numpy as np
import pytest

from casroa.control import (
    LinearStateFeedback,
    close_loop,
    design_lqr,
    find_equilibrium,
    linearize,
    trim_input,
)
from casroa.systems import PayloadDragDisturbance, planar_quadrotor

Q_PAPER = [1, 100, 10, 100, 10, 1000]
R_PAPER = [1e4, 1e4]


@pytest.fixture(scope="session")
def nominal_lqr():
    model = planar_quadrotor(trig="taylor3")
    u_eq = trim_input(model, np.zeros(6), ["vy", "omega"], guess=[1, 1])
    A, B = linearize(model, np.zeros(6), u_eq)
    return model, u_eq, design_lqr(A, B, Q_PAPER, R_PAPER)


@pytest.fixture(scope="session")
def payload_loop(nominal_lqr):
    model, u_eq, lqr = nominal_lqr
    plant = model.add(PayloadDragDisturbance(dm=0.1))
    cl = close_loop(plant, LinearStateFeedback(K=lqr.K, u_eq=u_eq, x_des=np.zeros(6)))
    return cl, find_equilibrium(cl, np.zeros(6))


@pytest.fixture(scope="session", autouse=True)
def kernel_cache(tmp_path_factory):
    """Compiled kernels and trained networks go to fresh caches, so the tests also cover cold
    compiles and never write into the user's cache."""
    import os

    paths = {"CASROA_KERNEL_CACHE": tmp_path_factory.mktemp("kernels"),
             "CASROA_NETWORK_CACHE": tmp_path_factory.mktemp("networks")}
    old = {k: os.environ.get(k) for k in paths}
    os.environ.update({k: str(v) for k, v in paths.items()})
    yield paths["CASROA_KERNEL_CACHE"]
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="session")
def learned_problem(tmp_path_factory):
    """``tests/data/small_learned.toml`` built once for the session, its network trained into a cache
    of its own (this first build trains: ``learning.cached`` is False); tests that need a trained
    network and are not about training reuse that cache."""
    from casroa.problems import build_problem, load_problem

    cache = tmp_path_factory.mktemp("learned-cache")
    data = Path(__file__).resolve().parent / "data"
    return build_problem(load_problem(data / "small_learned.toml"), cache_dir=cache, jobs=2), cache
