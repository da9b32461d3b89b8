"""Polynomial Lyapunov functions: the simulation-guided search, the proof for the loop itself, the
certificate's form, and the estimator in a run."""

import json
import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from casroa.certificates.certificate import CertificateStatus
from casroa.certificates.lyapunov.estimator import LyapunovSettings, certify_lyapunov
from casroa.certificates.polynomial_level import (
    PolynomialProofSettings,
    exact_polynomial,
    prove_polynomial_level,
)
from casroa.cli import main
from casroa.errors import ProblemFileError
from casroa.estimators.loops import certificate_matrix
from casroa.exact import is_rational
from casroa.poly.polynomial import Polynomial
from casroa.problems import build_problem, load_problem
from casroa.roa.volume import estimate_volume
from casroa.simulate.settings import Outcome

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "problems" / "benchmarks"


def _vdp(tmp_path, n_samples=20000) -> Path:
    text = (BENCH / "van_der_pol_mu1.toml").read_text()
    text = re.sub(r"n_samples = \d+", f"n_samples = {n_samples}", text)
    text = re.sub(r"^run = \[.*\]", 'run = ["lyapunov", "volume"]', text, flags=re.M)
    path = tmp_path / "vdp.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def vdp_result(tmp_path_factory):
    """A degree-4 V for the reversed Van der Pol oscillator (mu = 1), with a small work budget (no
    clock: the test's V is the same on a busy machine)."""
    p = build_problem(load_problem(_vdp(tmp_path_factory.mktemp("vdp"))))
    v = p.main
    sim = v.simulator(p.spec.simulation)
    P, _ = certificate_matrix(p, v)
    settings = LyapunovSettings(degree=4, n_samples=6000, fit_rounds=2, max_iterations=3,
                                domain=p.spec.estimator_settings["volume"].domain, n_check_points=20000)
    return p, v, sim, P, certify_lyapunov(v.closed_loop, v.equilibrium.x_star, P, sim, settings,
                                          slice_indices=v.slice.indices)


@pytest.mark.slow
def test_a_polynomial_v_is_proven_and_certifies_more_than_the_quadratic(vdp_result):
    p, v, sim, P, res = vdp_result
    assert res.status == "proven" and 0 < res.level <= 1 and res.check.violations == 0
    vol = estimate_volume(sim, v.slice, p.spec.estimator_settings["volume"], certificates=[res, v.converged_set])
    s = vol.summary()["certificates"]
    assert s["lyapunov"]["samples_inside_not_converged"] == 0
    # The quadratic's best level (2.3045 at most, Drake's rho*) certifies 47 % of this ROA.
    quad = np.einsum("ni,ij,nj->n", vol.points, P, vol.points) <= 2.3045
    conv = vol.outcomes == Outcome.CONVERGED
    assert s["lyapunov"]["certified_fraction"] > np.sum(quad & conv) / np.sum(conv) + 0.1
    # The search's record: its iterations and what produced the kept V.
    assert res.details.search.iterations[0].note == "quadratic V0" and res.details.search.path
    assert res.details.proof.inner_level < res.level and all(b > 0 for b in res.details.proof.box)


@pytest.mark.slow
def test_the_proof_does_not_reach_a_level_the_loop_does_not_have(vdp_result):
    """Half of V: its level 1 is V's level 2, which reaches past the limit cycle. The proof must stop
    at or below V's own proven set (level 0.5 of the halved V), whatever the search claimed."""
    p, v, sim, P, res = vdp_result
    V = res.V.p
    half = Polynomial(V.nvars, {e: float(c) / 2 for e, c in V.terms.items()})
    box = np.full(2, 3.0)
    _, proof = prove_polynomial_level(v.closed_loop, v.equilibrium.x_star, res.V.scale, half,
                                      PolynomialProofSettings(order=3, multiplier_degree=4, min_fraction=0.3,
                                                              step=0.1, time_budget_s=60),
                                      search_box=box)
    # {half <= level} must lie in the ROA: check it on simulated points of the set.
    rng = np.random.default_rng(0)
    W = rng.uniform(-1.5, 1.5, size=(20000, 2))
    X = v.equilibrium.x_star + W * res.V.scale
    inside = half(W) <= proof.level
    out = sim.run(X[inside]).outcome
    assert np.all(out == Outcome.CONVERGED)
    assert proof.level <= 0.5 * res.level + 0.05


def test_exact_rounding_keeps_the_coefficients_to_the_bits_asked():
    V = Polynomial(2, {(2, 0): 1.2345678901234567, (1, 1): -3.3e-5, (0, 2): 7.0})
    q = exact_polynomial(V, 30)
    for e, c in V.terms.items():
        assert is_rational(q.terms[e])
        assert abs(float(q.terms[e]) - c) <= 7.0 * 2.0 ** -30
        assert q.terms[e].denominator <= 2 ** 30


@pytest.mark.slow
def test_the_certificate_in_summary_json_evaluates_to_the_same_set(vdp_result):
    p, v, sim, P, res = vdp_result
    cert = res
    d = json.loads(json.dumps(cert.export()))
    assert d["V"]["state_order"] == list(p.plant.state_names)
    X = np.random.default_rng(2).uniform([-2.5, -3.5], [2.5, 3.5], size=(500, 2))
    W = (X - np.array(d["V"]["shift"])) / np.array(d["V"]["scale"])
    vals = sum(c * np.prod(W ** np.array(m), axis=1) for m, c in zip(d["V"]["monomials"], d["V"]["coefficients"]))
    assert np.allclose(vals, cert.V.values(X), rtol=1e-12, atol=1e-12)
    exact = sum(Fraction(c) for c in d["V"]["coefficients_exact"])
    assert abs(float(exact) - sum(d["V"]["coefficients"])) < 1e-9


@pytest.mark.parametrize("line,key,words", [
    ("degree = 5", "estimators.lyapunov.degree", "expected one of 2, 4, 6, 8"),
    ("multiplier_degree = 3", "estimators.lyapunov.multiplier_degree", "an even integer"),
    ("n_samples = 10", "estimators.lyapunov.n_samples", "an integer in [100, 1e7]"),
    ('train_on = "plane"', "estimators.lyapunov.train_on", "expected 'domain' or 'slice'"),
    ("pieces = 3", "estimators.lyapunov.pieces", "expected one of 0 (automatic), 1, 2, 4, 8"),
])
def test_bad_lyapunov_keys_exit_2_naming_the_key(tmp_path, capsys, line, key, words):
    path = _vdp(tmp_path)
    text = path.read_text()
    assert text.count("[estimators.lyapunov]\n") == 1  # the benchmark's own table takes the bad key
    path.write_text(text.replace("[estimators.lyapunov]\n", f"[estimators.lyapunov]\n{line}\n"))
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    assert f"key '{key}'" in str(info.value) and words in str(info.value)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert key in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_lyapunov_without_a_domain_is_refused(tmp_path):
    path = _vdp(tmp_path)
    text = re.sub(r"\[estimators\.volume\]\ndomain = .*\nn_samples = .*\n", "", path.read_text())
    path.write_text(text.replace('run = ["lyapunov", "volume"]', 'run = ["lyapunov"]'))
    with pytest.raises(ProblemFileError) as info:
        load_problem(path)
    assert "estimators.lyapunov.domain" in str(info.value)


@pytest.mark.slow
def test_certified_sets_as_the_converged_test_cut_the_steps_and_change_no_outcome(vdp_result):
    from casroa.engines import make_simulator
    from casroa.simulate.stopping import UnionOfSets

    p, v, sim, P, res = vdp_result
    cert = res
    fast = make_simulator(v.closed_loop, UnionOfSets(parts=(v.converged_set, cert)), p.spec.simulation)
    vol = estimate_volume(sim, v.slice, p.spec.estimator_settings["volume"], certificates=[cert], stopping=fast)
    st = vol.summary()["certified_stopping"]
    assert st["outcomes_that_differ"] == 0 and st["certificates"] == ["lyapunov"]
    assert st["steps_after"]["mean"] < 0.5 * st["steps_before"]["mean"]
    # Points of the certified set outside the converged set stop at once with it, not without it.
    pts = vol.points[cert.contains(vol.points) & ~v.converged_set.contains(vol.points)][:50]
    assert len(pts) == 50
    assert np.all(fast.run(pts).steps == 0) and np.all(sim.run(pts).steps > 0)


def test_the_fitted_search_model_keeps_the_jacobian_and_reproduces_a_polynomial():
    from casroa.certificates.lyapunov.estimator import _fitted_model
    from casroa.control import close_loop
    from casroa.control.controllers import NoInput
    from casroa.systems import van_der_pol_reversed

    cl = close_loop(van_der_pol_reversed(), NoInput())
    D = np.array([2.0, 3.0])
    W = np.random.default_rng(0).uniform(-1, 1, size=(500, 2))
    polys, err = _fitted_model(cl, np.zeros(2), D, W, 3)
    assert err < 1e-12  # a cubic is its own least-squares cubic
    assert polys[0].terms[(0, 1)] == pytest.approx(-3.0 / 2.0)  # dw1/dt = -x2 / 2 = -(3/2) w2


def test_a_search_that_cannot_fit_in_memory_is_refused_with_its_size(tmp_path):
    # The learned quadrotor loop's search (6 states, a degree-5 model) asked Clarabel for 24 GB and was
    # killed; here a limit below the smallest program stands in for a program above the machine.
    p = build_problem(load_problem(_vdp(tmp_path)))
    v = p.main
    P, _ = certificate_matrix(p, v)
    settings = LyapunovSettings(degree=4, n_samples=500, domain=p.spec.estimator_settings["volume"].domain,
                                max_memory_gb=1e-9)
    cert = certify_lyapunov(v.closed_loop, v.equilibrium.x_star, P, v.simulator(p.spec.simulation), settings)
    assert cert.status == CertificateStatus.TOO_LARGE and not cert.proven
    assert "SDP too large" in cert.message and "Gram blocks of order" in cert.message and "model_degree" in cert.message
