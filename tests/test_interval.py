"""Interval arithmetic, the SX replay on intervals, and levels proven with them."""

import casadi as ca
import numpy as np
import pytest
import scipy.special

from casroa.certificates.converged_set import lyapunov_matrix, prove_converged_set
from casroa.control import (
    LinearStateFeedback,
    NoInput,
    close_loop,
    design_lqr,
    find_equilibrium,
)
from casroa.interval import (
    Interval,
    IntervalFunction,
    LevelProofSettings,
    UnsupportedIntervalOperation,
    prove_level,
)
from casroa.systems import ControlSystem, cubic_strip

RNG = np.random.default_rng(11)


def random_boxes(n, lo=-4.0, hi=4.0):
    a, b = RNG.uniform(lo, hi, n), RNG.uniform(lo, hi, n)
    return np.minimum(a, b), np.maximum(a, b)


def samples_in(lo, hi, k=64):
    t = RNG.uniform(size=(k, lo.size))
    t[0], t[1] = 0.0, 1.0  # the endpoints themselves
    return np.clip(lo + t * (hi - lo), lo, hi)  # lo + 1 * (hi - lo) can round past hi


UNARY = {
    "sq": (Interval.sq, np.square), "sin": (Interval.sin, np.sin), "cos": (Interval.cos, np.cos),
    "tanh": (Interval.tanh, np.tanh), "exp": (Interval.exp, np.exp), "abs": (Interval.abs, np.abs),
    "sign": (Interval.sign, np.sign), "atan": (Interval.atan, np.arctan), "neg": (Interval.__neg__, np.negative),
    "cube": (lambda a: a.power(3), lambda x: x ** 3),
    "erf": (lambda a: a.monotone(scipy.special.erf, clip=(-1.0, 1.0)), scipy.special.erf), "fourth": (lambda a: a.power(4), lambda x: x ** 4),
}


@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_enclosures_hold_every_sampled_value(name):
    op, ref = UNARY[name]
    lo, hi = random_boxes(400, -10, 10)
    r = op(Interval(lo, hi))
    X = samples_in(lo, hi)
    V = ref(X)
    assert np.all(r.lo <= V) and np.all(V <= r.hi)


def test_domain_limited_functions():
    lo, hi = random_boxes(400, 0.01, 10)
    X = samples_in(lo, hi)
    for op, ref in ((Interval.sqrt, np.sqrt), (Interval.log, np.log), (Interval.inv, np.reciprocal)):
        r = op(Interval(lo, hi))
        assert np.all(r.lo <= ref(X)) and np.all(ref(X) <= r.hi)
    # Outside the domain there is no enclosure (NaN), and a division by an interval holding 0 has no bound.
    assert np.isnan(Interval(-2.0, -1.0).sqrt().hi)
    assert np.isnan(Interval(-2.0, -1.0).log().lo)
    d = Interval(1.0, 2.0) / Interval(-1.0, 1.0)
    assert d.lo == -np.inf and d.hi == np.inf


@pytest.mark.parametrize("name,op,ref", [("add", Interval.__add__, np.add), ("sub", Interval.__sub__, np.subtract),
                                         ("mul", Interval.__mul__, np.multiply), ("fmin", Interval.fmin, np.fmin),
                                         ("fmax", Interval.fmax, np.fmax)])
def test_binary_enclosures_hold_every_sampled_value(name, op, ref):
    a, b = random_boxes(300), random_boxes(300)
    r = op(Interval(*a), Interval(*b))
    V = ref(samples_in(*a), samples_in(*b))
    assert np.all(r.lo <= V) and np.all(V <= r.hi)


def test_rounding_is_outward_and_trig_extremes_are_inside():
    third = Interval(1.0, 1.0) / Interval(3.0, 3.0)
    assert third.lo < third.hi and third.lo <= 1 / 3 <= third.hi
    s = Interval(0.1, 3.0).sin()
    assert s.hi == 1.0 and s.lo <= np.sin(3.0)
    c = Interval(3.0, 3.3).cos()
    assert c.lo == -1.0
    # 0 * inf is 0, not NaN: [0, 0] times anything is [0, 0] (rounded outward to the nearest subnormals).
    z = Interval(0.0, 0.0) * Interval(-np.inf, np.inf)
    assert -1e-300 < z.lo <= 0 <= z.hi < 1e-300


@pytest.mark.parametrize("shape", [(5400,), (10, 540), (540, 10), (7,), (900,)])
def test_outward_rounding_is_nextafter_bit_for_bit(shape):
    """round_up/round_down step the bits as integers on large arrays: the same bits as
    np.nextafter everywhere, zeros, subnormals, the largest float, infinities and NaNs included."""
    from casroa.interval.arithmetic import round_down, round_up

    fmax, tiny = np.finfo(float).max, np.finfo(float).tiny
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 5e-324, -5e-324, fmax, -fmax, tiny, -tiny,
                        1.0, -1.0, np.frombuffer(np.int64(0x7FFFFFFFFFFFFFFF).tobytes(), dtype=float)[0]])
    rng = np.random.default_rng(0)
    n = int(np.prod(shape))
    x = np.concatenate([np.tile(special, 40), rng.normal(size=n) * 10.0 ** rng.integers(-300, 300, size=n)])[:n]
    rng.shuffle(x)
    x = x.reshape(shape)
    with np.errstate(over="ignore"):
        for ours, towards in ((round_up, np.inf), (round_down, -np.inf)):
            for arg in (x, x.T, x[::3]):  # contiguous and not
                got, want = ours(arg), np.nextafter(arg, towards)
                assert got.shape == want.shape
                assert np.array_equal(got.view(np.int64), np.ascontiguousarray(want).view(np.int64))


def test_sx_replay_matches_casadi_on_points_and_encloses_on_boxes():
    x = ca.SX.sym("x", 3)
    e = ca.vertcat(ca.sin(x[0]) * x[1] ** 2 - ca.tanh(x[2] / 3), ca.fabs(x[0] - x[1]) * x[2] + ca.exp(-x[0] ** 2),
                   ca.fmin(x[0], 2.0) * ca.sqrt(1 + x[1] ** 2) + ca.if_else(x[2] > 0, x[2], 0.5 * x[2]))
    f = ca.Function("f", [x], [e])
    F = IntervalFunction(f)
    P = RNG.uniform(-3, 3, (50, 3))
    ref = np.asarray(f.map(50)(P.T)).T
    lo, hi = F.boxes(P, P)
    assert np.all(lo <= ref) and np.all(ref <= hi) and np.max(hi - lo) < 1e-12 * (1 + np.abs(ref).max())
    c = RNG.uniform(-3, 3, (40, 3))
    w = RNG.uniform(0, 0.5, (40, 3))
    lo, hi = F.boxes(c - w, c + w)
    for k in range(40):
        X = samples_in(c[k] - w[k], c[k] + w[k], 200)
        V = np.asarray(f.map(200)(X.T)).T
        assert np.all(lo[k] <= V) and np.all(V <= hi[k])


def test_an_operation_without_a_rule_is_refused_by_name():
    x = ca.SX.sym("x", 2)
    with pytest.raises(UnsupportedIntervalOperation, match="fmod"):
        IntervalFunction(ca.Function("g", [x], [ca.fmod(x[0], x[1])]))


def test_atan2_encloses_its_range_and_flags_boxes_that_meet_its_cut():
    x = ca.SX.sym("x", 2)
    F = IntervalFunction(ca.Function("g", [x], [ca.atan2(x[0], x[1])]))  # atan2(y = x0, x = x1)
    assert F.has_cuts
    lo = np.column_stack(random_boxes(400))
    hi = lo + RNG.uniform(0, 2, lo.shape) * RNG.integers(0, 2, lo.shape)  # some boxes are points
    blo, bhi = F.boxes(lo, hi)
    off = F.off_cuts(lo, hi)
    for k in range(lo.shape[0]):
        S = samples_in(lo[k], hi[k], 200)
        v = np.arctan2(S[:, 0], S[:, 1])
        assert np.all(blo[k] <= v) and np.all(v <= bhi[k])
        meets = lo[k, 1] <= 0 and lo[k, 0] <= 0 <= hi[k, 0]
        assert off[k] == (not meets)
    assert not off.all() and off.any()
    # On the cut the enclosure is the whole range: atan2(+0, -1) = pi, atan2(-0, -1) = -pi.
    a, b = F.boxes(np.array([[0.0, -1.0]]), np.array([[0.0, -1.0]]))
    assert a[0, 0] < -np.pi + 1e-12 and b[0, 0] > np.pi - 1e-12 and not F.off_cuts(np.array([[0.0, -1.0]]),
                                                                                     np.array([[0.0, -1.0]]))[0]
    assert not IntervalFunction(ca.Function("h", [x], [ca.sin(x[0])])).has_cuts


def test_a_proven_level_keeps_off_the_cut_of_atan2(monkeypatch):
    """CasADi's Jacobian of atan2 misses its 2 pi jump across the cut: a proof that let a box cross
    it would prove V <= 100 here (checked by switching the guard off), a set the cut {x1 = -1,
    x2 <= 0} runs through, where the loop is not even continuous."""
    from casroa.interval import evaluate

    x = ca.SX.sym("x", 2)
    rhs = ca.vertcat(-x[0] + 0.05 * (ca.atan2(x[0] + 1, x[1]) - ca.pi / 2), -0.2 * x[1] - 0.3 * x[0])
    P = lyapunov_matrix(np.array(ca.Function("j", [x], [ca.jacobian(rhs, x)])([0, 0])))
    settings = LevelProofSettings(max_level=100.0)

    def meets_cut(level):
        x2 = np.linspace(-40, 0, 400001)
        X = np.stack([-np.ones_like(x2), x2])
        return bool((np.einsum("in,ij,jn->n", X, P, X) <= level).any())

    proof = prove_level(rhs, x, np.zeros(2), P, settings)
    assert 0.3 < proof.level and not meets_cut(proof.level)
    monkeypatch.setattr(evaluate.IntervalFunction, "off_cuts", lambda self, lo, hi: np.ones(len(lo), bool))
    assert meets_cut(prove_level(rhs, x, np.zeros(2), P, settings).level)


def test_proven_level_never_exceeds_the_true_one():
    """x' = -x + x^3, y' = -y with P = I/2: Vdot < 0 on {V <= c} exactly when the disc stays in
    |x| < 1, that is c < 1/2.  The proof must stop below that, and not far below."""
    cl = close_loop(cubic_strip(), NoInput())
    P = lyapunov_matrix(find_equilibrium(cl, [0, 0]).jacobian)
    assert P == pytest.approx(0.5 * np.eye(2))
    proof = prove_level(cl.rhs, cl.x, np.zeros(2), P, LevelProofSettings(growth=1.5, max_annuli=40))
    assert 0.40 < proof.level < 0.5
    assert proof.local_level <= proof.level and proof.boxes > 0 and proof.annuli


def test_unstable_linearisation_has_no_proven_level():
    x = ca.SX.sym("x", 2)
    sys_ = ControlSystem(name="saddle", state_names=("a", "b"), input_names=(), x=x, u=ca.SX(0, 1),
                         rhs=ca.vertcat(-x[0], x[1] - x[0] ** 2))
    cl = close_loop(sys_, NoInput())
    with pytest.raises(ValueError, match="does not decrease"):
        prove_level(cl.rhs, cl.x, np.zeros(2), np.eye(2))


def pendulum(u_max=None):
    """The issue's pendulum: theta' = omega, omega' = 9.81 sin(theta) - 0.1 omega + u, LQR Q = diag(10, 1), R = 1."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    plant = ControlSystem(name="pendulum", state_names=("theta", "omega"), input_names=("tau",), x=x, u=u,
                          rhs=ca.vertcat(x[1], 9.81 * ca.sin(x[0]) - 0.1 * x[1] + u[0]))
    lqr = design_lqr(np.array([[0, 1], [9.81, -0.1]]), np.array([[0], [1.0]]), np.diag([10.0, 1.0]), np.eye(1))
    sat = {} if u_max is None else {"u_min": [-u_max], "u_max": [u_max]}
    cl = close_loop(plant, LinearStateFeedback(K=lqr.K, u_eq=[0.0], x_des=[0, 0], **sat))
    return cl, lqr


@pytest.mark.parametrize("u_max", [None, 3.0])
def test_pendulum_target_is_proven_and_trajectories_are_integrated(u_max):
    from casroa.simulate import CasadiBatchSimulator, Outcome, SimulationSettings

    cl, lqr = pendulum(u_max)
    eq = find_equilibrium(cl, [0, 0])
    target = prove_converged_set(cl, eq, P=lqr.S, P_source="S")
    assert target.details.proof_method == "interval" and target.details.P_source == "S" and target.wall_time > 0
    assert 0 < target.level < 1e3
    # Sound: the exact sublevel set has Vdot < 0 at every sampled point (sin and the saturation exact).
    L = np.linalg.cholesky(target.V.P)
    d = RNG.normal(size=(20000, 2))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Z = np.sqrt(target.level) * RNG.uniform(1e-3, 1, (20000, 1)) * np.linalg.solve(L.T, d.T).T
    F = np.asarray(cl.function().map(20000)(Z.T)).T
    assert np.all(2 * np.einsum("ni,ij,nj->n", Z, target.V.P, F) < 0)
    # The points of a slice are integrated, not declared converged on sight as with the sampled level.
    starts = np.diag(np.sqrt(1.05 * target.level / np.diag(target.V.P)))  # just outside, on each axis
    assert not target.contains(starts).any()
    res = CasadiBatchSimulator(cl, target, SimulationSettings(horizon=30.0)).run(starts)
    assert np.all(res.steps > 0) and np.all(res.outcome == Outcome.CONVERGED)


def test_kinks_and_jumps_are_never_taken_for_smoothness():
    """CasADi differentiates |x| as sign(x) and sign as 0: a Hessian-based bound would miss the kink
    and a Jacobian-based contraction the jump.  (Cases from a review.)"""
    from casroa.interval.level import NoProvenLevel, _Model

    x = ca.SX.sym("x", 2)
    kink = ca.vertcat(-x[0] + 30 * ca.fabs(x[1]), -x[1])
    m = _Model(kink, x, np.zeros(2), np.eye(2))
    lo, hi = np.array([[0.9, -0.1]]), np.array([[1.1, 0.1]])
    bound = m.vdot_enclosure(lo, hi)[0]
    P = samples_in(lo[0], hi[0], 4000)
    sampled = (2 * (P[:, 0] * (-P[:, 0] + 30 * np.abs(P[:, 1])) - P[:, 1] ** 2)).max()
    assert sampled > 4 and bound >= sampled
    jump = ca.vertcat(-x[0] + 0.5 * ca.sign(x[0]), -x[1])  # x1 = 0.3 goes to 0.5, not to 0
    with pytest.raises(NoProvenLevel, match="discontinuous"):
        prove_level(jump, x, np.zeros(2), np.eye(2), LevelProofSettings(max_level=10.0))


def test_a_certificate_for_a_point_that_is_no_equilibrium_is_refused():
    from casroa.certificates.quadratic_sos.check import CheckStatus, check_certificate
    from casroa.certificates.quadratic_sos.program import build_program
    from casroa.certificates.quadratic_sos.solve import solve_program
    from casroa.poly import to_polynomials

    x = ca.SX.sym("x", 2)
    stable = to_polynomials(ca.vertcat(-x[0] + x[0] ** 3, -x[1] + x[1] ** 3), x)
    prog = build_program(stable, np.eye(2), lambda_degree=0)
    sol = solve_program(prog)
    shifted = to_polynomials(ca.vertcat(-x[0] + x[0] ** 3 + 1e-3, -x[1] + x[1] ** 3), x)
    chk = check_certificate(shifted, np.eye(2), prog, sol.rho, sol.lam, sol.grams)
    assert chk.status is CheckStatus.NOT_LOCALLY_DECREASING and "f(0) != 0" in chk.reason


def _stacked_product(a: Interval, b: Interval) -> Interval:
    """The product as the four-way stack defines it (the reference the fast paths must match)."""
    from casroa.interval.arithmetic import _products, round_down, round_up
    p = _products(a.lo, a.hi, b.lo, b.hi)
    return Interval(round_down(p.min(axis=0)), round_up(p.max(axis=0)))


def test_interval_products_are_bit_for_bit_the_stacked_form_zeros_infinities_and_nans_included():
    rng = np.random.default_rng(3)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e308, -1e308, 5e-324])
    for trial in range(200):
        n = int(rng.integers(1, 40))
        ends = rng.normal(size=(4, n)) * 10.0 ** rng.integers(-3, 4, size=(4, n))
        mask = rng.random((4, n)) < (0.0 if trial < 50 else 0.3)
        ends = np.where(mask, special[rng.integers(0, len(special), size=(4, n))], ends)
        a = Interval(np.minimum(ends[0], ends[1]), np.maximum(ends[0], ends[1]))
        b = Interval(np.minimum(ends[2], ends[3]), np.maximum(ends[2], ends[3]))
        want = _stacked_product(a, b)
        got = a * b
        np.testing.assert_array_equal(got.lo, want.lo)
        np.testing.assert_array_equal(got.hi, want.hi)
        c = float(ends[2, 0]) if np.isfinite(ends[2, 0]) and ends[2, 0] != 0 else 2.5
        const = Interval.point(np.full(n, c))
        for left, right in ((a, const), (const, a)):
            want = _stacked_product(left, right)
            np.testing.assert_array_equal(a.scaled(c).lo, want.lo)
            np.testing.assert_array_equal(a.scaled(c).hi, want.hi)


def test_products_by_a_constant_take_the_short_path_and_give_the_same_enclosure(monkeypatch):
    monkeypatch.setenv("CASROA_INTERVAL_ENGINE", "numpy")  # the level-by-level replay's own short path
    calls = []
    scaled = Interval.scaled
    monkeypatch.setattr(Interval, "scaled", lambda self, c: calls.extend(np.ravel(c)) or scaled(self, c))
    x = ca.SX.sym("x", 2)
    f = IntervalFunction(ca.Function("f", [x], [ca.vertcat(3.0 * x[0] * x[1] - 0.25 * x[1], 0.0 * x[0])]))
    lo = np.array([[-1.0, 0.5], [2.0, -3.0]])
    hi = np.array([[1.0, 2.0], [2.5, -1.0]])
    got_lo, got_hi = f.boxes(lo, hi)
    X = [Interval(lo[:, 0], hi[:, 0]), Interval(lo[:, 1], hi[:, 1])]
    three, quarter = (Interval.point(np.full(2, v)) for v in (3.0, 0.25))
    want = _stacked_product(_stacked_product(three, X[0]), X[1]) - _stacked_product(quarter, X[1])
    np.testing.assert_array_equal(got_lo[:, 0], want.lo)
    np.testing.assert_array_equal(got_hi[:, 0], want.hi)
    assert np.all(got_lo[:, 1] <= 0) and np.all(got_hi[:, 1] >= 0)
    assert sorted(calls) == [0.25, 3.0]  # the zero constant takes the careful form (0 * inf is 0 there)


def test_level_by_level_replay_is_bit_for_bit_the_instruction_by_instruction_one(monkeypatch):
    monkeypatch.setenv("CASROA_INTERVAL_ENGINE", "numpy")  # the compiled one: tests/test_interval_compiled.py
    x = ca.SX.sym("x", 3)
    e = ca.vertcat(ca.tanh(2 * x[0] * x[1]) + ca.sin(x[2]) ** 2, ca.exp(x[0]) / (1 + x[1] ** 2),
                   ca.fabs(x[0] - x[2]) * ca.atan2(x[1], x[0] + 3), x[0] ** 3 - 0.5 * x[1] + ca.sqrt(x[2] ** 2 + 1),
                   ca.fmin(x[0], x[1]) * ca.cos(x[0]) + ca.log(1 + x[2] ** 2) * 0.0 + ca.power(x[1] ** 2 + 1, 1.5))
    f = IntervalFunction(ca.Function("f", [x], [e, ca.jacobian(e, x)]))
    rng = np.random.default_rng(0)
    n = 5000  # more than one chunk of the value table
    lo = rng.normal(size=(n, 3)) * 3
    hi = lo + rng.random((n, 3)) * 2
    lo[3, 1], hi[7, 0], lo[9], hi[9] = -np.inf, np.nan, 0.0, 0.0
    got, got_cut = f._run([[Interval(lo[:, j], hi[:, j]) for j in range(3)]])
    want, want_cut = f._run_instructions([[Interval(lo[:, j], hi[:, j]) for j in range(3)]], (n,))
    np.testing.assert_array_equal(got_cut, want_cut)
    assert got_cut.any() and not got_cut.all()
    for g_out, w_out in zip(got, want):
        for g, w in zip(g_out, w_out):
            np.testing.assert_array_equal(g.lo, w.lo)
            np.testing.assert_array_equal(g.hi, w.hi)
    assert len(f._plan.steps) < f._plan.n_values / 2  # grouped: fewer numpy passes than instructions
