"""Polynomial extraction and the SOS certificate."""

import casadi as ca
import numpy as np
import pytest

from casroa.certificates.quadratic_sos.check import check_certificate
from casroa.certificates.quadratic_sos.estimator import SosSettings, certify_roa
from casroa.certificates.quadratic_sos.program import build_program
from casroa.certificates.quadratic_sos.solve import solve_program
from casroa.control import NoInput, close_loop
from casroa.errors import NonPolynomialError
from casroa.poly import (
    Polynomial,
    check_polynomials,
    taylor_polynomials,
    to_polynomials,
)
from casroa.poly.extract import loop_polynomials
from casroa.problems import build_problem, load_problem
from casroa.roa.slice import Slice2D
from casroa.sdp.symmetry import sign_symmetries
from casroa.systems import ControlSystem, cubic_strip


def test_exact_coefficients():
    x = ca.SX.sym("x", 2)
    e = ca.vertcat(3 * x[0] ** 3 - 2 * x[0] * x[1] / 4 + (x[1] - 1) ** 2, -x[0] / 2)
    p, q = to_polynomials(e, x)
    assert dict(p.terms) == {(3, 0): 3.0, (1, 1): -0.5, (0, 2): 1.0, (0, 1): -2.0, (0, 0): 1.0}
    assert dict(q.terms) == {(1, 0): -0.5}
    assert check_polynomials([p, q], e, x) < 1e-14


@pytest.mark.parametrize("expr,op", [(lambda x: ca.sin(x[0]), "sin"), (lambda x: ca.fabs(x[0]) * x[1], "fabs"),
                                     (lambda x: x[0] / x[1], "division"), (lambda x: x[0] ** 0.5, "sqrt|power")])
def test_non_polynomial_operations_are_refused_by_name(expr, op):
    x = ca.SX.sym("x", 2)
    with pytest.raises(NonPolynomialError, match=op):
        to_polynomials(expr(x), x)


def test_payload_and_exact_trig_are_refused_and_taylor_is_explicit():
    payload = build_problem(load_problem("problems/planar_quadrotor_payload.toml"))
    with pytest.raises(NonPolynomialError, match="operation 'fabs' is not polynomial"):
        certify_roa(payload.closed_loop, payload.equilibrium.x_star, payload.lqr.S)
    x = ca.SX.sym("x", 1)
    (t,) = taylor_polynomials(ca.sin(x[0]), x, [0.0], 5)
    assert t.terms == pytest.approx({(1,): 1.0, (3,): -1 / 6, (5,): 1 / 120})
    _, _, approx, _ = loop_polynomials(payload.closed_loop, payload.equilibrium.x_star, 3)
    assert approx.startswith("Taylor truncation of degree 3")


def one_d_cubic():
    x = ca.SX.sym("x", 1)
    sys_ = ControlSystem(name="cubic1d", state_names=("x",), input_names=(), x=x, u=ca.SX(0, 1), rhs=-x + x**3)
    return close_loop(sys_, NoInput())


def test_known_level_is_certified_to_1e_3():
    # x' = -x + x^3, V = x^2: Vdot = -2 x^2 (1 - x^2) >= 0 first at |x| = 1, so rho* = 1.
    res = certify_roa(one_d_cubic(), [0.0], np.eye(1), SosSettings(lambda_degrees=(2,), n_starts=5)).details
    assert res.verified and res.rho == pytest.approx(1.0, abs=1e-3) and res.rho <= 1.0
    assert res.rho_upper == pytest.approx(1.0, abs=1e-6)
    # 2-D: the strip system with V = x^2 + y^2 reaches the unstable point (1, 0) first: rho* = 1.
    cl = close_loop(cubic_strip(), NoInput())
    cert = certify_roa(cl, [0.0, 0.0], np.eye(2), SosSettings(lambda_degrees=(2,), n_starts=5))
    assert cert.details.verified and cert.details.rho == pytest.approx(1.0, abs=1e-3) and cert.proven
    xy = Slice2D.through(("x", "y"), cl.state_names, [0.0, 0.0])
    assert cert.area(xy) == pytest.approx(np.pi * cert.details.rho, rel=2e-6)  # the level is MARGIN below rho


def test_a_tampered_certificate_fails_the_check():
    cl = one_d_cubic()
    polys, _, _, _ = loop_polynomials(cl, np.zeros(1), None)
    prog = build_program(polys, np.eye(1), lambda_degree=2)
    sol = solve_program(prog)
    good = check_certificate(polys, np.eye(1), prog, sol.rho, sol.lam, sol.grams)
    assert good.verified
    tampered = [G.copy() for G in sol.grams]
    tampered[0][0, -1] += 1e-3
    tampered[0][-1, 0] += 1e-3
    bad = check_certificate(polys, np.eye(1), prog, sol.rho, sol.lam, tampered)
    assert not bad.verified and bad.residual_max > 1e-4
    # Claiming a larger level than was certified also fails.
    assert not check_certificate(polys, np.eye(1), prog, sol.rho * 1.1, sol.lam, sol.grams).verified


def test_symmetry_is_detected_from_the_model():
    nominal = build_problem(load_problem("problems/planar_quadrotor_nominal.toml"))
    polys, _, _, residual = loop_polynomials(nominal.closed_loop, nominal.equilibrium.x_star, None)
    assert residual < 1e-12
    gens = sign_symmetries(polys, nominal.lqr.S)
    assert [g.tolist() for g in gens] == [[-1, -1, 1, 1, -1, -1]]
    # A field without the symmetry: add y to the x-row.
    broken = [polys[0] + Polynomial.variable(6, 2)] + polys[1:]
    assert sign_symmetries(broken, nominal.lqr.S) == []
    prog = build_program(polys, nominal.lqr.S, lambda_degree=1)
    assert [len(b) for b in prog.blocks] == [44, 39] and len(prog.lambda_basis) == 3
    full = build_program(polys, nominal.lqr.S, lambda_degree=1, use_symmetry=False)
    assert [len(b) for b in full.blocks] == [83] and len(full.lambda_basis) == 7


@pytest.fixture(scope="module")
def nominal_quadrotor():
    return build_problem(load_problem("problems/planar_quadrotor_nominal.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("multiplier", ["scaled", "identity"])
def test_quadrotor_degree_one_certificate(nominal_quadrotor, multiplier):
    import time
    p = nominal_quadrotor
    t0 = time.perf_counter()
    cert = certify_roa(p.closed_loop, p.equilibrium.x_star, p.lqr.S,
                       SosSettings(lambda_degrees=(1,), multiplier=multiplier, n_check_points=20000, n_starts=10))
    res = cert.details
    assert time.perf_counter() - t0 < 90  # build + solve + checks (the SDP alone: ~10 s here)
    (lv,) = res.levels
    assert res.verified and lv.check["unplaced_monomials"] == 0 and lv.sampled_violations == 0
    assert lv.check["status"] == "verified" and lv.check["local_rate"] > 0
    assert lv.blocks == [44, 39]
    assert lv.rho <= lv.rho_opt and lv.rho == pytest.approx(lv.rho_opt, rel=1e-3)
    # The upper bound: a point with Vdot >= 0, found by IPOPT on the model itself.
    x = res.upper_point
    f = np.asarray(p.closed_loop.function()(x)).ravel()
    z = x - p.equilibrium.x_star
    assert 2 * z @ p.lqr.S @ f >= -1e-6 * (z @ p.lqr.S @ z)
    assert res.rho <= res.rho_upper * (1 + 1e-6)
    if multiplier == "scaled":
        # (w^T w)^2 with w scaled by sqrt(S_ii) reaches the best level for this V already.
        assert res.rho == pytest.approx(res.rho_upper, rel=2e-3) and 250 < res.rho < 320
    else:
        # The textbook (x^T x)^2 multiplier gives far less at degree 1.
        assert 20 < res.rho < 30 and res.rho < 0.2 * res.rho_upper
    S_xy = p.lqr.S[np.ix_([0, 2], [0, 2])]
    assert cert.area(p.slice) == pytest.approx(np.pi * res.rho / np.sqrt(np.linalg.det(S_xy)), rel=2e-6)
    # The paper's 12.715 m^2 is the slice of {V <= 100}.
    assert np.pi * 100 / np.sqrt(np.linalg.det(S_xy)) == pytest.approx(12.715, abs=5e-4)


@pytest.mark.slow
def test_second_formulation_agrees(nominal_quadrotor):
    """The same SDP without the symmetry reduction (one 83x83 Gram block, 7 multiplier
    terms) must reach the same optimum: the reduction is exact."""
    p = nominal_quadrotor
    scale = 1 / np.sqrt(np.diag(p.lqr.S))
    polys, _, _, _ = loop_polynomials(p.closed_loop, p.equilibrium.x_star, None, scale)
    Sw = p.lqr.S * np.outer(scale, scale)
    reduced = solve_program(build_program(polys, Sw, lambda_degree=1), backoff=0)
    full = solve_program(build_program(polys, Sw, lambda_degree=1, use_symmetry=False), backoff=0)
    assert full.rho_opt == pytest.approx(reduced.rho_opt, rel=1e-7)  # agree to ~3e-11 here; 1e-7 is Clarabel's


def test_an_anti_stable_certificate_is_rejected_by_the_check_alone():
    """x' = x - x^3, y' = y - y^3 with V = |x|^2: the origin is a source, yet with a free lambda the
    SOS identity holds (lambda < 0 flips Vdot's sign).  The check must refuse it without sampling."""
    from casroa.certificates.quadratic_sos.check import CheckStatus

    x = ca.SX.sym("x", 2)
    polys = to_polynomials(ca.vertcat(x[0] - x[0] ** 3, x[1] - x[1] ** 3), x)
    prog = build_program(polys, np.eye(2), lambda_degree=0)
    sol = solve_program(prog)
    assert sol.rho > 0 and sol.lam[0] < 0  # the solver "certifies" a level
    chk = check_certificate(polys, np.eye(2), prog, sol.rho, sol.lam, sol.grams)
    assert chk.status is CheckStatus.NOT_LOCALLY_DECREASING and not chk.verified
    assert chk.local_rate < 0 and "does not decrease near x*" in chk.reason
    # The same program for the stable field x' = -x + x^3 passes the precondition and the identity.
    stable = to_polynomials(ca.vertcat(-x[0] + x[0] ** 3, -x[1] + x[1] ** 3), x)
    prog = build_program(stable, np.eye(2), lambda_degree=0)
    sol = solve_program(prog)
    chk = check_certificate(stable, np.eye(2), prog, sol.rho, sol.lam, sol.grams)
    assert chk.status is CheckStatus.VERIFIED and chk.local_rate > 0
    assert sol.rho == pytest.approx(1.0, rel=1e-2)  # {|x|^2 <= 1} is the largest disc inside the square ROA


def test_a_program_too_large_for_the_memory_limit_is_refused_with_its_size():
    from casroa.certificates.quadratic_sos.program import build_program
    from casroa.poly.polynomial import Polynomial
    from casroa.sdp.positivity import prove_nonnegative
    from casroa.sdp.size import SdpSize, SdpTooLarge

    size = SdpSize(n_vars=2, degree=4, blocks=(6, 3), n_equations=15)
    assert size.n_unknowns == 21 + 6 and size.memory_bytes == 24 * (27 + 15) ** 2
    # x' = -x + y^3, y' = -y: a degree-4 program in 2 variables (a few kB) passes a 1 MB limit and not a 1 kB one.
    f = [Polynomial(2, {(1, 0): -1.0, (0, 3): 1.0}), Polynomial(2, {(0, 1): -1.0})]
    build_program(f, np.eye(2), lambda_degree=1, max_memory_gb=2**-10)
    with pytest.raises(SdpTooLarge, match=r"degree-\d+ identity in 2 variables: Gram blocks of order at most \["):
        build_program(f, np.eye(2), lambda_degree=1, max_memory_gb=2**-20)
    h = Polynomial(2, {(0, 0): 1, (2, 0): 1, (0, 2): 1})
    assert prove_nonnegative(h, [], max_memory_gb=2**-10).proven
    refused = prove_nonnegative(h, [], max_memory_gb=2**-30)
    assert not refused.proven and refused.reason.startswith("SDP too large")


def _plain_product(p: Polynomial, q: Polynomial) -> dict:
    out: dict = {}
    for e1, c1 in p.terms.items():
        for e2, c2 in q.terms.items():
            e = tuple(a + b for a, b in zip(e1, e2))
            out[e] = out.get(e, 0) + c1 * c2
    return {e: c for e, c in out.items() if c != 0}


def test_polynomial_product_is_the_plain_double_loop_term_for_term_and_in_order():
    from casroa.exact import rational

    rng = np.random.default_rng(5)
    for trial in range(60):
        n = int(rng.integers(1, 7))
        sides = []
        for _ in range(2):
            terms = {}
            for _ in range(int(rng.integers(0, 25))):
                e = tuple(int(k) for k in rng.integers(0, 4, size=n))
                c = float(rng.normal() * 10.0 ** rng.integers(-8, 8))
                terms[e] = rational(c) if trial % 2 else c
            sides.append(Polynomial(n, terms))
        got = (sides[0] * sides[1]).terms
        want = _plain_product(*sides)
        assert list(got.items()) == list(want.items())  # the same bits, in the same order
