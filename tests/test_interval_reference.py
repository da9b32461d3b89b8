"""The interval rules of the elementary functions against a library that proves its bounds.

casroa's rules take numpy's ``exp``, ``log``, ``sin``, ``cos``, ``tan``, ``tanh``, ``atan``,
``atan2``, ``erf`` values and move them ``ELEMENTARY_ULPS`` (4) ulps outward: sound only if the
implementation that ran (libm, numpy's SIMD kernels, scipy's) errs by less.  Here every rule is
checked, on the arrays it meets in a proof (long, contiguous: numpy's vector kernels run), at a
dense set of arguments against arb's ball arithmetic (python-flint), whose balls are proven to
hold the true value: the rule's interval must hold the whole ball, compared exactly.
"""

import math
import zlib

import numpy as np
import pytest

flint = pytest.importorskip("flint")
from flint import arb, ctx  # noqa: E402

import casadi as ca  # noqa: E402

from casroa.c_library import find_compiler  # noqa: E402
from casroa.interval.arithmetic import ELEMENTARY_ULPS, Interval  # noqa: E402
from casroa.interval.evaluate import IntervalFunction  # noqa: E402
from casroa.interval.evaluate import _UNARY  # noqa: E402  (the evaluator's own erf rule)

ctx.prec = 160  # balls far thinner than an ulp of a double


def _arguments(rng, n, lo_exp, hi_exp, *, positive=False, near=()):
    """Log-uniform magnitudes over ``[10^lo_exp, 10^hi_exp]`` (both signs unless ``positive``),
    with the floats next to each point of ``near`` (where a function's range or slope turns)."""
    mag = 10.0 ** rng.uniform(lo_exp, hi_exp, n)
    x = mag if positive else mag * rng.choice([-1.0, 1.0], n)
    extra = []
    for p in near:
        v = np.array([p], dtype=float)
        for _ in range(8):
            extra += [v[0]]
            v = np.nextafter(v, np.inf)
        v = np.array([p], dtype=float)
        for _ in range(8):
            v = np.nextafter(v, -np.inf)
            extra += [v[0]]
    return np.concatenate([x, np.array(extra, dtype=float)])


def _holds(lo: float, hi: float, ball, bound: float = math.inf) -> bool:
    """``[lo, hi]`` holds the whole ball, exactly (every float is an exact arb).  A side at
    ``+-bound``, the bound of the function's range (1 for tanh, erf, sin, cos), holds the true
    value by that bound: there a ball (``tanh(121) = 1 - 2e-105``, ``cos(1e-200)``) can straddle
    the bound at any working precision."""
    low = lo <= -bound or bool(arb(lo) <= ball.lower())
    high = hi >= bound or bool(ball.upper() <= arb(hi))
    return low and high


HALF_PI = [k * math.pi / 2 for k in range(-8, 9)]
RULES = {
    # name: (interval rule, arb function, arguments); BOUNDED: |f| <= 1
    "exp": (Interval.exp, arb.exp, dict(lo_exp=-300, hi_exp=2.85, near=(0.0, 709.78, -745.1))),
    "log": (Interval.log, arb.log, dict(lo_exp=-300, hi_exp=300, positive=True, near=(1.0,))),
    "sqrt": (Interval.sqrt, arb.sqrt, dict(lo_exp=-300, hi_exp=300, positive=True, near=(1.0, 4.0))),
    "tanh": (Interval.tanh, arb.tanh, dict(lo_exp=-300, hi_exp=3, near=(0.0, 19.06, -19.06, 0.55))),
    "atan": (Interval.atan, arb.atan, dict(lo_exp=-300, hi_exp=300, near=(0.0, 1.0, -1.0))),
    "sin": (Interval.sin, arb.sin, dict(lo_exp=-300, hi_exp=5.9, near=HALF_PI)),
    "cos": (Interval.cos, arb.cos, dict(lo_exp=-300, hi_exp=5.9, near=HALF_PI)),
    "tan": (Interval.tan, arb.tan, dict(lo_exp=-300, hi_exp=5.9, near=[p for p in HALF_PI if p % math.pi == 0])),
    "erf": (_UNARY[ca.OP_ERF], arb.erf,
            dict(lo_exp=-300, hi_exp=0.8, near=(0.0, 0.5, -0.5))),
}


BOUNDED = {"tanh", "erf", "sin", "cos"}


@pytest.mark.parametrize("name", sorted(RULES))
def test_every_elementary_rule_holds_the_proven_value_at_a_dense_set_of_points(name):
    rule, exact, spec = RULES[name]
    x = _arguments(np.random.default_rng(zlib.crc32(name.encode())), 4000, **spec)
    x = x[np.isfinite(x)]
    r = rule(Interval(x, x))  # one long contiguous array, as a proof's replay calls it
    bad = [(v, lo, hi) for v, lo, hi in zip(x, r.lo, r.hi)
           if not (np.isinf(lo) or np.isinf(hi))
           and not _holds(lo, hi, exact(arb(v)), 1.0 if name in BOUNDED else math.inf)]
    assert not bad, f"{name}: {len(bad)} of {x.size} point enclosures miss the proven value, e.g. {bad[:3]}"


COMPILED = {"exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "tanh": ca.tanh, "atan": ca.atan, "sin": ca.sin,
            "cos": ca.cos, "tan": ca.tan}


@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
@pytest.mark.parametrize("name", sorted(COMPILED))
def test_the_compiled_rules_hold_the_proven_value_too(name):
    """The compiled interpreter (casroa.interval.compiled) takes the C library's functions, not
    numpy's: the same check on its rules."""
    z = ca.SX.sym("z")
    f = IntervalFunction(ca.Function("f", [z], [COMPILED[name](z)]))
    assert f.compiled
    x = _arguments(np.random.default_rng(zlib.crc32(name.encode()) + 1), 4000, **RULES[name][2])
    x = x[np.isfinite(x)]
    lo, hi = (a[:, 0] for a in f.boxes(x[:, None], x[:, None]))
    bad = [(v, a, b) for v, a, b in zip(x, lo, hi)
           if not (np.isinf(a) or np.isinf(b)) and not _holds(a, b, RULES[name][1](arb(v)),
                                                              1.0 if name in BOUNDED else math.inf)]
    assert not bad, f"{name}: {len(bad)} of {x.size} point enclosures miss the proven value, e.g. {bad[:3]}"


@pytest.mark.parametrize("name", ["exp", "log", "sqrt", "tanh", "atan", "erf"])
def test_monotone_rules_hold_the_proven_range_of_every_interval(name):
    rule, exact, spec = RULES[name]
    rng = np.random.default_rng(7)
    a = _arguments(rng, 2000, **spec)
    b = _arguments(rng, 2000, **spec)
    m = min(a.size, b.size)
    lo, hi = np.minimum(a[:m], b[:m]), np.maximum(a[:m], b[:m])
    r = rule(Interval(lo, hi))
    bound = 1.0 if name in BOUNDED else math.inf
    for k in range(m):  # increasing: the range is [f(lo), f(hi)]
        assert np.isinf(r.lo[k]) or _holds(r.lo[k], bound, exact(arb(lo[k])), bound), (name, lo[k])
        assert np.isinf(r.hi[k]) or _holds(-bound, r.hi[k], exact(arb(hi[k])), bound), (name, hi[k])


def test_atan2_holds_the_proven_angle_off_its_cut():
    rng = np.random.default_rng(3)
    y = _arguments(rng, 3000, -300, 300)
    x = _arguments(rng, 3000, -300, 300)
    m = min(x.size, y.size)
    x, y = x[:m], y[:m]
    r = Interval(y, y).atan2(Interval(x, x))
    for k in range(m):
        if x[k] <= 0 and y[k] == 0:
            continue  # on the cut the rule gives the whole range
        assert _holds(r.lo[k], r.hi[k], arb.atan2(arb(y[k]), arb(x[k]))), (y[k], x[k])


def test_the_margin_the_rules_leave_is_measured_and_above_the_errors_met():
    """How many of the 4 ulps numpy's kernels use here, per function (the largest error met over
    the dense set, in ulps of the result): a reader of a proof can see how close it runs."""
    rng = np.random.default_rng(5)
    worst = {}
    for name, fn, ref in (("exp", np.exp, arb.exp), ("tanh", np.tanh, arb.tanh), ("sin", np.sin, arb.sin),
                          ("cos", np.cos, arb.cos), ("atan", np.arctan, arb.atan), ("log", np.log, arb.log)):
        spec = RULES[name][2]
        x = _arguments(rng, 3000, **spec)
        y = fn(x)
        err = 0.0
        for v, f in zip(x, y):
            if not np.isfinite(f) or f == 0:
                continue
            true = ref(arb(v)).mid()
            err = max(err, abs(float(arb(f) - true)) / float(np.spacing(abs(f))))
        worst[name] = err
    assert all(e < ELEMENTARY_ULPS for e in worst.values()), worst


def test_a_rule_without_its_margin_is_caught(monkeypatch):
    """The check can fail: with the 4-ulp widening removed, the rules' bare floats miss the proven
    values (a rounded value is above or below the true one about half of the time)."""
    import casroa.interval.arithmetic as arithmetic

    monkeypatch.setattr(arithmetic, "ELEMENTARY_ULPS", 0)
    x = _arguments(np.random.default_rng(1), 500, -3, 1)
    r = Interval(x, x).tanh()
    misses = sum(not _holds(lo, hi, arb.tanh(arb(v)), 1.0) for v, lo, hi in zip(x, r.lo, r.hi))
    assert misses > 50
