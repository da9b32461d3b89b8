"""Second-order Lohner sets (casroa.interval.second_order): every sampled solution stays where its own
cell coordinate says, the quadratic part is the flow's curvature (the remainder falls), cuts and
flattening keep every point, and a planted unsound step is caught."""

import casadi as ca
import numpy as np
import pytest
import scipy.integrate

from casroa.errors import InvalidSetting, ProblemFileError
from casroa.interval import second_order
from casroa.interval.flow import FlowSettings, LohnerSets, ValidatedFlow, _sparse_derivatives
from casroa.problems import load_problem
from casroa.roa.validated import CERTIFIED
from tests.test_validated import CUBIC, PROBLEM, _cells, _scale

X = ca.SX.sym("x", 2)
VDP = ca.vertcat(-X[1], X[0] + (X[0] ** 2 - 1) * X[1])  # the reversed Van der Pol oscillator
FUN = ca.Function("f", [X], [VDP])


def _solve(x0, t):
    return scipy.integrate.solve_ivp(lambda _, z: np.array(FUN(z)).ravel(), (0, t), x0, rtol=1e-11, atol=1e-12).y[:, -1]


def _cell(d=0.1, centre=(0.8, -0.4), generators=6):
    return LohnerSets.boxes(np.array([centre]), np.array([[d, d]]), (0, 1), generators=generators)


def _point(sets: LohnerSets, u: np.ndarray) -> np.ndarray:
    """``c + A u + 1/2 B[u, u]``: where the set puts the solution of cell coordinate ``u``."""
    p = sets.c[0] + sets.A[0] @ u
    if sets.B is not None:
        p = p + 0.5 * np.einsum("ikl,k,l->i", sets.B[0], u, u)
    return p


def _outside(sets: LohnerSets, U, X_true) -> float:
    """The largest ``|v_i| / rho_i`` with ``X_true = c + A u + 1/2 B[u, u] + Q v``: at most 1 where the set
    holds every solution at its own ``u``."""
    worst = 0.0
    for u, x in zip(U, X_true):
        v = np.linalg.solve(sets.Q[0], x - _point(sets, u))
        worst = max(worst, float((np.abs(v) / np.maximum(sets.rho[0], 1e-300)).max()))
    return worst


def _integrate(flow, sets, steps=20, h=0.05):
    t = 0.0
    for _ in range(steps):
        sets, ok = flow.step(sets, np.array([h]))
        assert ok[0]
        t += h
    return sets, t


def _samples(sets, k=40, seed=1):
    m = sets.A.shape[2]
    U = np.random.default_rng(seed).uniform(-1, 1, (k, m))
    U[:, 2:] = 0.0  # the cell's own two sides; the other generators start at zero
    U = np.vstack([U, [[s1, s2] + [0.0] * (m - 2) for s1 in (-1, 1) for s2 in (-1, 1)]])  # the corners
    return U, np.array([_point(sets, u) for u in U])


def test_every_solution_stays_at_its_own_cell_coordinate_and_the_remainder_falls():
    remainders = {}
    for order in (1, 2):
        flow = ValidatedFlow(VDP, X, np.eye(2), FlowSettings(step=0.05, set_order=order))
        start = _cell() if order == 1 else _cell().with_curvature()
        U, X0 = _samples(start)
        sets, t = _integrate(flow, start)
        X_true = np.array([_solve(x0, t) for x0 in X0])
        assert _outside(sets, U, X_true) <= 1.0
        assert _scale(sets.flat(), X_true) <= 1.0  # the flattened set holds them too (the targets' view)
        remainders[order] = sets.radii(np.eye(2))[1][0] if order == 1 else \
            LohnerSets(c=sets.c, A=sets.A, Q=sets.Q, rho=sets.rho).radii(np.eye(2))[1][0]
    # The quadratic part carries what the first-order set boxes into its remainder: 16x less here.
    assert remainders[2] < 0.2 * remainders[1], remainders


def test_a_planted_unsound_second_order_step_is_caught():
    """The same check on a step whose third-order bound is dropped and whose remainder is halved: a
    sampled solution falls outside, so the check above would fail on such a step."""
    flow = ValidatedFlow(VDP, X, np.eye(2), FlowSettings(step=0.05, set_order=2))
    honest = flow._second_order_step

    def shrunk(sets, h):
        new, ok = honest(sets, h)
        return LohnerSets(c=new.c, A=new.A, Q=new.Q, rho=new.rho * 0.5, B=new.B, curved=new.curved), ok

    flow._second_order_step = shrunk
    start = _cell(d=0.2).with_curvature()
    U, X0 = _samples(start)
    sets, t = _integrate(flow, start)
    assert _outside(sets, U, np.array([_solve(x0, t) for x0 in X0])) > 1.0


def test_cuts_flattening_and_uncurving_keep_every_point():
    rng = np.random.default_rng(4)
    n, m = 3, 5
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    sets = LohnerSets(c=rng.normal(size=(1, n)), A=rng.normal(size=(1, n, m)), Q=Q[None], rho=np.abs(rng.normal(size=(1, n))),
                      B=rng.normal(size=(1, n, m, m)), curved=np.ones(1, dtype=bool))
    P = np.eye(n)
    up, down = sets.halves(P)
    flat = sets.flat()
    lo, hi = flat.c[0] - flat.half_widths()[0], flat.c[0] + flat.half_widths()[0]
    for _ in range(300):
        u = rng.uniform(-1, 1, m)
        v = rng.uniform(-1, 1, n) * sets.rho[0]
        x = _point(sets, u) + Q @ v
        assert ((x >= lo) & (x <= hi)).all()
        assert _holds(up.flat(), x) or _holds(down.flat(), x)  # the halves cover the set
    assert _scale(flat, np.array([_point(sets, rng.uniform(-1, 1, m)) for _ in range(30)])) <= 1.0
    un = sets.take([0])
    un.uncurve(np.array([0]))
    assert not un.curved[0] and not un.B.any()
    for _ in range(100):
        u = rng.uniform(-1, 1, m)
        v = rng.uniform(-1, 1, n) * sets.rho[0]
        x = _point(sets, u) + Q @ v
        e = np.linalg.solve(un.Q[0], x - un.c[0] - un.A[0] @ u)
        assert (np.abs(e) <= un.rho[0]).all()


def _holds(flat: LohnerSets, x) -> bool:
    return _scale(flat, np.array([x])) <= 1.0 + 1e-9


def test_sparse_tensors_contract_as_their_dense_selves():
    x = ca.SX.sym("x", 3)
    e = ca.vertcat(x[0] ** 2 * x[1], ca.sin(x[1]) * x[2] ** 3, x[0] * x[1] * x[2])
    expr, pattern = _sparse_derivatives(e, x, 3)
    dense = np.zeros((3,) * 4)
    z = np.array([0.3, -0.7, 1.1])
    values = np.array(ca.Function("t", [x], [expr])(z)).ravel()
    for (r, c, i, j), val in zip(pattern.index, values):
        dense[r, c, i, j] = val
        exact = float(ca.Function("d", [x], [ca.jacobian(ca.jacobian(ca.jacobian(e[r], x[c]), x[i]), x[j])])(z))
        assert val == pytest.approx(exact, rel=1e-12)
    assert pattern.index.shape[0] < dense.size  # only the structural nonzeros
    rng = np.random.default_rng(0)
    a, b, c = (np.abs(rng.normal(size=(1, 3))) for _ in range(3))
    got = pattern.contract(np.abs(values)[None], a, b, c)[0]
    assert np.allclose(got, np.einsum("rcij,c,i,j->r", np.abs(dense), a[0], b[0], c[0]), rtol=1e-12)
    G = rng.normal(size=(1, 3, 2))
    S, err = pattern.contract_signed(values[None], G, G, G)
    assert np.allclose(S[0], np.einsum("rcij,ck,il,jm->rklm", dense, G[0], G[0], G[0]), rtol=1e-10, atol=1e-14)
    assert (err >= 0).all()


def test_second_order_cells_stay_inside_the_open_unit_box(tmp_path):
    result = _cells(tmp_path, CUBIC, extra="set_order = 2")
    cert = result.cells[result.cells[:, 3] == CERTIFIED]
    assert result.check_failures == 0 and cert.shape[0] > 0
    assert (cert[:, 0] >= -1).all() and (cert[:, 1] >= -1).all()
    assert (cert[:, 0] + cert[:, 2] <= 1).all() and (cert[:, 1] + cert[:, 2] <= 1).all()
    assert result.area > 0.8 * 4.0  # most of the open unit box


def test_larger_cells_are_certified_with_the_curvature_carried(tmp_path):
    """The reversed Van der Pol loop's slice in 0.6 cells, none split: the second-order sets certify
    cells the first-order ones give up (their remainder outgrows them)."""
    eq = '"-x2", "x1 + (x1**2 - 1)*x2"'
    kw = dict(half_width=2.4, max_depth=0)
    extra = "screen = false\nstep = 0.05"
    first = _cells(tmp_path, eq, name="first", extra=extra, **kw)
    second = _cells(tmp_path, eq, name="second", extra=extra + "\nset_order = 2", **kw)
    assert second.check_failures == 0
    assert second.area > 1.2 * first.area, (first.area, second.area)


# A damped oscillator with quadratic |v| drag: its velocity crosses the kink at the start and again
# near t = 3.5 s, and is smooth between.
KINKED = ca.vertcat(X[1], -X[0] - 0.5 * X[1] - 0.3 * ca.fabs(X[1]) * X[1] + 0.5 * X[0] ** 2)


def _kinked_run(flow, start, *, steps=80, check_every=20):
    fun = ca.Function("kinked", [X], [KINKED])
    U, X0 = _samples(start)
    sets, t, h, worst = start, 0.0, 0.05, []
    for k in range(steps):
        new, ok = flow.step(sets, np.array([h]))
        assert ok[0]
        sets, t = new, t + h
        if check_every and k % check_every == check_every - 1:
            X_true = np.array([scipy.integrate.solve_ivp(lambda _, z: np.array(fun(z)).ravel(), (0, t), x0, rtol=1e-11,
                                                         atol=1e-12).y[:, -1] for x0 in X0])
            own = _outside(sets, U, X_true) if sets.B is not None else 0.0
            worst.append(max(own, _scale(sets.flat(), X_true)))  # at its own coordinate, and in the targets' view
    return sets, worst


def test_second_order_sets_cross_kinks_holding_every_solution():
    """Across a kink a second-order set takes a linear step that keeps its quadratic part (Clarke's
    mean-value theorem), and the second-order step where the loop is smooth again: every solution stays
    at its own cell coordinate, and the remainder stays far below the first-order set's."""
    flow = ValidatedFlow(KINKED, X, np.eye(2), FlowSettings(step=0.05, set_order=2))
    assert not flow.smooth
    kinds = []
    for name in ("_kinked_terms", "_curved_terms"):
        honest = getattr(flow, name)
        setattr(flow, name, lambda *rows, honest=honest, name=name: (kinds.append(name), honest(*rows))[1])
    start = _cell(d=0.1, centre=(1.0, 0.0))
    sets, worst = _kinked_run(flow, start.with_curvature())
    assert max(worst) <= 1.0, worst
    assert kinds[:3] == ["_kinked_terms"] * 3 and "_curved_terms" in kinds and kinds[-1] == "_kinked_terms"
    first, _ = _kinked_run(ValidatedFlow(KINKED, X, np.eye(2), FlowSettings(step=0.05)), start, check_every=0)
    rem2 = LohnerSets(c=sets.c, A=sets.A, Q=sets.Q, rho=sets.rho).radii(np.eye(2))[1][0]
    assert rem2 < 0.2 * first.radii(np.eye(2))[1][0]


def test_a_planted_unsound_kinked_step_is_caught():
    """The kinked step with its remainder box dropped (the linear map alone): a sampled solution falls
    outside within 8 steps.  (Shrunk to 30 % it still holds them: the box about the kink is loose.)"""
    flow = ValidatedFlow(KINKED, X, np.eye(2), FlowSettings(step=0.05, set_order=2))
    honest = flow._kinked_terms

    def shrunk(*rows):
        c, z, M, A, B = honest(*rows)
        return c, 0.0 * z, M, A, B

    flow._kinked_terms = shrunk
    _, worst = _kinked_run(flow, _cell(d=0.1, centre=(1.0, 0.0)).with_curvature(), steps=8, check_every=4)
    assert max(worst) > 1.0, worst


def test_bad_values_are_refused(tmp_path):
    for key, value in (("set_order", 3), ("curvature_order", 0), ("flatten_below", 1.0)):
        with pytest.raises(InvalidSetting, match=key):
            FlowSettings(**{key: value})
        path = tmp_path / f"bad_{key}.toml"
        path.write_text(PROBLEM.format(name="bad", equations=CUBIC, half_width=1.0).replace(
            "max_depth = 3", f"max_depth = 3\n{key} = {value}"))
        with pytest.raises(ProblemFileError, match=f"estimators.validated.{key}"):
            load_problem(path)


def test_quadratic_bounds_hold_every_value():
    rng = np.random.default_rng(7)
    B = rng.normal(size=(1, 2, 3, 3))
    shift, half = second_order.quadratic_bounds(B)
    for _ in range(500):
        u = rng.uniform(-1, 1, 3)
        q = 0.5 * np.einsum("ikl,k,l->i", B[0], u, u)
        assert (np.abs(q - shift[0]) <= half[0]).all()


@pytest.mark.parametrize("rhs", [ca.vertcat(-X[1], X[0] - X[1] + X[0] ** 2), ca.vertcat(-X[1], X[0] - X[1])],
                         ids=["quadratic", "linear"])
def test_loops_without_third_or_second_derivatives_take_the_step(rhs):
    """No structural nonzero in D^3 f (and in D^2 f, linear): the step runs and holds every solution."""
    fun = ca.Function("g", [X], [rhs])
    flow = ValidatedFlow(rhs, X, np.eye(2), FlowSettings(step=0.05, set_order=2))
    start = _cell(d=0.05, centre=(0.3, -0.2)).with_curvature()
    U, X0 = _samples(start)
    sets, t = _integrate(flow, start, steps=10)
    X_true = np.array([scipy.integrate.solve_ivp(lambda _, z: np.array(fun(z)).ravel(), (0, t), x0, rtol=1e-11,
                                                 atol=1e-12).y[:, -1] for x0 in X0])
    assert _outside(sets, U, X_true) <= 1.0
