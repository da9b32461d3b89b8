"""The compiled interval interpreter (casroa.interval.compiled) against the numpy replay it stands in for."""

import casadi as ca
import numpy as np
import pytest

from casroa.c_library import find_compiler
from casroa.interval.arithmetic import Interval
from casroa.interval.compiled import CompiledProgram
from casroa.interval.evaluate import IntervalFunction

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")

x = ca.SX.sym("x", 3)
# Every operation with an exactly rounded rule, with the special bounds a proof meets.
ARITHMETIC = ca.vertcat(
    2 * x[0] * x[1] + x[2] ** 2, (x[0] - x[2]) / (1 + x[1] ** 2) - 1 / x[0],
    ca.fabs(x[0] - x[2]) * ca.fmax(x[1], x[0] + 3), x[0] ** 3 - 0.5 * x[1] + ca.sqrt(x[2] ** 2 + 1),
    ca.fmin(x[0], x[1]) * 3 + x[0] ** 7 - x[1] ** 0, ca.sign(x[0]) + ca.if_else(x[0] < x[1], x[2], x[0]),
    ca.floor(x[0]) * ca.ceil(x[1]) + ca.logic_and(x[0] <= x[1], x[1] != x[2]) + ca.logic_or(x[0] == x[1], x[2]),
    ca.logic_not(x[0]) - x[2] * 0.0)
ELEMENTARY = ca.vertcat(ca.tanh(2 * x[0] * x[1]) + ca.sin(x[2]) ** 2, ca.exp(x[0]) / (1 + x[1] ** 2),
                        ca.cos(x[0]) * ca.log(x[2]), ca.atan(x[1]) + ca.tan(x[2]), ca.power(x[1] ** 2 + 1, 1.5))


def _boxes(n=5000, seed=0):
    rng = np.random.default_rng(seed)
    lo = rng.normal(size=(n, 3)) * 3
    hi = lo + rng.random((n, 3)) * 2
    lo[3, 1], hi[7, 0], lo[9], hi[9] = -np.inf, np.nan, 0.0, 0.0
    lo[11, 0], hi[11, 0], lo[12, 2], hi[12, 2] = 0.0, np.inf, -np.inf, np.inf
    lo[13], hi[13] = -0.0, 0.0
    lo[14, 0] = hi[14, 0] = 1.0  # point intervals: comparisons decided
    lo[14, 1] = hi[14, 1] = 1.0
    return [[Interval(lo[:, j], hi[:, j]) for j in range(3)]]


def _replays(expr):
    f = IntervalFunction(ca.Function("f", [x], [expr, ca.jacobian(expr, x)]))
    boxes = _boxes()
    assert f.compiled
    return f._run(boxes)[0], f._run_instructions(boxes, (boxes[0][0].lo.size,))[0]


def test_exactly_rounded_rules_are_bit_for_bit_the_numpy_replay():
    got, want = _replays(ARITHMETIC)
    for g_out, w_out in zip(got, want):
        for g, w in zip(g_out, w_out):
            np.testing.assert_array_equal(g.lo, w.lo)
            np.testing.assert_array_equal(g.hi, w.hi)
    assert any(np.isnan(g.lo).any() for g in got[0]) and any(np.isinf(g.hi).any() for g in got[0])


def test_elementary_rules_enclose_what_the_numpy_replay_encloses_to_the_last_bits():
    """Same rules, another libm (glibc where numpy has its SIMD kernels): the bounds agree but for a
    few ulps of the functions' values (amplified where a Jacobian cancels), NaN where numpy's are."""
    got, want = _replays(ELEMENTARY)
    differ = 0
    for g_out, w_out in zip(got, want):
        for g, w in zip(g_out, w_out):
            for a, b in ((g.lo, w.lo), (g.hi, w.hi)):
                np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
                ok = np.isfinite(a) & np.isfinite(b)
                np.testing.assert_allclose(a[ok], b[ok], rtol=1e-6, atol=1e-12)
                differ += int((a[ok] != b[ok]).sum())
    # differ counts the bounds the two libms round apart (some thousands here, none where numpy's
    # kernels call the same libm): the test holds either way.


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_an_undecided_condition_and_an_overflowing_double_stay_enclosures(engine, monkeypatch):
    """A NaN bound is no enclosure: as a condition it decides nothing (if_else_zero keeps 0 and the
    value; not is [0, 1]); 2 x of a finite float beyond half the largest is above the largest
    float, not infinite (the lower bound stays finite)."""
    monkeypatch.setenv("CASROA_INTERVAL_ENGINE", engine)
    c, v = ca.SX.sym("c"), ca.SX.sym("v")
    f = IntervalFunction(ca.Function("g", [c, v], [ca.if_else(c, v, 0), ca.logic_not(c), 2 * v]))
    assert f.compiled == (engine == "compiled")
    cond = Interval(np.array([np.nan, 1.0, 0.0]), np.array([1.0, np.nan, 0.0]))
    val = Interval(np.array([2.0, 1e308, 2.0]), np.array([3.0, 1.5e308, 3.0]))
    gated, negated, doubled = (o[0] for o in f([cond], [val]))
    assert np.all(gated.lo[:2] <= 0) and gated.hi[0] >= 3 and gated.hi[1] >= 1.5e308
    assert gated.lo[2] == gated.hi[2] == 0  # a condition exactly 0 decides
    assert np.all(negated.lo[:2] <= 0) and np.all(negated.hi[:2] >= 1)
    assert doubled.lo[1] == np.finfo(float).max and doubled.hi[1] == np.inf


def test_operations_without_a_compiled_rule_and_the_numpy_switch_keep_the_numpy_replay(monkeypatch):
    assert not IntervalFunction(ca.Function("g", [x], [ca.atan2(x[0], x[1])])).compiled  # its cut mask
    assert not IntervalFunction(ca.Function("g", [x], [ca.erf(x[0])])).compiled
    assert not IntervalFunction(ca.Function("g", [x], [x[0] ** x[1]])).compiled  # an exponent that varies
    monkeypatch.setenv("CASROA_INTERVAL_ENGINE", "numpy")
    assert not IntervalFunction(ca.Function("g", [x], [x[0] * x[1]])).compiled


def test_a_level_proof_on_a_polynomial_loop_is_the_numpy_replay_s_to_the_bit(monkeypatch):
    """The proofs call the interpreter (the Jacobian and Vdot boxes of casroa.interval.level): on a
    loop of exactly rounded operations the proof is the numpy one's, boxes and bits."""
    from casroa.interval.level import LevelProofSettings, prove_level

    v = ca.SX.sym("v", 2)
    rhs = ca.vertcat(-v[0] + v[0] ** 3 - 0.5 * v[0] * v[1], -v[1] + 0.25 * v[0] ** 2 * v[1])
    settings = LevelProofSettings(growth=1.5, max_annuli=10)
    calls = []
    run = CompiledProgram.__call__
    monkeypatch.setattr(CompiledProgram, "__call__", lambda self, inputs, n: calls.append(n) or run(self, inputs, n))
    compiled = prove_level(rhs, v, np.zeros(2), 0.5 * np.eye(2), settings)
    monkeypatch.setenv("CASROA_INTERVAL_ENGINE", "numpy")
    reference = prove_level(rhs, v, np.zeros(2), 0.5 * np.eye(2), settings)
    assert compiled.level == reference.level and compiled.boxes == reference.boxes > 0
    assert compiled.local_level == reference.local_level > 0
    assert sum(calls) > 1000  # the boxes went through the interpreter


@pytest.mark.parametrize("engine", ["auto", "numpy"])
def test_stacked_boxes_of_several_inputs_are_the_per_interval_call(engine):
    h = ca.SX.sym("h")
    f = IntervalFunction(ca.Function("f", [x, h], [ca.vertcat(x[0] * h + ca.sin(x[1]), x[2] ** 2 - h), h * x[1]]),
                         engine=engine)
    iv = _boxes(200)[0]
    hs = np.linspace(0.001, 0.1, 200)
    want = f(iv, [Interval.point(hs)])
    lo, hi = f.stacked(np.column_stack([b.lo for b in iv] + [hs]), np.column_stack([b.hi for b in iv] + [hs]))
    flat = [r for out in want for r in out]
    assert lo.shape == (200, 3)
    for k, r in enumerate(flat):  # the outputs side by side, every bit as the intervals give them
        assert np.array_equal(lo[:, k], r.lo, equal_nan=True) and np.array_equal(hi[:, k], r.hi, equal_nan=True)


def test_repeated_subexpressions_are_evaluated_once():
    s = ca.sin(x[0] + x[1]) * x[2]
    built_apart = ca.sin(x[0] + x[1]) * x[2]  # the same expression, another graph
    raw = ca.Function("g", [x], [ca.vertcat(s + 1, built_apart * 2)])
    f = IntervalFunction(raw)
    assert len(f._program) < raw.n_instructions()
    lo, hi = f.boxes(np.array([[0.1, 0.2, -1.0]]), np.array([[0.3, 0.4, 2.0]]))
    assert (lo <= np.array(raw([0.2, 0.3, 0.5])).T).all() and (np.array(raw([0.2, 0.3, 0.5])).T <= hi).all()
