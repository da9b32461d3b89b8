"""A proof reused on an exact translate of its closed loop (casroa.certificates.translate)."""

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from casroa.certificates import Certificate, CertificateStatus
from casroa.certificates.certificate import QuadraticV
from casroa.certificates.translate import exact_translation, move_certificate, moved_level
from casroa.control import LinearStateFeedback, close_loop
from casroa.exact import rational
from casroa.systems.disturbances import PayloadDragDisturbance
from casroa.systems.planar_quadrotor import planar_quadrotor

ROOT = Path(__file__).resolve().parent.parent

K = np.array([[-0.0071, -0.0766, 0.0224, 0.1260, 0.6045, 0.2434],
              [0.0071, 0.0766, 0.0224, 0.1260, -0.6045, -0.2434]])


def _plant():
    return planar_quadrotor().add(PayloadDragDisturbance())


def _loop(plant, u_eq, K=K, x_des=np.zeros(6)):
    return close_loop(plant, LinearStateFeedback(K=K, u_eq=np.array(u_eq, dtype=float), x_des=x_des))


def test_two_trims_under_one_gain_are_an_exact_translate_in_the_states_the_plant_ignores():
    plant = _plant()
    a, b = _loop(plant, [2.38383, 2.38383]), _loop(plant, [2.87433, 2.87433])
    t = exact_translation(a, b, "a")
    assert t is not None and t.source == "a" and t.states == ("x", "y")
    # K d = u_b - u_a exactly, d only in x and y.
    assert all(d == 0 for i, d in enumerate(t.shift) if i not in (0, 2))
    for j in range(2):
        assert sum(rational(float(K[j, i])) * t.shift[i] for i in range(6)) == rational(2.87433) - rational(2.38383)
    # f_b(x) = f_a(x - d): the closed loops agree, to rounding, anywhere.
    d = np.array([float(v) for v in t.shift])
    fa, fb = a.function(), b.function()
    X = np.random.default_rng(0).uniform(-50, 50, size=(6, 40))
    assert np.allclose(np.asarray(fb(X)), np.asarray(fa(X - d[:, None])), rtol=1e-12, atol=1e-12)
    assert "x -" in t.describe(plant.state_names) or "y +" in t.describe(plant.state_names)


def test_no_translate_for_another_gain_another_plant_or_a_plant_that_sees_every_state():
    plant = _plant()
    a = _loop(plant, [2.38383, 2.38383])
    assert exact_translation(a, _loop(plant, [2.87433, 2.87433], K=K * (1 + 1e-15)), "a") is None
    assert exact_translation(a, _loop(_plant(), [2.87433, 2.87433]), "a") is None  # another plant object
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    from casroa.systems.base import ControlSystem

    spring = ControlSystem(name="spring", x=x, u=u, rhs=ca.vertcat(x[1], -x[0] - x[1] + u), state_names=("p", "v"),
                           input_names=("u",))
    Ks = np.array([[1.0, 2.0]])
    assert exact_translation(_loop(spring, [0.0], K=Ks, x_des=np.zeros(2)),
                             _loop(spring, [1.0], K=Ks, x_des=np.zeros(2)), "a") is None


def test_a_moved_level_keeps_the_stated_set_inside_the_moved_one_exactly():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    P = A @ A.T + 3 * np.eye(3)
    assert moved_level(2.5, P, [rational(0)] * 3) == 2.5
    delta = [rational(float(v)) for v in 1e-9 * rng.normal(size=3)]
    L = moved_level(2.5, P, delta)
    q = sum(delta[i] * rational(float(P[i, j])) * delta[j] for i in range(3) for j in range(3))
    # sqrt(L) + sqrt(q) <= sqrt(2.5): squared twice, exactly.
    s = rational(2.5) - rational(L) - q
    assert s >= 0 and s * s >= 4 * rational(L) * q
    assert L < 2.5 and 2.5 - L < 1e-7  # lowered by about 2 sqrt(2.5 q), not more
    assert moved_level(1e-20, P, [rational(1)] * 3) == 0.0  # moved further than the set is wide


def _two_trims():
    """The plant under one K with two trims: the plant, the second loop, the translation from the
    first, both equilibria and a Lyapunov matrix of the first's linearisation."""
    from scipy.linalg import solve_continuous_lyapunov

    from casroa.control import find_equilibrium

    plant = _plant()
    a, b = _loop(plant, [2.38383, 2.38383]), _loop(plant, [2.87433, 2.87433])
    ea, eb = find_equilibrium(a, np.zeros(6)), find_equilibrium(b, np.zeros(6))
    return plant, b, exact_translation(a, b, "a"), ea, eb, solve_continuous_lyapunov(ea.jacobian.T, -np.eye(6))


def test_a_moved_certificate_is_centred_on_the_new_equilibrium_and_cross_checked_there():
    plant, b, t, ea, eb, S = _two_trims()
    cert = Certificate(name="interval", V=QuadraticV(centre=ea.x_star, P=S), level=1e-4,
                       status=CertificateStatus.PROVEN, method="a proof", state_names=plant.state_names)
    moved = move_certificate(cert, t, b, eb.x_star, n_check_points=500, seed=0)
    assert moved.proven and moved.level <= cert.level and np.array_equal(moved.centre, eb.x_star)
    assert moved.method.startswith("the 'a' loop moved by") and moved.method.endswith("so its proof: a proof")
    assert moved.check.points == 500 and moved.check.violations == 0  # checked on b itself
    record = moved.details.summary()["moved_from"]
    assert record["variant"] == "a" and record["level_before"] == 1e-4 and record["invariant_states"] == ["x", "y"]
    # Stated about a point far from where the proof moves to: nothing is left of the set.
    wrong = move_certificate(cert, t, b, eb.x_star + np.array([0, 0.5, 0, 0, 0, 0]), n_check_points=500, seed=0)
    assert wrong.status is CertificateStatus.NO_LEVEL and not wrong.certified and "farther" in wrong.message
    centre, x_star = ea.x_star, eb.x_star
    failed = Certificate(name="interval", V=QuadraticV(centre=centre, P=S), level=0.0, status=CertificateStatus.NO_LEVEL,
                         message="no level", state_names=plant.state_names)
    assert not move_certificate(failed, t, b, x_star, n_check_points=500, seed=0).certified


def test_the_context_moves_only_plant_certificates_and_proves_again_what_a_move_loses():
    from types import SimpleNamespace

    from casroa.certificates import Certifies
    from casroa.estimators.base import EstimationContext

    plant, b, t, ea, eb, S = _two_trims()

    def ctx(cert, x_star):
        variant = SimpleNamespace(closed_loop=b, equilibrium=SimpleNamespace(x_star=x_star))
        return EstimationContext(problem=None, variant=variant, settings=None, simulator=None, translation=t,
                                 source_certificates={"interval": cert})

    cert = Certificate(name="interval", V=QuadraticV(centre=ea.x_star, P=S), level=1e-4,
                       status=CertificateStatus.PROVEN, method="a proof", state_names=plant.state_names)
    assert ctx(cert, eb.x_star).moved("interval", n_check_points=100, seed=0).proven
    assert ctx(cert, eb.x_star).moved("robust", n_check_points=100, seed=0) is None  # none of that name
    far = eb.x_star + np.array([0, 0.5, 0, 0, 0, 0])
    assert ctx(cert, far).moved("interval", n_check_points=100, seed=0) is None  # lost in the move: prove it
    learned = Certificate(name="interval", V=QuadraticV(centre=ea.x_star, P=S), level=1e-4,
                          status=CertificateStatus.PROVEN, certifies=Certifies.LEARNED_MODEL,
                          state_names=plant.state_names)
    assert ctx(learned, eb.x_star).moved("interval", n_check_points=100, seed=0) is None  # another loop's


def _translate_problem(tmp_path) -> Path:
    """The paper's plant under the nominal LQR and the oracle compensation (the same K, the plant's
    trim): the second loop is the first moved 21.9 m in y.  Interval certificates only (seconds)."""
    text = (ROOT / "problems" / "paper.toml").read_text()
    text = text[:text.index("[learning.data]")] + text[text.index("[compare]"):]
    text = (text.replace('name = "paper"', 'name = "translate"').replace("paper_table = true", "")
            .replace('controllers = ["nominal", "compensated", "redesigned", "oracle_redesigned"]',
                     'controllers = ["nominal", "oracle_compensated"]')
            .replace('run = ["rays", "sampling", "grid", "sos", "interval", "robust"]', 'run = ["interval"]')
            .replace('models = ["plant", "learned"]', 'models = ["plant"]')
            .replace('controllers = ["nominal", "compensated", "redesigned"]', 'controllers = []'))
    path = tmp_path / "translate.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_a_run_moves_the_proofs_of_a_translate_with_one_job_or_two(tmp_path):
    import casroa

    path = _translate_problem(tmp_path)
    one = casroa.run_problem(path, tmp_path / "one", jobs=1)
    assert set(one.problem.translations) == {"oracle_compensated"}
    casroa.run_problem(path, tmp_path / "two", jobs=2)
    blocks = [json.loads((tmp_path / d / "summary.json").read_text())["controllers"] for d in ("one", "two")]
    for b in blocks:
        nominal, moved = b["nominal"]["estimates"]["interval"], b["oracle_compensated"]["estimates"]["interval"]
        assert "moved_from" not in nominal and moved["moved_from"]["variant"] == "nominal"
        assert moved["status"] == "proven" and 0 <= nominal["level"] - moved["level"] < 1e-9 * nominal["level"]
        assert moved["certificate"]["V"]["shift"] == b["oracle_compensated"]["equilibrium"]["x_star"]
    assert blocks[0]["oracle_compensated"]["estimates"]["interval"]["level"] == \
        blocks[1]["oracle_compensated"]["estimates"]["interval"]["level"]
    assert "its interval certificates are that loop's proofs, moved" in (tmp_path / "two" / "table.md").read_text()
