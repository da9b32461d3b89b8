"""Validated integration of cells (casroa.interval.flow, casroa.roa.validated): enclosures that hold,
certified cells that never leave the true ROA, and a planted unsound step that the estimator's own
check catches."""

import json

import casadi as ca
import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import scipy.linalg

from casroa import cli
from casroa.errors import InvalidSetting, ProblemFileError
from casroa.estimators import ESTIMATORS
from casroa.interval.flow import FlowSettings, LohnerSets, QuadraticTarget, UnsupportedFlow, ValidatedFlow, _mr_product
from casroa.problems import build_problem, load_problem
from casroa.roa.validated import CERTIFIED, ValidatedSettings
from casroa.run import estimate

PROBLEM = """
[problem]
name = "{name}"
seed = 0

[model]
states = ["x1", "x2"]
equations = [{equations}]

[controller]
kind = "none"

[simulation]
dt = 0.01
horizon = 40.0
divergence_bound = 100.0

[slice]
states = ["x1", "x2"]

[estimators]
run = ["validated"]

[estimators.validated]
half_width = {half_width}
initial_cells = 8
max_depth = 3
horizon = 20.0
check_points = 8
"""

# Per coordinate x' = -x + x^3: the ROA of 0 is the open unit box (every point with a |x_i| >= 1
# stays there or leaves to infinity).
CUBIC = '"-x1 + x1**3", "-x2 + x2**3"'
# x1' = -x1 (x1 - 1)(x1 - 2): a second attractor at x1 = 2, the ROA of 0 is x1 < 1.
TWO_ATTRACTORS = '"-x1*(x1 - 1)*(x1 - 2)", "-x2"'


def _problem(tmp_path, equations: str, half_width: float = 1.25, name: str = "cells", extra: str = "",
             max_depth: int = 3):
    path = tmp_path / f"{name}.toml"
    text = PROBLEM.format(name=name, equations=equations, half_width=half_width)
    path.write_text(text.replace("max_depth = 3", f"max_depth = {max_depth}") + extra + "\n")
    return build_problem(load_problem(path))


def _cells(tmp_path, equations, **kw):
    problem = _problem(tmp_path, equations, **kw)
    (result,) = estimate(problem, "validated")
    return result


def test_certified_cells_stay_inside_the_open_unit_box_and_cover_most_of_it(tmp_path):
    result = _cells(tmp_path, CUBIC)
    cert = result.cells[result.cells[:, 3] == CERTIFIED]
    assert cert.shape[0] > 0 and result.check_failures == 0 and result.check_points == 8 * cert.shape[0]
    # No certified cell reaches the true ROA's boundary |x_i| = 1 ...
    assert (cert[:, 0] >= -1).all() and (cert[:, 1] >= -1).all()
    assert (cert[:, 0] + cert[:, 2] <= 1).all() and (cert[:, 1] + cert[:, 2] <= 1).all()
    # ... yet most of the box is proven (cells of 0.3125 down to 0.039 near its edge).
    assert result.area > 0.75 * 4.0
    s = result.summary()
    json.dumps(s, allow_nan=False)  # strict JSON
    assert s["n_certified"] == cert.shape[0] and s["proven_outside"] is None


def test_a_second_attractor_is_never_certified(tmp_path):
    result = _cells(tmp_path, TWO_ATTRACTORS, half_width=3.0)
    cert = result.cells[result.cells[:, 3] == CERTIFIED]
    assert cert.shape[0] > 0 and result.check_failures == 0
    assert (cert[:, 0] + cert[:, 2] <= 1).all()  # x1 < 1 is the ROA of 0
    assert (result.cells[:, 0] >= 1.5).any()  # cells about x1 = 2 were looked at, and none certified


def test_a_planted_unsound_step_is_caught_by_the_cells_own_check(tmp_path, monkeypatch):
    honest = ValidatedFlow.step

    def shrunk(self, sets, h):  # an enclosure shrunk by a factor: no longer a proof
        new, ok = honest(self, sets, h)
        return LohnerSets(c=new.c, A=new.A * 0.8, Q=new.Q, rho=new.rho * 0.8), ok

    monkeypatch.setattr(ValidatedFlow, "step", shrunk)
    # Unscreened: cells across the ROA's boundary are integrated too (the box is convex, so a cell whose
    # corners all converge lies in it, and screened cells could not show the broken step).
    (result,) = estimate(_problem(tmp_path, CUBIC, half_width=2.2, extra="screen = false", max_depth=1), "validated")
    cert = result.cells[result.cells[:, 3] == CERTIFIED]
    outside = (cert[:, 0] + cert[:, 2] > 1) | (cert[:, 1] + cert[:, 2] > 1) | (cert[:, 0] < -1) | (cert[:, 1] < -1)
    assert outside.any()  # the broken step certifies what is not in the ROA ...
    assert result.check_failures > 0  # ... and the simulated points in those cells say so
    assert result.certificate.status == "contradicted" and not result.certificate.certified  # the volume skips it
    assert "did not converge" in ESTIMATORS["validated"].notes(
        result.summary(), {"estimates": {}})[0]


def _flow_and_box(rhs, x, P, centre, half, **settings):
    flow = ValidatedFlow(rhs, x, P, FlowSettings(**settings))
    sets = LohnerSets.boxes(np.array([centre], dtype=float), np.array([half], dtype=float), (0, 1), generators=6)
    return flow, sets


def _scale(sets: LohnerSets, X) -> float:
    """The least ``s`` with every row of ``X`` in ``c + s (A [-1, 1]^m + Q [-rho, rho])`` (a linear
    program per point): at most 1 where the set encloses them, near 1 where it is also tight."""
    c, A, Q, rho = sets.c[0], sets.A[0], sets.Q[0], sets.rho[0]
    n, m = A.shape
    worst = 0.0
    for x in X:  # variables u (m), v (n), s: x - c = A u + Q v, |u| <= s, |v| <= s rho
        eq = np.hstack([A, Q, np.zeros((n, 1))])
        ub = np.vstack([np.hstack([np.eye(m), np.zeros((m, n)), -np.ones((m, 1))]),
                        np.hstack([-np.eye(m), np.zeros((m, n)), -np.ones((m, 1))]),
                        np.hstack([np.zeros((n, m)), np.eye(n), -rho[:, None]]),
                        np.hstack([np.zeros((n, m)), -np.eye(n), -rho[:, None]])])
        res = scipy.optimize.linprog(np.r_[np.zeros(m + n), 1.0], A_ub=ub, b_ub=np.zeros(2 * (m + n)), A_eq=eq,
                                     b_eq=x - c, bounds=[(None, None)] * (m + n) + [(0, None)], method="highs")
        assert res.status == 0
        worst = max(worst, res.x[-1])
    return worst


def test_a_linear_flow_is_followed_exactly_and_encloses_every_solution():
    A = np.array([[-0.5, 2.0], [-2.0, -0.5]])  # a stable focus: boxes would wrap, the Lohner set does not
    x = ca.SX.sym("x", 2)
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))
    flow, sets = _flow_and_box(ca.mtimes(ca.DM(A), x), x, P, [1.0, 0.5], [0.05, 0.02])
    rng = np.random.default_rng(0)
    X0 = sets.c[0] + (rng.random((40, 2)) * 2 - 1) * [0.05, 0.02]
    X0 = np.vstack([X0, sets.c[0] + np.array([[s1 * 0.05, s2 * 0.02] for s1 in (-1, 1) for s2 in (-1, 1)])])
    t, h = 0.0, 0.1
    for k in range(60):
        sets, ok = flow.step(sets, np.array([h]))
        assert ok[0]
        t += h
        if k % 10 == 9:
            filled = _scale(sets, X0 @ scipy.linalg.expm(A * t).T)
            assert 0.99 < filled <= 1.0, (t, filled)  # enclosed, and tightly
    # The linear part is the flow's own, to the series' order (h^5 / 5! per step); the remainder holds
    # that and the rounding: no wrapping (a box about the rotating set would have grown ~e^(2t) here).
    exact = scipy.linalg.expm(A * t) @ np.diag([0.05, 0.02])
    assert np.allclose(sets.A[0][:, :2], exact, rtol=1e-4, atol=0)
    lin, rem = sets.radii(P)
    assert rem[0] < 1e-2 * lin[0]


@pytest.mark.parametrize("kind", ["smooth", "kinks"])
def test_nonlinear_flows_enclose_every_sampled_solution(kind):
    x = ca.SX.sym("x", 2)
    if kind == "smooth":  # the reversed Van der Pol oscillator
        rhs = ca.vertcat(-x[1], x[0] + (x[0] ** 2 - 1) * x[1])
    else:  # |v| drag and a saturated feedback: Lipschitz, with kinks (the first-order step)
        rhs = ca.vertcat(x[1], -ca.fmin(ca.fmax(x[0] + x[1], -0.6), 0.6) - 0.3 * ca.fabs(x[1]) * x[1])
    P = np.eye(2)
    d = 0.1  # a cell large enough for the step's nonlinear terms to matter
    centre = [0.8, -0.4] if kind == "smooth" else [0.8, 0.0]  # the second about the |x2| kink
    flow, sets = _flow_and_box(rhs, x, P, centre, [d, d], step=0.05)
    assert flow.smooth is (kind == "smooth")
    if kind == "kinks":  # first order across the kink, the series' order away from it
        assert not flow.kink_free(sets.c - d, sets.c + d)[0]
        assert flow.kink_free(sets.c - d + [0, 0.3], sets.c + d + [0, 0.3])[0]
    fun = ca.Function("f", [x], [rhs])
    rng = np.random.default_rng(1)
    X0 = sets.c[0] + (rng.random((40, 2)) * 2 - 1) * d
    X0 = np.vstack([X0, sets.c[0] + np.array([[s1, s2] for s1 in (-d, d) for s2 in (-d, d)])])  # the corners
    t, h, done, filled = 0.0, 0.05, 0, []
    while done < 10:
        new, ok = flow.step(sets, np.array([h]))
        if not ok[0]:  # no a priori enclosure for this step: a shorter one (as integrate does)
            h /= 2
            assert h > 1e-4
            continue
        sets, t, done = new, t + h, done + 1
        if done % 2 == 0:
            X = np.array([scipy.integrate.solve_ivp(lambda _, z: np.array(fun(z)).ravel(), (0, t), z0, rtol=1e-11,
                                                    atol=1e-12).y[:, -1] for z0 in X0])
            filled.append(_scale(sets, X))
    # Every solution inside; and tight enough at first that a step missing its nonlinear term (or,
    # smooth, a remainder shrunk by 30 %) would put the corners outside (both tried: 1.002-1.09).
    assert max(filled) <= 1.0 and filled[0] > 0.95, filled


def test_a_step_across_a_kink_bounds_the_flow_jacobian_by_picard_iterates():
    """A stiff loop (h L = 0.5) whose |x2| drag keeps the cell on its kink: the first Picard iterate's radius,
    h |J| (e^(hL) - 1), boxes about (hL)^2 of the cell per step into the remainder; three iterates
    leave (hL)^4 / 6.  Every sampled solution stays inside, and the remainder is far below the one
    the first iterate alone gives."""
    x = ca.SX.sym("x", 2)
    rhs = ca.vertcat(x[1], -40 * x[0] - 12 * x[1] - 0.3 * ca.fabs(x[1]) * x[1])
    fun = ca.Function("f", [x], [rhs])
    rems = {}
    for picard in (True, False):
        flow, sets = _flow_and_box(rhs, x, np.eye(2), [0.0, 0.0], [0.05, 0.05], step=0.01)
        if not picard:  # the first iterate alone, I + h [J](B) [V~]
            def first(Jm, Jr, Vm, Vr, h):
                Pm, Pr = _mr_product(Jm, Jr, Vm, Vr)
                hb = h[:, None, None]
                return np.eye(2) + hb * Pm, hb * Pr * (1 + 1e-12)
            flow._picard_jacobian = first
        X0 = sets.c[0] + np.random.default_rng(3).uniform(-0.05, 0.05, (30, 2))
        for _ in range(8):
            sets, ok = flow.step(sets, np.array([0.01]))
            assert ok[0] and not flow.kink_free(sets.c - sets.half_widths(), sets.c + sets.half_widths())[0]
        X = np.array([scipy.integrate.solve_ivp(lambda _, z: np.array(fun(z)).ravel(), (0, 0.08), z0, rtol=1e-11,
                                                atol=1e-12).y[:, -1] for z0 in X0])
        assert _scale(sets, X) <= 1.0
        rems[picard] = sets.radii(np.eye(2))[1][0]
    assert rems[True] < 0.01 * rems[False], rems  # 0.002 against 10 here


def _thin_set_loop(side: float = 0.01):
    """Three states whose nonlinearity sees only ``x1 + x2 + x3``, and a thin set along which that sum
    does not change: its box lets the sum range over +-4 side, the set itself not at all."""
    x = ca.SX.sym("x", 3)
    rhs = ca.vertcat(x[1], x[2], -2 * x[0] - 3 * x[1] - 2 * x[2] - 0.5 * ca.sin(x[0] + x[1] + x[2]))
    A = np.zeros((1, 3, 8))
    A[0, :, 0], A[0, :, 1] = [side, -side, 0.0], [0.0, side, -side]
    sets = LohnerSets(c=np.array([[0.3, 0.2, -0.1]]), A=A, Q=np.eye(3)[None].copy(), rho=np.zeros((1, 3)))
    return x, rhs, sets


def test_the_jacobian_over_a_thin_set_keeps_how_its_states_move_together():
    x, rhs, sets = _thin_set_loop()
    flow = ValidatedFlow(rhs, x, np.eye(3))
    w = sets.half_widths()
    lo, hi = sets.c - w, sets.c + w
    box_m, box_r = flow._matrix(flow.jac, lo, hi)
    mid, rad = flow._jacobian_over_set(sets.c, sets.A, sets.Q, sets.rho, lo, hi)
    # The box's first-order wrapping gone from the nonlinear row: what is left is second order.
    assert rad[0, 2].max() < 0.15 * box_r[0, 2].max(), (rad[0, 2], box_r[0, 2])
    J = ca.Function("J", [x], [ca.jacobian(rhs, x)])
    u = np.random.default_rng(0).uniform(-1, 1, (200, 2))
    for z in sets.c[0] + u @ sets.A[0, :, :2].T:  # sound: every Jacobian of the set inside
        assert (np.abs(np.array(J(z)) - mid[0]) <= rad[0]).all()


def test_the_centred_jacobian_keeps_a_thin_sets_remainder_small_and_encloses_its_solutions():
    x, rhs, sets = _thin_set_loop()
    fun = ca.Function("f", [x], [rhs])
    u = np.random.default_rng(2).uniform(-1, 1, (30, 2))
    X0 = sets.c[0] + np.vstack([u, [[1, 1], [1, -1], [-1, 1], [-1, -1]]]) @ sets.A[0, :, :2].T
    remainders = []
    for centred in (True, False):
        flow = ValidatedFlow(rhs, x, np.eye(3), FlowSettings(step=0.05))
        if not centred:
            flow.hess = None  # the plain enclosure over the set's box
        s = sets.take([0])
        for _ in range(20):
            s, ok = flow.step(s, np.array([0.05]))
            assert ok[0]
        if centred:
            X = np.array([scipy.integrate.solve_ivp(lambda _, z: np.array(fun(z)).ravel(), (0, 1.0), z0, rtol=1e-11,
                                                    atol=1e-12).y[:, -1] for z0 in X0])
            assert _scale(s, X) <= 1.0
        remainders.append(s.radii(np.eye(3))[1][0])
    assert remainders[0] < 0.7 * remainders[1], remainders  # 0.49: half of it was the wrapping


def test_targets_hold_only_sets_inside_them():
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    target = QuadraticTarget(name="t", centre=np.zeros(2), P=P, level=1.0)
    near = LohnerSets.boxes(np.array([[0.2, 0.1]]), np.array([[0.05, 0.05]]), (0, 1))
    far = LohnerSets.boxes(np.array([[0.6, 0.0]]), np.array([[0.2, 0.2]]), (0, 1))
    assert target.holds(near)[0] and not target.holds(far)[0]
    # a sampled corner of the far box is outside, so no test may accept it
    corner = np.array([0.8, 0.2])
    assert corner @ P @ corner > 1.0


def test_discontinuous_loops_and_bad_settings_are_refused(tmp_path):
    x = ca.SX.sym("x", 2)
    with pytest.raises(UnsupportedFlow, match="discontinuous"):
        ValidatedFlow(ca.vertcat(-ca.sign(x[0]), -x[1]), x, np.eye(2))
    with pytest.raises(InvalidSetting, match="max_depth"):
        ValidatedSettings(max_depth=-1)
    with pytest.raises(InvalidSetting, match="min_step"):
        ValidatedSettings(step=0.01, min_step=0.1)
    path = tmp_path / "bad.toml"
    path.write_text(PROBLEM.format(name="bad", equations=CUBIC, half_width=1.0).replace("max_depth = 3",
                                                                                       "max_depth = 3\norder = 0"))
    with pytest.raises(ProblemFileError, match="estimators.validated.order"):
        load_problem(path)


def test_the_estimator_runs_from_the_cli_and_draws_its_cells(tmp_path):
    path = tmp_path / "cubic.toml"
    path.write_text(PROBLEM.format(name="cubic", equations=CUBIC, half_width=1.25).replace(
        'run = ["validated"]', 'run = ["rays", "validated"]'))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    v = summary["estimates"]["validated"]
    assert v["n_certified"] > 0 and v["check_failures"] == 0
    assert len(v["cells"]["rows"]) == v["n_certified"] and v["cells"]["columns"][:3] == ["x_lo", "y_lo", "size"]
    assert sum(r[2] ** 2 for r in v["cells"]["rows"]) == pytest.approx(v["area_certified"])
    assert sum(v["n_cells_by_state"].values()) == v["n_cells"]
    table = (tmp_path / "out" / "table.md").read_text()
    assert "validated: certified area" in table and "% of the rays area" in table
    assert (tmp_path / "out" / "roa.png").stat().st_size > 10_000


@pytest.mark.slow
def test_cells_do_not_depend_on_the_backend_or_the_batches(tmp_path):
    problem = _problem(tmp_path, CUBIC)
    (one,) = estimate(problem, "validated", jobs=1)
    (two,) = estimate(problem, "validated", jobs=2)  # the simulations on two threads, the cells in two forked processes
    small = _problem(tmp_path, CUBIC, name="small", extra="batch = 7")
    (batched,) = estimate(small, "validated", jobs=2)
    assert np.array_equal(one.cells, two.cells) and np.array_equal(one.cells, batched.cells)
    assert one.flow_steps == two.flow_steps == batched.flow_steps


def test_certified_cells_of_a_two_state_loop_are_a_certificate_the_volume_estimator_measures(tmp_path):
    path = tmp_path / "cubic.toml"
    path.write_text(PROBLEM.format(name="cubic", equations=CUBIC, half_width=1.25).replace(
        'run = ["validated"]', 'run = ["validated", "volume"]')
        + "\n[estimators.volume]\ndomain = [[-1.25, 1.25], [-1.25, 1.25]]\nn_samples = 4000\n")
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    area = summary["estimates"]["validated"]["area_certified"]
    measured = summary["estimates"]["volume"]["certificates"]["validated"]
    assert measured["proven"] and measured["samples_inside_not_converged"] == 0
    # The samples inside the cells are their area's share of the domain (6.25), to sampling error.
    assert measured["fraction_of_domain"] == pytest.approx(area / 6.25, abs=0.03)
    assert "| validated |" in (tmp_path / "out" / "table.md").read_text()


def test_a_union_of_cells_holds_exactly_the_points_of_its_float_boxes():
    from casroa.certificates.cell_union import CellUnionV

    origin, h = np.array([-1.0, 0.1]), 0.1
    V = CellUnionV(centre=np.zeros(2), indices=(0, 1), origin=origin, h=h,
                   corners=np.array([[0, 0], [4, 0], [4, 2], [8, 8]]), sizes=np.array([4, 2, 2, 1]))
    lo, hi = V.lo, V.hi
    # The corners are the floats the integration proved: origin + lattice * h, computed as it does.
    lattice = np.array([[0, 0, 4], [4, 0, 2], [4, 2, 2], [8, 8, 1]], dtype=float)
    assert np.array_equal(lo, origin + lattice[:, :2] * h) and np.array_equal(hi, lo + lattice[:, 2:3] * h)
    inside = np.vstack([lo, hi, 0.5 * (lo + hi)])
    below = np.nextafter(lo, -np.inf)  # a float past each cell's lower corner, where no cell holds it
    assert (V.values(inside) <= 1).all()
    assert V.cell_of(below[[0, 3]]).tolist() == [-1, -1]
    assert not (V.values([[origin[0] + 6.5 * h, origin[1] + 6.5 * h], [np.nan, 0.0], [0.0, np.inf], [1e300, 0.0]])
                <= 1).any()
    rng = np.random.default_rng(1)
    X = rng.uniform([-1.05, 0.05], [0.0, 1.05], (20_000, 2))  # every cell and the gaps between them
    # ... and points on every cell's edges (corners included), with the floats on both sides of them.
    t = np.linspace(0, 1, 5)
    edges = np.array([p for k in range(4) for s_ in t for p in (
        (lo[k, 0], lo[k, 1] + s_ * (hi[k, 1] - lo[k, 1])), (hi[k, 0], lo[k, 1] + s_ * (hi[k, 1] - lo[k, 1])),
        (lo[k, 0] + s_ * (hi[k, 0] - lo[k, 0]), lo[k, 1]), (lo[k, 0] + s_ * (hi[k, 0] - lo[k, 0]), hi[k, 1]))])
    X = np.vstack([X, edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)])
    brute = np.any(np.all((X[:, None, :] >= lo) & (X[:, None, :] <= hi), axis=2), axis=1)
    held = V.cell_of(X)
    assert np.array_equal(held >= 0, brute) and len(set(held[held >= 0].tolist())) == 4
    assert V.volume(1.0) == pytest.approx((16 + 4 + 4 + 1) * h * h)
    with pytest.raises(ValueError, match="do not span"):
        CellUnionV(centre=np.zeros(3), indices=(0, 1), origin=origin, h=h, corners=V.corners, sizes=V.sizes)


def test_cells_that_entered_a_contradicted_set_are_not_counted_and_a_clock_is_passed_on(tmp_path):
    from dataclasses import replace

    from casroa.certificates.certificate import Certificate, CertificateStatus
    from casroa.report.bench import _proven
    from casroa.roa.slice import Slice2D

    measured = {"lyapunov": {"proven": True, "samples_inside_not_converged": 2},
                "validated": {"proven": True, "samples_inside_not_converged": 0}}
    summary = {"estimates": {"volume": {"certificates": measured}, "validated": {"entered": {"lyapunov": 5}}}}
    assert "validated" not in _proven(summary)  # its cells rest on the contradicted polynomial V
    summary["estimates"]["validated"]["entered"] = {"lyapunov": 0}
    assert "validated" in _proven(summary)

    class Clocked:  # a producer's record that says a time limit ended its search
        time_limited = True

    clocked = Certificate(name="lyapunov", V=None, level=1.0, status=CertificateStatus.PROVEN, details=Clocked())
    assert clocked.time_limited and not replace(clocked, details=None).time_limited
    result = _cells(tmp_path, CUBIC)
    assert result.summary()["time_limited"] is False
    three = replace(result, slice=Slice2D(state_names=("x1", "x2"), indices=(0, 1), centre=np.zeros(3)))
    assert result.certificate is not None and three.certificate is None  # slice cells have no 3-D volume


def test_balanced_coordinates_let_a_stiff_loop_take_longer_steps_and_stay_sound():
    """x' = J x with J's row norm 257 and eigenvalues -1, -2: at h = 0.05 the unscaled step's
    remainder bound (through e^(h |J|) - 1) blows up; in the balanced coordinates (d = 32, 1/4)
    the same sets reach the target, never before every solution from the cell is inside it
    (the cell's image is the hull of its corners' images, and the ball is convex)."""
    from casroa.interval.flow import balancing_scale

    J = np.array([[-1.0, 256.0], [0.0, -2.0]])
    x = ca.SX.sym("x", 2)
    rhs = ca.mtimes(ca.DM(J), x)
    d = balancing_scale(J)
    assert (np.frexp(d)[0] == 0.5).all() and np.abs(J * d[None, :] / d[:, None]).sum(axis=1).max() < 20
    level = 1e-4
    target = QuadraticTarget(name="ball", centre=np.zeros(2), P=np.eye(2), level=level)
    centre, half = np.array([[0.0, 0.02]]), np.array([[0.002, 0.002]])
    settings = FlowSettings(step=0.05, horizon=20.0)
    plain = ValidatedFlow(rhs, x, np.eye(2), settings).integrate(LohnerSets.boxes(centre, half, (0, 1)), [target])
    balanced = ValidatedFlow(rhs, x, np.eye(2), settings, scale=d)
    out = balanced.integrate(LohnerSets.boxes(centre, half, (0, 1)), [target])
    assert plain.entered[0] == -1 and out.entered[0] == 0, (plain.why, out.why)
    corners = centre[0] + half[0] * np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
    ts = np.linspace(0, out.time[0], 2001)
    inside = [(np.linalg.norm(corners @ scipy.linalg.expm(J * t).T, axis=1) ** 2 <= level).all() for t in ts]
    first = ts[int(np.argmax(inside))] if any(inside) else np.inf
    assert inside[-1] and first <= out.time[0] <= first + 1.0, (first, out.time[0])
    with pytest.raises(ValueError, match="powers of two"):
        ValidatedFlow(rhs, x, np.eye(2), settings, scale=np.array([0.3, 1.0]))


# x1' = -x1 + x1^3 drives a fast x2' = -50 x2 + 2000 x1: the ROA of 0 is |x1| < 1 (any x2), and the
# Jacobian's row norm at 0 is 2050 against eigenvalues -1 and -50.
STIFF = '"-x1 + x1**3", "-50*x2 + 2000*x1"'


@pytest.mark.slow  # 12-15 s: the fast tier's two longest
def test_the_estimator_in_balanced_coordinates_is_sound_and_takes_fewer_steps(tmp_path):
    kw = dict(half_width=1.25, max_depth=2)
    plain = _cells(tmp_path, STIFF, name="plain", extra="step = 0.01", **kw)
    balanced = _cells(tmp_path, STIFF, name="balanced", extra="step = 0.01\nbalance = true", **kw)
    cert = balanced.cells[balanced.cells[:, 3] == CERTIFIED]
    assert cert.shape[0] > 0 and balanced.check_failures == 0
    assert (cert[:, 0] >= -1).all() and (cert[:, 0] + cert[:, 2] <= 1).all()  # inside |x1| < 1
    # At 10 ms the plain sets outgrow their start (the Gronwall factor e^(h 2050)); balanced, most of
    # the ROA's part of the square (|x1| < 1: 5 of its 6.25) is proven at that step.
    assert plain.area < 0.5 * balanced.area and balanced.area > 0.8 * 5.0, (plain.area, balanced.area)


def test_sets_go_into_balanced_coordinates_and_back_holding_every_point():
    """A set with a tilted frame and a remainder: every point of it, scaled into y = x / d, lies in
    the y-set, and the y-set handed back to x holds it again (the identity frame into y is rounded
    outward, the rest exact)."""
    x = ca.SX.sym("x", 3)
    flow = ValidatedFlow(ca.vertcat(-x[0], -x[1], -x[2]), x, np.eye(3), scale=np.array([8.0, 0.25, 1.0]))
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    sets = LohnerSets(c=np.array([[1.0, -2.0, 0.5]]), A=rng.normal(size=(1, 3, 2)), Q=Q[None], rho=np.array([[0.3, 0.1, 0.2]]))
    down = flow._scaled(sets, down=True)
    back = flow._scaled(down, down=False)
    assert np.array_equal(back.c, sets.c) and np.array_equal(back.A, sets.A)
    for _ in range(200):
        u, v = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 3) * sets.rho[0]
        point = sets.c[0] + sets.A[0] @ u + Q @ v
        e_y = point / flow.scale - down.c[0] - down.A[0] @ u  # the y-set's remainder for this u
        assert (np.abs(np.linalg.solve(down.Q[0], e_y)) <= down.rho[0]).all()
        e_x = point - back.c[0] - back.A[0] @ u
        assert (np.abs(np.linalg.solve(back.Q[0], e_x)) <= back.rho[0] * (1 + 1e-12)).all()
    for bad in ([0.3, 1.0, 1.0], [1.0, 1.0], [0.0, 1.0, 1.0], [-2.0, 1.0, 1.0], [np.nan, 1.0, 1.0]):
        with pytest.raises(ValueError, match="powers of two"):
            ValidatedFlow(ca.vertcat(-x[0], -x[1], -x[2]), x, np.eye(3), scale=np.array(bad))
