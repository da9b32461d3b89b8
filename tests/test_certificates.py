"""The one Certificate type: its set, its margin, its JSON form, and a union of them as a stopping set."""

import json

import casadi as ca
import numpy as np
import pytest

from casroa.certificates.certificate import (
    MARGIN, Certificate, CertificateStatus, Certifies, PolynomialV, QuadraticV, certified_level, cross_checked,
)
from casroa.poly.polynomial import Polynomial
from casroa.roa.slice import Slice2D
from casroa.simulate.stopping import UnionOfSets

P = np.array([[2.0, 0.5], [0.5, 1.0]])
CENTRE = np.array([1.0, -2.0])
XY = Slice2D.through(("a", "b"), ("a", "b"), CENTRE)


def quadratic(level=1.5, status=CertificateStatus.PROVEN, **kw):
    return Certificate(name="q", V=QuadraticV(centre=CENTRE, P=P), level=level, status=status,
                       state_names=("a", "b"), **kw)


def test_the_margin_is_applied_once_and_below_the_proven_level():
    assert certified_level(2.0) == 2.0 * (1 - MARGIN) < 2.0
    assert certified_level(0.0) == 0.0 and certified_level(-1.0) == 0.0


def test_a_quadratic_certificate_is_its_set_and_its_json_re_evaluates_it():
    c = quadratic()
    X = CENTRE + np.random.default_rng(0).uniform(-2, 2, size=(2000, 2))
    inside = np.einsum("ni,ij,nj->n", X - CENTRE, P, X - CENTRE) <= 1.5
    assert np.array_equal(c.contains(X), inside) and 0 < inside.sum() < 2000
    d = json.loads(json.dumps(c.export()))
    assert d["V"]["state_order"] == ["a", "b"] and d["proven"] and d["certifies"] == "plant"
    vals = sum(k * np.prod((X - d["V"]["shift"]) ** np.array(m), axis=1)
               for m, k in zip(d["V"]["monomials"], d["V"]["coefficients"]))
    assert np.array_equal(vals <= d["level"], inside)
    assert c.area(XY) == pytest.approx(np.pi * 1.5 / np.sqrt(np.linalg.det(P)))
    B = c.boundary(XY, n=50)
    assert np.allclose(np.einsum("ni,ij,nj->n", B - CENTRE, P, B - CENTRE), 1.5)


def test_what_certifies_nothing_has_no_set():
    for c in (quadratic(level=0.0), quadratic(status=CertificateStatus.UNVERIFIED)):
        assert not c.certified and not c.proven and c.boundary(XY).shape == (0, 2)
    assert not quadratic(level=0.0).contains(CENTRE).any()
    assert quadratic(status=CertificateStatus.UNVERIFIED).area(XY) == 0.0
    assert np.isnan(quadratic(level=0.0, status=CertificateStatus.NOT_POLYNOMIAL).area(XY))  # nothing was tried
    truncated = quadratic(status=CertificateStatus.VERIFIED, certifies=Certifies.TRUNCATION, caveats=("a Taylor truncation",))
    assert truncated.certified and truncated.of_plant and not truncated.proven
    assert truncated.export()["proven"] is False and truncated.export()["caveat"] == "a Taylor truncation"
    learned = quadratic(certifies=Certifies.LEARNED_MODEL)
    assert learned.proven and not learned.of_plant  # a proof, but not of the loop simulated


def test_a_contradicted_proof_certifies_nothing():
    c = cross_checked(quadratic(), violations=3, points=100)
    assert c.status is CertificateStatus.CONTRADICTED and c.level == 0.0 and not c.certified
    assert c.summary(XY)["sampled_violations"] == 3 and "3 sampled points" in c.message
    ok = cross_checked(quadratic(), violations=0, points=100)
    assert ok.proven and ok.check.points == 100 and ok.summary(XY)["sampled_points"] == 100


def test_a_polynomial_certificate_in_scaled_coordinates():
    scale = np.array([2.0, 0.5])
    p = Polynomial(2, {(2, 0): 1.0, (0, 2): 1.0, (4, 0): 0.5})
    c = Certificate(name="lyapunov", V=PolynomialV(centre=CENTRE, scale=scale, p=p, box=(1.5, 1.5)), level=1.0,
                    status=CertificateStatus.PROVEN, state_names=("a", "b"))
    X = CENTRE + np.random.default_rng(1).uniform(-3, 3, size=(500, 2))
    W = (X - CENTRE) / scale
    assert np.array_equal(c.contains(X), W[:, 0] ** 2 + W[:, 1] ** 2 + 0.5 * W[:, 0] ** 4 <= 1.0)
    x = ca.SX.sym("x", 2)
    f = ca.Function("V", [x], [c.expression(x)])
    assert np.allclose(np.asarray(f(X.T)).ravel(), c.V.values(X))
    assert c.area(XY) == c.area(XY) > 0 and np.isnan(c.volume())  # measured once, on a grid


def test_a_union_of_certificates_stops_where_any_of_them_holds():
    a = quadratic(level=0.5)
    b = Certificate(name="b", V=QuadraticV(centre=CENTRE + 3, P=np.eye(2)), level=1.0,
                    status=CertificateStatus.PROVEN, state_names=("a", "b"))
    u = UnionOfSets(parts=(a, b))
    X = np.vstack([CENTRE, CENTRE + 3, CENTRE + 10])
    assert u.contains(X).tolist() == [True, True, False]
    x = ca.SX.sym("x", 2)
    f = ca.Function("u", [x], [u.expression(x)])
    assert np.asarray(f(X.T)).ravel() @ np.ones(3) > 0
    assert [float(f(X[k])) <= u.level for k in range(3)] == [True, True, False]
