import casadi as ca
import numpy as np
import pytest

from casroa.errors import ModelError
from casroa.systems import (
    AdditiveTerm,
    ControlSystem,
    PayloadDragDisturbance,
    planar_quadrotor,
)

M, G = 0.486, 9.81


def disturbance_by_hand(x, u, trig, dm=0.1, Dr=(0.2, 0.4), Df=0.3):
    th = x[4]
    s, c = (np.sin(th), np.cos(th)) if trig == "exact" else (th - th**3 / 6, 1 - th**2 / 2)
    mT = M + dm
    T = u[0] + u[1]
    F = T * np.array([-s, c])
    Rm = np.array([[c, -s], [s, c]])
    bv = Rm.T @ np.array([x[1], x[3]])
    drag = np.diag(Dr) @ bv + Df * np.sign(bv) * bv**2
    return -F * dm / (M * mT) - Rm @ drag / mT


@pytest.mark.parametrize("trig", ["exact", "taylor3"])
def test_plant_is_model_plus_spec_disturbance(trig):
    model = planar_quadrotor(trig=trig)
    plant = model.add(PayloadDragDisturbance())
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=6) * [5, 3, 5, 3, 0.8, 1]
        u = rng.uniform(0, 5, size=2)
        extra = plant.evaluate(x, u) - model.evaluate(x, u)
        assert np.allclose(extra[[0, 2, 4, 5]], 0)
        assert np.allclose(extra[[1, 3]], disturbance_by_hand(x, u, trig), rtol=1e-12, atol=1e-14)
    assert plant.name == "planar_quadrotor + payload_drag" and model.terms == ()


def test_mass_term_turns_thrust_over_m_into_thrust_over_mT():
    plant = planar_quadrotor().add(PayloadDragDisturbance(dm=0.1, Dr=(0, 0), Df=0))
    xdot = plant.evaluate(np.zeros(6), [2.0, 2.0])
    assert xdot[3] == pytest.approx(4.0 / (M + 0.1) - G, rel=1e-12)


def test_taylor3_is_polynomial_exact_is_not():
    th = 0.5
    exact = planar_quadrotor(trig="exact").evaluate([0, 0, 0, 0, th, 0], [1, 1])
    taylor = planar_quadrotor(trig="taylor3").evaluate([0, 0, 0, 0, th, 0], [1, 1])
    assert exact[1] == pytest.approx(-2 / M * np.sin(th))
    assert taylor[1] == pytest.approx(-2 / M * (th - th**3 / 6))
    assert taylor[3] == pytest.approx(2 / M * (1 - th**2 / 2) - G)


def test_bad_models_are_refused():
    with pytest.raises(ModelError, match="trig must be one of"):
        planar_quadrotor(trig="taylor5")
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p")
    with pytest.raises(ModelError, match="depends on symbols \\['p'\\]"):
        ControlSystem(name="bad", state_names=("a", "b"), input_names=(), x=x, u=ca.SX(0, 1), rhs=x * p)
    with pytest.raises(ModelError, match="rhs must have shape \\(2, 1\\)"):
        ControlSystem(name="bad", state_names=("a", "b"), input_names=(), x=x, u=ca.SX(0, 1), rhs=x[0])

    class WrongShape(AdditiveTerm):
        name = "wrong"

        def expression(self, system):
            return ca.SX.zeros(3, 1)

    with pytest.raises(ModelError, match="term 'wrong' returned shape \\(3, 1\\)"):
        planar_quadrotor().add(WrongShape())
