import numpy as np
import pytest

from casroa.control import (
    LinearStateFeedback,
    close_loop,
    design_lqr,
    find_equilibrium,
    trim_input,
)
from casroa.errors import ModelError, SolverError
from casroa.systems import planar_quadrotor

K_PAPER = np.array([[-0.007, -0.076, 0.022, 0.125, 0.604, 0.243],
                    [0.007, 0.076, 0.022, 0.125, -0.604, -0.243]])
K_SPEC_UNROUNDED = np.array([-0.0071, -0.0766, 0.0224, 0.1260, 0.6045, 0.2434])


def test_lqr_gain_matches_paper_eq15(nominal_lqr):
    _, _, lqr = nominal_lqr
    # The paper prints K to 3 decimals (truncated, and 0.125 where 0.1260 is exact): 1e-3 covers it.
    assert np.max(np.abs(lqr.K - K_PAPER)) <= 1.0e-3 + 1e-6
    assert np.allclose(lqr.K[0], K_SPEC_UNROUNDED, atol=6e-5)
    assert np.allclose(lqr.K[1], -K_SPEC_UNROUNDED * [1, 1, -1, -1, 1, 1], atol=6e-5)
    assert np.all(lqr.poles.real < 0)
    # S solves the Riccati equation.
    A, B, Q, R, S = lqr.A, lqr.B, lqr.Q, lqr.R, lqr.S
    res = A.T @ S + S @ A - S @ B @ np.linalg.solve(R, B.T @ S) + Q
    assert np.max(np.abs(res)) < 1e-8 * np.max(np.abs(S))


def test_hover_trim_and_linearisation_are_the_papers(nominal_lqr):
    model, u_eq, lqr = nominal_lqr
    m, g, r, I = 0.486, 9.81, 0.25, 0.00383
    assert np.allclose(u_eq, [m * g / 2] * 2, rtol=1e-12)
    A_paper = np.zeros((6, 6))
    A_paper[0, 1] = A_paper[2, 3] = A_paper[4, 5] = 1
    A_paper[1, 4] = -g
    B_paper = np.zeros((6, 2))
    B_paper[3] = [1 / m, 1 / m]
    B_paper[5] = [r / I, -r / I]
    assert np.allclose(lqr.A, A_paper, atol=1e-12)
    assert np.allclose(lqr.B, B_paper, atol=1e-12)


def test_payload_equilibrium_sits_below_target(payload_loop, nominal_lqr):
    cl, eq = payload_loop
    _, _, lqr = nominal_lqr
    # Hover needs (m + dm) g of thrust; the LQR supplies the extra dm g from the y error alone.
    dm, g = 0.1, 9.81
    y_expected = -dm * g / (lqr.K[0, 2] + lqr.K[1, 2])
    assert eq.x_star[2] == pytest.approx(y_expected, rel=1e-9)
    assert eq.offset[2] == pytest.approx(-21.94, abs=0.01)
    assert np.allclose(np.delete(eq.x_star, 2), 0, atol=1e-9)
    assert eq.residual < 1e-10
    assert eq.stable


def test_saturation_is_applied():
    model = planar_quadrotor()
    ctrl = LinearStateFeedback(K=np.ones((2, 6)), u_eq=[1, 1], x_des=np.zeros(6), u_min=[0, 0], u_max=[2, 2])
    cl = close_loop(model, ctrl)
    u = np.asarray(cl.input_function()(np.full(6, 10.0))).ravel()
    assert np.allclose(u, [0, 0])


def test_errors_name_the_argument():
    with pytest.raises(ModelError, match=r"Q: expected \(6, 6\) or 6 diagonal entries"):
        design_lqr(np.zeros((6, 6)), np.ones((6, 2)), [1, 2, 3], [1, 1])
    with pytest.raises(ModelError, match="has no state 'z'"):
        trim_input(planar_quadrotor(), np.zeros(6), ["z", "omega"])
    with pytest.raises(SolverError, match="not stabilisable|no stabilising|not stable"):
        design_lqr(np.eye(2), np.zeros((2, 1)), [1, 1], [1])
    with pytest.raises(ModelError, match="x_des: expected 6 values"):
        find_equilibrium(close_loop(planar_quadrotor(), LinearStateFeedback(
            K=np.zeros((2, 6)), u_eq=[1, 1], x_des=np.zeros(6))), [0, 0])
