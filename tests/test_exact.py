"""Certificates proven in exact rational arithmetic: Drake's star example, a false level rejected."""

from fractions import Fraction

import casadi as ca
import numpy as np
import pytest

from casroa.certificates.certificate import CertificateStatus
from casroa.certificates.quadratic_sos.estimator import SosSettings, certify_roa
from casroa.certificates.quadratic_sos.exact_check import exact_check
from casroa.certificates.quadratic_sos.program import build_program
from casroa.certificates.quadratic_sos.solve import solve_program
from casroa.control import close_loop
from casroa.control.controllers import NoInput
from casroa.poly.extract import loop_polynomials, to_polynomials
from casroa.sdp.rational import is_positive_definite_integer, is_positive_semidefinite
from casroa.systems.equations import system_from_equations


def star_loop():
    """Drake issue 12876: x' = (U - 1) grad U, U = (x^T A1^T A1 x)(x^T A2^T A2 x), A2 = A1 diag(-1, 1).
    With V = x^T x the largest certifiable level is 0.05 (min of x^T x on U = 1); the linearisation
    at 0 is zero."""
    A1 = np.array([[1, 2], [3, 4]])
    A2 = A1 @ np.diag([-1, 1])
    q = lambda M: f"({M[0, 0]}*x1**2 + {2 * M[0, 1]}*x1*x2 + {M[1, 1]}*x2**2)"  # noqa: E731
    dq = lambda M, i: f"({2 * M[i, 0]}*x1 + {2 * M[i, 1]}*x2)"  # noqa: E731
    M1, M2 = A1.T @ A1, A2.T @ A2
    U = f"({q(M1)}*{q(M2)})"
    grad = [f"({dq(M1, i)}*{q(M2)} + {q(M1)}*{dq(M2, i)})" for i in range(2)]
    sys = system_from_equations(name="star", states=["x1", "x2"], inputs=[],
                                equations=[f"({U} - 1)*{g}" for g in grad])
    return close_loop(sys, NoInput())


def test_the_star_is_certified_below_its_true_limit_and_the_proof_is_exact():
    res = certify_roa(star_loop(), np.zeros(2), np.eye(2), SosSettings(multiplier="identity", n_starts=20))
    assert res.details.rho_upper == pytest.approx(0.05, rel=1e-6)  # the bound found by IPOPT: the true limit
    assert 0.045 <= res.details.rho <= 0.05 and res.proven and res.details.verified
    assert res.level == pytest.approx(res.details.rho, rel=2e-6) and res.level < res.details.rho  # the margin
    best = res.details.best_level
    assert best.exact["proven"] and best.exact["not_covered"] == "" and best.exact["time_s"] < 30
    # The automatic degree went on while lower degrees failed to verify or fell short of rho*.
    assert [lv.lambda_degree for lv in res.details.levels][0] == 1 and best.lambda_degree > 1


def test_gram_matrices_claiming_more_than_the_true_limit_are_rejected():
    cl = star_loop()
    polys, *_ = loop_polynomials(cl, np.zeros(2), None)
    exact_polys, *_ = loop_polynomials(cl, np.zeros(2), None, exact=True)
    prog = build_program(polys, np.eye(2), lambda_degree=4)
    sol = solve_program(prog)
    ok = exact_check(exact_polys, np.eye(2), prog, sol.rho, sol.lam, sol.grams)
    assert ok.proven and sol.rho < 0.05
    # The solver's own optimum lies just above the truth (as Drake's CSDP did): not a certificate.
    assert sol.rho_opt > 0.05
    for claim in (sol.rho_opt, 0.06):
        bad = exact_check(exact_polys, np.eye(2), prog, claim, sol.lam, sol.grams)
        assert not bad.proven and "not positive definite" in bad.reason
    top = solve_program(prog, backoff=0.0)  # the Gram matrices at the optimum itself
    assert not exact_check(exact_polys, np.eye(2), prog, top.rho, top.lam, top.grams).proven


def test_exact_definiteness_tests_agree_with_the_eigenvalues_and_catch_the_singular_case():
    rng = np.random.default_rng(0)
    for _ in range(20):
        A = rng.integers(-5, 6, size=(5, 5))
        M = A @ A.T + rng.integers(-3, 4) * np.eye(5)
        F = [[Fraction(int(v)) for v in row] for row in M]
        lam = np.linalg.eigvalsh(M).min()
        if abs(lam) > 1e-9:
            assert is_positive_definite_integer(F)[0] == (lam > 0)
            assert is_positive_semidefinite(F)[0] == (lam > 0)
    singular = [[Fraction(1), Fraction(1)], [Fraction(1), Fraction(1)]]
    assert is_positive_semidefinite(singular)[0] and not is_positive_definite_integer(singular)[0]
    assert not is_positive_semidefinite(singular, strict=True)[0]


def test_exact_extraction_keeps_every_bit():
    x = ca.SX.sym("x")
    expr = (x * 0.1) * (x * 0.2) / 3  # CasADi keeps both constants (it folds only constant * constant)
    exact = to_polynomials(expr, x, exact=True)[0].terms[(2,)]
    assert exact == Fraction(0.1) * Fraction(0.2) / 3 and exact != Fraction(0.1 * 0.2 / 3)
    assert to_polynomials(expr, x)[0].terms[(2,)] == 0.1 * 0.2 / 3  # the float replay rounds


def test_an_equilibrium_the_floats_cannot_hold_is_exact_only_for_f_minus_f_of_x_star():
    """x' = 1 - 3 x - x^3 ... at a float x*, f(x*) != 0 in exact arithmetic: the certificate is said
    to be exact for f - f(x*), and not counted as proven."""
    sys = system_from_equations(name="offset", states=["x1", "x2"], inputs=[],
                                equations=["1 - 3*x1 + x2", "-x2 - x1**3 + 1/27"])
    cl = close_loop(sys, NoInput())
    from casroa.control import find_equilibrium

    eq = find_equilibrium(cl, np.zeros(2))
    res = certify_roa(cl, eq.x_star, np.eye(2), SosSettings(lambda_degrees=(2,), n_starts=5))
    best = res.details.best_level
    assert best.exact is not None and best.exact["proven"]
    assert best.exact["not_covered"].startswith("the equilibrium residual") and not res.proven
    assert res.certified and res.status is CertificateStatus.VERIFIED and res.caveats == ("f(x*) dropped",)


def test_the_sign_the_definiteness_of_s_and_a_nonpositive_level_are_each_checked():
    """Each is a separate hole: an identity with lambda < 0 on an unstable loop, a V that is not
    positive definite, rho <= 0."""
    from casroa.poly.polynomial import Polynomial

    # x' = +x (unstable), V = x^2: p = (V - rho) x^2 - lambda Vdot with lambda = -1 is
    # x^4 + (2 - rho) x^2, SOS for rho <= 2; only the sign test rules it out.
    f = [Polynomial(1, {(1,): Fraction(1)})]
    prog = build_program([Polynomial(1, {(1,): 1.0})], np.eye(1), lambda_degree=0, use_symmetry=False)
    basis = [e for blk in prog.blocks for e in blk]
    G = np.zeros((len(basis), len(basis)))
    for i, e in enumerate(basis):
        G[i, i] = {(1,): 1.0, (2,): 1.0}.get(e, 0.0)  # x^2 + x^4 = z^T G z for rho = 1
    bad = exact_check(f, np.eye(1), prog, 1.0, np.array([-1.0]), [G])
    assert not bad.proven and "Vdot" in bad.reason
    vdp = [Polynomial(2, {(0, 1): Fraction(-1)}), Polynomial(2, {(1, 0): Fraction(1), (0, 1): Fraction(-1)})]
    prog2 = build_program([Polynomial(2, {(0, 1): -1.0}), Polynomial(2, {(1, 0): 1.0, (0, 1): -1.0})],
                          np.eye(2), lambda_degree=0)
    zeros = [np.zeros((len(b), len(b))) for b in prog2.blocks]
    assert "not positive definite" in exact_check(vdp, np.diag([1.0, -1.0]), prog2, 1.0, np.zeros(1), zeros).reason
    assert "not positive" in exact_check(vdp, np.eye(2), prog2, 0.0, np.zeros(1), zeros).reason


def test_rational_matrices_and_between_block_entries():
    third = Fraction(1, 3)
    assert is_positive_definite_integer([[third, Fraction(1, 7)], [Fraction(1, 7), third]])[0]
    assert not is_positive_definite_integer([[third, Fraction(1, 2)], [Fraction(1, 2), third]])[0]
    # A model whose exact coefficients break the sign symmetry by a rounding-level term: the exact check
    # needs the entries between the symmetry blocks, bounds them, and still proves the level.
    sys = system_from_equations(name="vdp_skew", states=["x1", "x2"], inputs=[],
                                equations=["-x2", "x1 + (x1**2 - 1)*x2 + 1e-18*x1**2"])
    cl = close_loop(sys, NoInput())
    res = certify_roa(cl, np.zeros(2), np.array([[1.5, -0.5], [-0.5, 1.0]]),
                      SosSettings(lambda_degrees=(2,), n_starts=5))
    ex = res.details.best_level.exact
    assert res.proven and ex["proven"] and "bounded by 0;" not in ex["reason"], ex["reason"]
