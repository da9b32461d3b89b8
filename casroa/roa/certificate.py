"""A certified set ``{V(x) <= level}``, ``V = (x - shift)^T P (x - shift)``, in one form for every
certificate casroa produces (the converged set, SOS, interval arithmetic), so the volume estimator
can measure any of them and anyone can re-evaluate it from ``summary.json``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from casroa.simulate.settings import count_outcomes

__all__ = ["PolynomialCertificate", "ProvenLevelResult", "QuadraticCertificate", "ellipse_slice", "ellipse_slice_area", "sample_check"]


def ellipse_slice(P: np.ndarray, centre: np.ndarray, level: float, indices: tuple[int, int],
                  n: int = 400) -> np.ndarray:
    """The cut of ``{(x-c)^T P (x-c) <= level}`` by the plane of states ``indices`` through ``c``,
    as a closed polygon (empty if the level is not positive)."""
    if not level > 0:
        return np.zeros((0, 2))
    i, j = indices
    L = np.linalg.cholesky(P[np.ix_([i, j], [i, j])])
    t = np.linspace(0, 2 * np.pi, n)
    return np.linalg.solve(L.T, np.sqrt(level) * np.vstack([np.cos(t), np.sin(t)])).T + centre[[i, j]]


def ellipse_slice_area(P: np.ndarray, level: float, indices: tuple[int, int]) -> float:
    """``pi level / sqrt(det P_ij)``: the area of that cut."""
    i, j = indices
    return float(np.pi * max(level, 0.0) / np.sqrt(np.linalg.det(P[np.ix_([i, j], [i, j])])))


class ProvenLevelResult:
    """What the estimator results that prove a level of a quadratic ``V`` share (the interval and
    the robust SOS certificates): they hold ``name``, ``proof`` (with ``.level`` and ``.method``, or
    None), ``P``, ``centre`` and ``slice_indices``."""

    @property
    def level(self) -> float:
        # The simulator's and the volume estimator's own rounding of V must not carry a point past it.
        return 0.0 if self.proof is None else self.proof.level * (1 - 1e-9)

    @property
    def area(self) -> float:
        return float("nan") if self.slice_indices is None else ellipse_slice_area(self.P, self.level,
                                                                                  self.slice_indices)

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes([])  # a certificate simulates nothing

    def boundary(self, n: int = 400) -> np.ndarray:
        if self.slice_indices is None:
            return np.zeros((0, 2))
        return ellipse_slice(self.P, self.centre, self.level, self.slice_indices, n)

    certifies = "plant"  # which closed loop the proof is of; only a plant's is a certificate of the simulated ROA

    def certificate(self, state_names) -> "QuadraticCertificate | None":
        if self.proof is None or self.certifies != "plant":
            return None
        return QuadraticCertificate(name=self.name, shift=self.centre, P=self.P, level=self.level, proven=True,
                                    method=self.proof.method, state_names=tuple(state_names))


@dataclass(frozen=True, kw_only=True, eq=False)
class QuadraticCertificate:
    """``proven``: ``{V <= level}`` lies in the ROA by a proof (``method`` says which); otherwise
    ``caveat`` says in a few words what it rests on instead (a Taylor truncation, ...)."""

    name: str
    shift: np.ndarray
    P: np.ndarray
    level: float
    proven: bool
    method: str
    state_names: tuple[str, ...]
    caveat: str = ""

    def values(self, X) -> np.ndarray:
        D = np.atleast_2d(np.asarray(X, dtype=float)) - self.shift
        return np.einsum("ni,ij,nj->n", D, self.P, D)

    def contains(self, X) -> np.ndarray:
        return self.values(X) <= self.level

    def expression(self, x):
        """``V`` as a CasADi expression of the states ``x`` (for a simulator's stopping test)."""
        import casadi as ca

        d = x - ca.DM(self.shift)
        return ca.bilin(ca.DM(self.P), d, d)

    def volume(self) -> float:
        """The ellipsoid's volume (the whole set, not only the part inside a domain)."""
        n = len(self.shift)
        unit_ball = math.pi ** (n / 2) / math.gamma(n / 2 + 1)
        return float(unit_ball * self.level ** (n / 2) / np.sqrt(np.linalg.det(self.P)))

    def describe(self) -> dict:
        """V as monomials of ``x - shift`` (exponents in ``state_order``) and their coefficients."""
        n = len(self.shift)
        monomials, coefficients = [], []
        for i in range(n):
            for j in range(i, n):
                e = [0] * n
                e[i] += 1
                e[j] += 1
                monomials.append(e)
                coefficients.append(float(self.P[i, i] if i == j else 2 * self.P[i, j]))
        return {"name": self.name, "proven": self.proven, "caveat": self.caveat, "method": self.method,
                "level": self.level,
                "V": {"form": "sum_k coefficients[k] * prod_i (x_i - shift_i) ** monomials[k][i]",
                      "state_order": list(self.state_names), "shift": self.shift.tolist(),
                      "monomials": monomials, "coefficients": coefficients}}


def sample_check(closed_loop, x_star, S, rho: float, n: int, seed: int) -> int:
    """How many of ``n`` uniform points of ``{V <= rho}`` have ``Vdot >= 0`` (nonlinear model): an
    independent sampled cross-check of a certificate, not a proof."""
    if not rho > 0 or n <= 0:
        return 0
    rng = np.random.default_rng(seed)
    nx = len(x_star)
    d = rng.normal(size=(n, nx))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(size=(n, 1)) ** (1 / nx)
    L = np.linalg.cholesky(S)
    Z = np.linalg.solve(L.T, (np.sqrt(rho) * r * d).T).T
    F = np.asarray(closed_loop.function().map(n)((x_star + Z).T)).T
    vdot = 2 * np.einsum("ni,ij,nj->n", Z, S, F)
    return int(np.sum(vdot >= 0))


@dataclass(frozen=True, kw_only=True, eq=False)
class PolynomialCertificate:
    """``{V((x - shift) / scale) <= level}`` for a polynomial ``V`` (the ``lyapunov`` estimator's),
    in the same interface as :class:`QuadraticCertificate` for the volume estimator."""

    name: str
    shift: np.ndarray
    scale: np.ndarray
    V: "object"  # casroa.poly.polynomial.Polynomial in w = (x - shift) / scale
    level: float
    proven: bool
    method: str
    state_names: tuple[str, ...]
    caveat: str = ""

    def values(self, X) -> np.ndarray:
        W = (np.atleast_2d(np.asarray(X, dtype=float)) - self.shift) / self.scale
        return self.V(W)

    def contains(self, X) -> np.ndarray:
        return self.values(X) <= self.level

    def expression(self, x):
        """``V`` as a CasADi expression of the states ``x`` (floating-point coefficients)."""
        import casadi as ca

        w = (x - ca.DM(self.shift)) / ca.DM(self.scale)
        out = 0
        for e, c in self.V.terms.items():
            m = float(c)
            for i, k in enumerate(e):
                if k:
                    m = m * w[i] ** k
            out = out + m
        return out

    def volume(self) -> float:
        """Not in closed form for a polynomial ``V``: the volume estimator measures the set instead."""
        return float("nan")

    def describe(self) -> dict:
        exps = sorted(self.V.terms)
        return {"name": self.name, "proven": self.proven, "caveat": self.caveat, "method": self.method,
                "level": self.level,
                "V": {"form": "sum_k coefficients[k] * prod_i ((x_i - shift_i) / scale_i) ** monomials[k][i]",
                      "state_order": list(self.state_names), "shift": self.shift.tolist(),
                      "scale": self.scale.tolist(), "monomials": [list(e) for e in exps],
                      "coefficients": [float(self.V.terms[e]) for e in exps],
                      "coefficients_exact": [str(self.V.terms[e]) for e in exps]}}
