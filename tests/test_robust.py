"""Certificates for closed loops that are not polynomial: Taylor models, exact positivity
certificates, and the robust SOS chain that combines them."""

from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from casroa.certificates.robust import (
    RobustSosSettings,
    certify_robust,
    prove_robust_level,
)
from casroa.certificates.sampled_check import sample_check
from casroa.errors import InvalidSetting
from casroa.certificates.upper_bound import level_upper_bound
from casroa.control import close_loop
from casroa.control.controllers import NoInput
from casroa.poly.polynomial import Polynomial
from casroa.poly.taylor_model import TaylorModelError, taylor_models
from casroa.sdp.positivity import prove_nonnegative
from casroa.systems.equations import system_from_equations


def _value(p: Polynomial, X: np.ndarray) -> np.ndarray:
    return Polynomial(p.nvars, {e: float(c) for e, c in p.terms.items()})(X) if p.terms else np.zeros(len(X))


@pytest.mark.parametrize("order", [1, 3, 5])
def test_taylor_models_enclose_the_function_on_every_region(order):
    w = ca.SX.sym("w", 3)
    expr = ca.vertcat(ca.sin(w[0]) * (1 + w[1]) + ca.cos(w[2]),
                      ca.tanh(2 * w[0] - w[1] + 0.3) * w[2] + w[0] * ca.fabs(w[1] - 0.1),
                      ca.fmin(ca.fmax(3 * w[0], -1), 1) + 1 / (2 + w[1]) + ca.sqrt(1 + w[2] ** 2) + ca.exp(w[0]) * w[2])
    box = [0.6, 0.4, 0.5]
    regions = taylor_models(expr, w, box, order=order)
    # |w1 - 0.1| takes both signs (2), and the saturation three pieces: where fmax gives -1, fmin has no choice.
    assert len(regions) == 2 * 3
    F = ca.Function("f", [w], [expr])
    X = np.random.default_rng(1).uniform(-np.array(box), box, size=(4000, 3))
    vals = np.asarray(F.map(len(X))(X.T)).T
    covered = np.zeros(len(X), bool)
    for reg in regions:
        inside = np.ones(len(X), bool)
        for c in reg.constraints:
            inside &= _value(c, X) >= 0
        covered |= inside
        for k, tm in enumerate(reg.outputs):
            assert max(sum(e) for e in tm.poly.terms) <= order
            d = vals[inside, k] - _value(tm.poly, X[inside])
            assert np.all(d >= float(tm.lo) - 1e-12) and np.all(d <= float(tm.hi) + 1e-12)
    assert covered.all()  # the regions cover the box


def test_a_polynomial_within_the_order_is_its_own_taylor_model_and_the_remainder_shrinks_with_the_box():
    w = ca.SX.sym("w", 2)
    (reg,) = taylor_models(ca.vertcat(w[0] ** 3 - 0.5 * w[0] * w[1]), w, [1.0, 2.0], order=3)
    tm = reg.outputs[0]
    assert tm.lo == tm.hi == 0 and tm.poly.terms == {(3, 0): 1, (1, 1): Fraction(-1, 2)}
    wide = taylor_models(ca.sin(w[0]), w, [1.0, 1.0], order=3)[0].outputs[0]
    narrow = taylor_models(ca.sin(w[0]), w, [0.1, 1.0], order=3)[0].outputs[0]
    assert 0 < narrow.width < wide.width / 1000  # a degree-3 model's remainder goes as the box to the 5th


def test_discontinuous_operations_are_refused():
    w = ca.SX.sym("w", 1)
    with pytest.raises(TaylorModelError, match="sign"):
        taylor_models(ca.sign(w[0]), w, [1.0])


def test_positivity_certificates_prove_what_holds_and_refuse_what_does_not():
    x, y, one = Polynomial.variable(2, 0), Polynomial.variable(2, 1), Polynomial(2, {(0, 0): 1})
    disk = [one - x * x - y * y]
    assert prove_nonnegative(one.scale(Fraction(11, 10)) - x * x, disk).proven
    assert not prove_nonnegative(-x, disk).proven
    # Zero on the boundary: true, but not strictly, so no certificate with a margin exists.
    assert not prove_nonnegative(one - x * x * x * x - y * y * x * x, disk, degree=4).proven


def test_inner_approximations_prove_less_and_are_checked_exactly_like_the_sdp():
    """x^4 + 4 y^4 - 3.9 x^2 y^2 (+ a little of 1, x^2, y^2): on (x^2, xy, y^2) every Gram matrix has
    |Q(x^2, y^2)| >= 1.95 > Q(x^2, x^2) = 1, so none is diagonally dominant, while a positive
    definite one exists: the SDP and its scaled-diagonally-dominant approximation (every 2 x 2
    positive matrix is one) prove it, the diagonally dominant one cannot (the change of basis
    touches only the degree-1 block); on a disk, 2 - x^4 - y >= 0 needs a multiplier, and every
    cone finds one."""
    x, y, one = Polynomial.variable(2, 0), Polynomial.variable(2, 1), Polynomial(2, {(0, 0): 1})
    h = (one + x * x + y * y).scale(Fraction(1, 10)) + x * x * x * x + (y * y * y * y).scale(4) - \
        (x * x * y * y).scale(Fraction(39, 10))
    assert prove_nonnegative(h, [], cone="sos").proven and prove_nonnegative(h, [], cone="sdsos").proven
    refused = prove_nonnegative(h, [], cone="dsos")
    assert not refused.proven and "no strictly positive" in refused.reason
    # x^2 + 4 y^2 - 3.9 x y: its one Gram matrix on (x, y) is not dominant, but the change of basis
    # makes the degree-1 block the identity, so even the diagonally dominant cone proves it.
    q = x * x + (y * y).scale(4) - (x * y).scale(Fraction(39, 10)) + one.scale(Fraction(1, 10))
    assert prove_nonnegative(q, [], cone="dsos").proven
    disk = [one - x * x - y * y]
    for cone in ("sos", "sdsos", "dsos"):
        assert prove_nonnegative(one.scale(2) - x * x * x * x - y, disk, degree=4, cone=cone).proven, cone
        assert not prove_nonnegative(-x, disk, cone=cone).proven, cone
    with pytest.raises(ValueError, match="cone"):
        prove_nonnegative(h, [], cone="psd")
    with pytest.raises(InvalidSetting, match="cone"):
        RobustSosSettings(cone="sdp")


def _pendulum():
    sys = system_from_equations(name="pendulum", states=["th", "om"], inputs=[],
                                equations=["om", "-sin(th) - 0.5*om"])
    return close_loop(sys, NoInput())


def _lyapunov(loop, x_star):
    from scipy.linalg import solve_continuous_lyapunov

    J = np.asarray(ca.Function("J", [loop.x], [ca.jacobian(loop.rhs, loop.x)])(x_star))
    return solve_continuous_lyapunov(J.T, -np.eye(len(x_star)))


def test_robust_sos_certifies_the_pendulum_with_exact_sine_below_the_true_limit():
    loop = _pendulum()
    P = _lyapunov(loop, np.zeros(2))
    cert = prove_robust_level(loop, np.zeros(2), P, RobustSosSettings())
    upper, _ = level_upper_bound(loop, np.zeros(2), P, guess_level=1.0, n_starts=20, seed=0)
    assert cert.order == 5 and cert.shells and cert.level > 4 * cert.local_level  # the shells add to contraction
    assert cert.level <= upper  # never past a point with Vdot >= 0
    assert cert.level >= 0.8 * upper  # and not far below it (8.10 of 9.29 when written)
    low = prove_robust_level(loop, np.zeros(2), P, RobustSosSettings(order=3))
    assert low.order == 3 and low.level < cert.level  # a lower degree leaves a larger remainder
    assert sample_check(loop, np.zeros(2), P, cert.level, 20000, 0) == 0
    assert "exact" in cert.method and "remainder" in cert.method


@pytest.mark.slow
def test_robust_sos_covers_kinks_and_networks_and_the_result_is_a_plant_certificate():
    # A saturated feedback (fmin/fmax) and a tanh term: one region per side of each kink.
    sys = system_from_equations(name="kinked", states=["x1", "x2"], inputs=[],
                                equations=["x2", "-fmin(fmax(2*x1 + x2, -1), 1) - 0.2*tanh(3*x2) - 0.3*x2*abs(x2)"])
    loop = close_loop(sys, NoInput())
    P = _lyapunov(loop, np.zeros(2))
    res = certify_robust(loop, np.zeros(2), P, P_source="test", settings=RobustSosSettings(n_check_points=20000))
    proof = res.details.proof
    assert res.status == "proven" and res.level > proof.local_level
    assert max(sh.regions for sh in proof.shells) > 1
    upper, _ = level_upper_bound(loop, np.zeros(2), P, guess_level=res.level, n_starts=20, seed=0)
    assert res.level <= upper
    assert res.proven and res.of_plant and res.name == "robust" and res.level == pytest.approx(proof.level, rel=2e-6)
    learned = certify_robust(loop, np.zeros(2), P, P_source="test", model="learned",
                             settings=RobustSosSettings(n_check_points=1000, time_budget_s=1.0))
    assert learned.name == "robust_learned" and not learned.of_plant  # not the plant: not measured against it


def test_a_function_of_an_argument_whose_remainder_is_away_from_zero_is_still_enclosed():
    # exp(1 + r), r anywhere in [0.5, 0.6]: the Lagrange point lies between 1 and 1 + r, so the enclosure of
    # exp's second derivative must reach down to exp(1), not start at exp(1.5).
    from casroa.poly.taylor_model import TaylorModel, _Arithmetic

    ar = _Arithmetic([Fraction(1)], order=1, bits=60)
    arg = TaylorModel(Polynomial(1, {(0,): Fraction(1)}), Fraction(1, 2), Fraction(3, 5))
    tm = ar.smooth(ca.OP_EXP, arg)
    r = np.linspace(0.5, 0.6, 1001)
    d = np.exp(1 + r) - _value(tm.poly, np.zeros((len(r), 1)))
    assert np.all(d >= float(tm.lo)) and np.all(d <= float(tm.hi))


def test_a_kink_the_box_never_reaches_adds_no_region():
    # |1 + w| on |w| <= 0.5 is 1 + w throughout; a saturation whose limits are never reached is the identity.
    w = ca.SX.sym("w", 1)
    assert len(taylor_models(ca.fabs(1 + w[0]), w, [0.5])) == 1
    sat = ca.vertcat(*[ca.fmin(ca.fmax(k * w[0], -5), 5) for k in (1, 2, 3)])
    (reg,) = taylor_models(sat, w, [1.0])
    assert reg.constraints == () and all(tm.lo == tm.hi == 0 for tm in reg.outputs)


def test_a_matrix_that_is_not_positive_definite_is_a_result_not_an_error():
    loop = _pendulum()
    res = certify_robust(loop, np.zeros(2), np.diag([1.0, -1.0]), P_source="test", settings=RobustSosSettings())
    assert res.status == "no_level" and "not positive definite" in res.message and res.level == 0.0


def test_the_shells_stop_at_their_work_budget_and_a_time_limit_is_flagged():
    from casroa.report.warnings import WarningKind, consistency_warnings

    sys = system_from_equations(name="kinked", states=["x1", "x2"], inputs=[],
                                equations=["x2", "-fmin(fmax(2*x1 + x2, -1), 1) - 0.2*tanh(3*x2) - 0.3*x2*abs(x2)"])
    loop = close_loop(sys, NoInput())
    P = _lyapunov(loop, np.zeros(2))
    two = certify_robust(loop, np.zeros(2), P, P_source="test", settings=RobustSosSettings(n_check_points=100,
                                                                                          max_shells=2, n_starts=4))
    proof = two.details.proof
    assert proof.stopped == "2 shell programs tried (max_shells)" and len(proof.shells) <= 2
    assert not proof.time_limited
    clock = certify_robust(loop, np.zeros(2), P, P_source="test",
                           settings=RobustSosSettings(n_check_points=100, time_budget_s=1e-9, n_starts=4))
    assert clock.details.proof.time_limited and not clock.details.proof.shells
    estimates = {"robust": clock.summary(), "other": two.summary()}
    kinds = [w for w in consistency_warnings(estimates) if w.kind is WarningKind.TIME_LIMITED]
    assert len(kinds) == 1 and kinds[0].text.startswith("robust: stopped by its time limit")
    with pytest.raises(InvalidSetting, match="max_shells"):
        RobustSosSettings(max_shells=0)


def test_a_shell_retried_to_the_same_outer_level_reuses_its_taylor_models(monkeypatch):
    """After a failure the chain proves a thinner shell and then ends at the failed outer level
    again: on the same box, so its Taylor models are built once (the level is unchanged)."""
    import casroa.certificates.robust as robust

    loop = _pendulum()
    P = _lyapunov(loop, np.zeros(2))
    settings = RobustSosSettings(order=3, tolerance=0.1)
    reference = prove_robust_level(loop, np.zeros(2), P, settings)
    boxes, programs = [], []
    build, prove = robust.taylor_models, robust.prove_shell
    monkeypatch.setattr(robust, "taylor_models", lambda expr, w, box, **kw: boxes.append(tuple(box)) or
                        build(expr, w, box, **kw))
    monkeypatch.setattr(robust, "prove_shell", lambda *a, **kw: programs.append(1) or prove(*a, **kw))
    cached = prove_robust_level(loop, np.zeros(2), P, settings)
    assert cached.level == reference.level and len(cached.shells) == len(reference.shells)
    assert len(boxes) == len(set(boxes)) < len(programs)  # each box once, fewer boxes than programs


def test_a_loop_with_kinks_weighs_more_per_shell_than_a_longer_smooth_one():
    from casroa.estimators.robust import shell_cost

    x = ca.SX.sym("x", 2)
    kinked = ca.Function("f", [x], [ca.vertcat(-x[0] - 0.3 * ca.fabs(x[0]) * x[0], -x[1] * ca.fabs(x[1]))])
    smooth = x
    for _ in range(200):
        smooth = ca.tanh(ca.mtimes(ca.DM([[0.5, 0.1], [0.2, 0.4]]), smooth))
    smooth = ca.Function("g", [x], [smooth])
    assert smooth.n_instructions() > 20 * kinked.n_instructions()
    assert shell_cost(kinked) == 4 + kinked.n_instructions() / 2000
    assert shell_cost(kinked) > shell_cost(smooth) > 1


def test_the_rho_search_drops_starts_past_its_iteration_limit_and_keeps_the_bound_the_others_find(monkeypatch):
    import casroa.certificates.upper_bound as ub

    loop = _pendulum()
    P = _lyapunov(loop, np.zeros(2))
    iterations = []
    nlpsol = ca.nlpsol

    def counting(*args, **kw):
        solver = nlpsol(*args, **kw)

        class Counted:
            def __call__(self, **a):
                out = solver(**a)
                iterations.append(solver.stats()["iter_count"])
                return out

            def stats(self):
                return solver.stats()
        return Counted()

    monkeypatch.setattr(ub.ca, "nlpsol", counting)
    full, _ = level_upper_bound(loop, np.zeros(2), P, guess_level=1.0, n_starts=20, seed=0)
    most = max(iterations)
    iterations.clear()
    # A limit above what every start needs: the same bound to the bit.
    same, _ = level_upper_bound(loop, np.zeros(2), P, guess_level=1.0, n_starts=20, seed=0, max_iter=most)
    assert same == full and np.isfinite(full)
    iterations.clear()
    none, _ = level_upper_bound(loop, np.zeros(2), P, guess_level=1.0, n_starts=20, seed=0, max_iter=1)
    assert none == np.inf and max(iterations) <= 1  # no start converges in one iteration: none is kept
    for bad in (0, 2.5, -3, True):
        with pytest.raises(InvalidSetting, match="rho_max_iter"):
            RobustSosSettings(rho_max_iter=bad)
        from casroa.certificates.quadratic_sos.estimator import SosSettings

        with pytest.raises(InvalidSetting, match="rho_max_iter"):
            SosSettings(rho_max_iter=bad)
