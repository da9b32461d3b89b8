"""The 3-D quadrotor (issue 14): frames, the planar model as its x-z cut, the payload and drag
terms, the LQR's structure and the hover equilibrium under the payload."""

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from casroa.control import close_loop, find_equilibrium
from casroa.control.recipes import BUILTIN_RECIPES, DesignModels, design_controller
from casroa.errors import ModelError
from casroa.systems import (
    PayloadDragDisturbance,
    PayloadDragDisturbance3D,
    planar_quadrotor,
    quadrotor3d,
)
from casroa.systems.learned import SPATIAL, feature_map
from casroa.systems.rotation import euler_rates_matrix, rotation_zyx

M, G, DM = 0.486, 9.81, 0.1
STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
Q = np.array([1, 1, 10, 100, 100, 100, 10, 10, 10, 1000, 1000, 1000], dtype=float)
R = np.full(4, 1e4)
I = {n: i for i, n in enumerate(STATES)}


def _numeric(expr_fn, *args):
    syms = [ca.SX.sym(f"a{i}") for i in range(len(args))]
    return np.asarray(ca.Function("f", syms, [expr_fn(*syms)])(*args), dtype=float)


@pytest.mark.parametrize("angles", [(0.3, -0.2, 1.1), (-1.0, 0.7, -2.5), (0.0, 0.0, 0.0)])
def test_rotation_is_zyx_body_to_world(angles):
    phi, theta, psi = angles
    R_ = _numeric(lambda a, b, c: rotation_zyx(a, b, c, "exact"), phi, theta, psi)
    expected = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
    np.testing.assert_allclose(R_, expected, atol=1e-14)


def test_euler_rates_matrix_integrates_the_body_rates():
    # R(eta + W w dt) = R(eta) expm([w]x dt) to first order in dt: W is the map of body rates.
    eta = np.array([0.4, -0.3, 0.9])
    w = np.array([0.7, -1.1, 0.5])
    W = _numeric(lambda a, b: euler_rates_matrix(a, b, "exact"), eta[0], eta[1])
    dt = 1e-6
    R0 = Rotation.from_euler("ZYX", eta[::-1]).as_matrix()
    R1 = Rotation.from_euler("ZYX", (eta + W @ w * dt)[::-1]).as_matrix()
    skew = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    np.testing.assert_allclose((R1 - R0) / dt, R0 @ skew, atol=1e-5)


@pytest.mark.parametrize("trig", ["exact", "taylor3"])
def test_the_planar_model_is_the_x_z_cut(trig):
    """phi = psi = 0, y = vy = 0, rotors 2 and 4 off: the rows of x, z, theta and q are the planar
    model's with theta_planar = -theta and (u1, u2)_planar = (u1, u3), disturbance included."""
    rng = np.random.default_rng(1)
    q3 = quadrotor3d(trig=trig)
    pl = planar_quadrotor(trig=trig)
    q3d, pld = q3.add(PayloadDragDisturbance3D()), pl.add(PayloadDragDisturbance())
    for _ in range(5):
        x, vx, z, vz, th, q = rng.uniform(-1, 1, 6) * [50, 8, 50, 8, 0.8, 2]
        u1, u3 = rng.uniform(0.5, 4, 2)
        s3 = np.zeros(12)
        s3[[I["x"], I["z"], I["vx"], I["vz"], I["theta"], I["q"]]] = x, z, vx, vz, th, q
        for full, planar in ((q3, pl), (q3d, pld)):
            a = full.evaluate(s3, [u1, 0, u3, 0])
            b = planar.evaluate([x, vx, z, vz, -th, -q], [u1, u3])
            np.testing.assert_allclose(a[[I["x"], I["vx"], I["z"], I["vz"]]], b[[0, 1, 2, 3]], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(a[[I["theta"], I["q"]]], -b[[4, 5]], rtol=1e-12, atol=1e-12)
            assert a[I["y"]] == a[I["vy"]] == a[I["phi"]] == a[I["p"]] == 0


def test_body_rates_follow_the_torques_and_the_gyroscopic_term():
    s = quadrotor3d(trig="exact", Ixx=0.004, Iyy=0.005, Izz=0.008, kappa=0.02)
    x = np.zeros(12)
    x[[I["p"], I["q"], I["r"]]] = 0.3, -0.7, 1.1
    u = np.array([1.0, 1.5, 2.0, 0.5])
    d = s.evaluate(x, u)
    J = np.array([0.004, 0.005, 0.008])
    w = x[9:]
    tau = np.array([0.25 * (u[1] - u[3]), 0.25 * (u[2] - u[0]), 0.02 * (u[0] - u[1] + u[2] - u[3])])
    np.testing.assert_allclose(d[9:], (tau - np.cross(w, J * w)) / J, rtol=1e-12)
    # thrust along the body z axis: at hover attitude it only lifts
    np.testing.assert_allclose(d[3:6], [0, 0, u.sum() / M - G], rtol=1e-12)


def test_payload_turns_thrust_over_m_into_thrust_over_m_plus_payload():
    s = quadrotor3d(trig="exact").add(PayloadDragDisturbance3D(dm=DM, Dr=(0, 0, 0), Df=0))
    x = np.zeros(12)
    x[[I["phi"], I["theta"], I["psi"]]] = 0.2, -0.4, 0.7
    u = np.full(4, 1.3)
    Rm = Rotation.from_euler("ZYX", [0.7, -0.4, 0.2]).as_matrix()
    np.testing.assert_allclose(s.evaluate(x, u)[3:6], Rm[:, 2] * u.sum() / (M + DM) - [0, 0, G], rtol=1e-12)


def test_drag_is_a_body_frame_force_rotated_to_the_world():
    term = PayloadDragDisturbance3D(dm=0.0, Dr=(0.2, 0.3, 0.4), Df=(0.1, 0.2, 0.3))
    s = quadrotor3d(trig="exact")
    plant = s.add(term)
    x = np.zeros(12)
    x[[I["vx"], I["vy"], I["vz"], I["phi"], I["theta"], I["psi"]]] = 3.0, -2.0, 1.0, 0.3, 0.5, -1.2
    u = np.full(4, 1.0)
    Rm = Rotation.from_euler("ZYX", [-1.2, 0.5, 0.3]).as_matrix()
    bv = Rm.T @ x[3:6]
    drag = np.array([0.2, 0.3, 0.4]) * bv + np.array([0.1, 0.2, 0.3]) * bv * np.abs(bv)
    np.testing.assert_allclose(plant.evaluate(x, u)[3:6] - s.evaluate(x, u)[3:6], -Rm @ drag / M, rtol=1e-12)


def test_bad_parameters_are_refused():
    with pytest.raises(ModelError, match="Izz"):
        quadrotor3d(Izz=0)
    with pytest.raises(ModelError, match="Dr must have 3"):
        PayloadDragDisturbance3D(Dr=(0.2, 0.4))
    with pytest.raises(ModelError, match="3-D quadrotor"):
        planar_quadrotor().add(PayloadDragDisturbance3D())
    with pytest.raises(ModelError, match=r"payload_drag_3d: the drag coefficients Dr must be >= 0"):
        quadrotor3d().add(PayloadDragDisturbance3D(Dr=(0.2, -0.2, 0.4)))
    with pytest.raises(ModelError, match=r"payload_drag_3d: the drag coefficients Df must be >= 0"):
        quadrotor3d().add(PayloadDragDisturbance3D(Df=-0.3))
    with pytest.raises(ModelError, match=r"payload_drag_3d: m \+ dm must be > 0"):
        quadrotor3d().add(PayloadDragDisturbance3D(dm=-0.5))


def test_features_are_body_velocity_attitude_and_thrusts():
    s = quadrotor3d(trig="exact")
    assert feature_map(s) is SPATIAL and feature_map(planar_quadrotor()) is not SPATIAL
    f = ca.Function("feat", [s.x, s.u], [SPATIAL.build(s)])
    x = np.zeros(12)
    x[3:9] = 1.0, 2.0, -0.5, 0.1, -0.2, 0.3
    u = [1, 2, 3, 4]
    Rm = Rotation.from_euler("ZYX", [0.3, -0.2, 0.1]).as_matrix()
    np.testing.assert_allclose(np.asarray(f(x, u)).ravel(), [*(Rm.T @ x[3:6]), 0.1, -0.2, 0.3, *u], rtol=1e-12)


@pytest.fixture(scope="module")
def nominal_design():
    model = quadrotor3d(trig="exact")
    plant = model.add(PayloadDragDisturbance3D(dm=DM))
    models = DesignModels(nominal=model, plant=plant, learned=None, x_des=np.zeros(12), Q=Q, R=R,
                          trim_rows=("vz", "p", "q", "r"), trim_guess=np.ones(4))
    return models, design_controller(models, BUILTIN_RECIPES["nominal"])


def test_lqr_gains_have_the_airframe_symmetry(nominal_design):
    """"+" layout, Ixx = Iyy: the hover linearisation splits into x-pitch (rotors 1, 3), y-roll
    (rotors 2, 4), height (all four alike) and yaw (alternating); the 90-degree turn maps the
    x-pitch gains onto the y-roll ones; and each lateral axis is the planar problem of the paper."""
    _, design = nominal_design
    K = design.lqr.K
    tol = 1e-9 * np.abs(K).max()
    x_axis = [I[n] for n in ("x", "vx", "theta", "q")]
    y_axis = [I[n] for n in ("y", "vy", "phi", "p")]
    for rotor, (own, other) in enumerate([(x_axis, y_axis), (y_axis, x_axis)] * 2):
        assert np.abs(K[rotor, other]).max() < tol  # a rotor on the x arm does not act on y or roll
    np.testing.assert_allclose(K[0, x_axis], -K[2, x_axis], atol=tol)
    np.testing.assert_allclose(K[1, y_axis], -K[3, y_axis], atol=tol)
    # The 90-degree turn about z (x -> y, pitch -> -roll): rotor 2's roll gains are rotor 1's pitch gains.
    np.testing.assert_allclose(K[1, y_axis], K[0, x_axis] * [1, 1, -1, -1], atol=tol)
    for col in ("z", "vz"):
        np.testing.assert_allclose(K[:, I[col]], K[0, I[col]], atol=tol)
        assert K[0, I[col]] > 0
    for col in ("psi", "r"):
        np.testing.assert_allclose(K[:, I[col]], K[0, I[col]] * np.array([1, -1, 1, -1]), atol=tol)
    # The paper's eq. 15 (SPEC.md): x, vx, theta, omega of the planar LQR, theta_planar = -theta.
    np.testing.assert_allclose(K[0, x_axis], [-0.0071, -0.0766, -0.6045, -0.2434], atol=6e-5)
    # Hover: m g / 4 per rotor.
    np.testing.assert_allclose(design.u_eq, M * G / 4, rtol=1e-12)


def test_hover_equilibrium_under_the_payload_is_found_and_stable(nominal_design):
    models, design = nominal_design
    eq = find_equilibrium(close_loop(models.plant, design.controller), np.zeros(12))
    assert eq.stable and eq.residual < 1e-10
    # No integral action: the quadrotor sags until the height gain makes up the payload's weight,
    # 4 K_z |z*| = dm g; nothing else moves.
    kz = design.lqr.K[0, I["z"]]
    assert eq.offset[I["z"]] == pytest.approx(-DM * G / (4 * kz), rel=1e-9)
    assert np.abs(np.delete(eq.offset, I["z"])).max() < 1e-9
    assert eq.poles.real.max() < -0.05


def test_dithered_data_probe_each_thrust_and_reduce_to_the_simulator_without_dither():
    from pathlib import Path

    from casroa.learning.dataset import _dithered_period, _dithered_run
    from casroa.problems import build_problem, load_problem
    from casroa.simulate.trajectory import simulate_trajectory

    problem = build_problem(load_problem(Path(__file__).resolve().parents[1] / "problems" /
                                         "planar_quadrotor_payload.toml"))
    v = problem.main
    sim = problem.spec.simulation
    k = v.closed_loop.input_function()
    period = _dithered_period(v.closed_loop, sim.dt, 10)
    x0 = v.equilibrium.x_star + np.array([40.0, 0, -30.0, 0, 0, 0])
    X, U = _dithered_run(period, k, x0, 300, 0.3, 1e4, np.random.default_rng(0))
    assert X.shape == (300, 6) and U.shape == (2, 300)
    d = U - np.asarray(k.map(300)(X.T))
    assert abs(d.std() - 0.3) < 0.03 and abs(d.mean()) < 0.03
    assert abs(np.corrcoef(d[0], d[1])[0, 1]) < 0.15  # the rotors are probed independently
    np.testing.assert_allclose(X[1], np.asarray(period(X[0], d[:, 0])).ravel(), rtol=1e-13)
    # Without dither it is the simulator's own trajectory, sampled every 10 steps.
    X0, U0 = _dithered_run(period, k, x0, 50, 0.0, 1e4, np.random.default_rng(0))
    _, ref = simulate_trajectory(v.closed_loop, x0, sim, v.converged_set)
    np.testing.assert_allclose(X0, ref[::10][:50], rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_a_network_on_the_3d_features_is_one_casadi_expression(tmp_path):
    from pathlib import Path

    from casroa.learning.dataset import DatasetSettings, collect_dataset
    from casroa.nn.train import TrainingSettings, train_mlp
    from casroa.problems import build_problem, load_problem
    from casroa.systems.learned import LearnedDisturbance

    problem = build_problem(load_problem(Path(__file__).resolve().parent / "data" / "small_quadrotor3d.toml"))
    v = problem.main
    box = [[-100, 100]] * 3 + [[-2, 2]] * 3 + [[-0.2, 0.2]] * 3 + [[-0.3, 0.3]] * 3
    data = collect_dataset(v.closed_loop, problem.model, v.simulator(problem.spec.simulation), v.slice,
                           DatasetSettings(n_trajectories=3, sample_period=0.5, domain=box, input_dither_std=0.3))
    assert data.feature_names == SPATIAL.names and data.label_names == ("vx", "vy", "vz")
    assert data.features.shape[1] == 10 and data.labels.shape[1] == 3
    assert data.provenance["settings"]["input_dither_std"] == 0.3
    net = train_mlp(data.features, data.labels, TrainingSettings(hidden=(8,), epochs=2),
                    input_names=data.feature_names, output_names=data.label_names).mlp
    learned = problem.model.add(LearnedDisturbance(mlp=net))
    x = np.zeros(12)
    x[3:9] = 1.0, -2.0, 0.5, 0.1, -0.2, 0.3
    u = np.array([1.0, 1.2, 1.4, 1.1])
    feats = np.asarray(ca.Function("f", [learned.x, learned.u], [SPATIAL.build(learned)])(x, u)).ravel()
    diff = learned.evaluate(x, u) - problem.model.evaluate(x, u)
    np.testing.assert_allclose(diff[3:6], net.forward(feats[None, :])[0], rtol=1e-12, atol=1e-12)
    assert np.abs(np.delete(diff, [3, 4, 5])).max() == 0
    with pytest.raises(ModelError, match="needs 5"):
        planar_quadrotor().add(LearnedDisturbance(mlp=net))


def test_the_shipped_3d_problem_reads_and_a_bad_dither_names_its_key(tmp_path):
    from pathlib import Path

    from casroa.errors import ProblemFileError
    from casroa.problems import load_problem

    path = Path(__file__).resolve().parents[1] / "problems" / "quadrotor3d.toml"
    spec = load_problem(path)
    assert [s.states for s in spec.more_slices] == [("x", "z"), ("phi", "theta")]
    rays = [s.settings["rays"] for s in spec.more_slices]
    assert rays[1].max_radius == 3.0 and rays[0].max_radius == 400.0
    assert spec.learning.data.input_dither_std > 0 and len(spec.learning.data.domain) == 12
    bad = tmp_path / "q.toml"
    bad.write_text(path.read_text().replace("input_dither_std = 0.3", "input_dither_std = -0.3"))
    with pytest.raises(ProblemFileError) as info:
        load_problem(bad)
    assert info.value.key == "learning.data.input_dither_std"
