"""The one type of every certified set casroa produces: :class:`Certificate`.

A certificate is a set ``{x : V(x) <= level}`` that some argument places inside the region of
attraction of one closed loop.  Every producer returns it (the converged set, the SOS, interval,
robust and polynomial-V estimators) and every consumer reads only it (the volume estimator, the
figures, the report, the compiled stopping test):

- ``V`` behind a small protocol, :class:`LevelFunction`: a quadratic form
  (:class:`QuadraticV`) and a polynomial in scaled coordinates (:class:`PolynomialV`); any set
  that can evaluate a function of points fits it; one with a CasADi expression
  (``has_expression``) can also stop a simulation (a union of proven cells,
  :class:`casroa.certificates.cell_union.CellUnionV`, has none);
- ``level``, with the floating-point margin :data:`MARGIN` applied once, here, by
  :func:`certified_level`: what is certified is ``{V <= level}``;
- what it certifies (:class:`Certifies`) and its :class:`CertificateStatus`;
- how it was proven (``method``), what it rests on besides (``caveats``), the sampled
  cross-check (``check``), the wall time, and the producer's own record (``details``, anything
  with a ``summary()`` dict: the SOS levels tried, the shells proven, the search path).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from casroa.simulate.settings import count_outcomes

__all__ = ["MARGIN", "Certificate", "CertificateStatus", "Certifies", "LevelFunction", "PolynomialV", "QuadraticV",
           "SampledCheck", "certified_level", "cross_checked"]

log = logging.getLogger(__name__)

# A proven level is certified less this relative margin: V is then evaluated in floating point
# (numpy, and the compiled stopping test, possibly with fast-math), whose rounding must not carry a
# point past the proven level.
MARGIN = 1e-6


def certified_level(proven_level: float) -> float:
    """The level a certificate states for a proven one: :data:`MARGIN` below it (0 if none)."""
    return proven_level * (1 - MARGIN) if proven_level > 0 else 0.0


class Certifies(str, enum.Enum):
    """Whose closed loop the certificate is about.  Only ``PLANT`` certificates are certificates of
    the ROA that casroa simulates; ``TRUNCATION`` is the plant's Taylor truncation (an
    approximation of it, never a proof for it)."""

    PLANT = "plant"
    NOMINAL_MODEL = "nominal model"
    LEARNED_MODEL = "learned model"
    TRUNCATION = "Taylor truncation"


class CertificateStatus(str, enum.Enum):
    """How a producer's attempt ended.  ``PROVEN``: a proof of ``{V <= level}`` for the loop named by
    ``certifies``; ``VERIFIED``: checked, but resting on what ``caveats`` say (a Taylor truncation,
    a dropped equilibrium residual); every other status certifies nothing."""

    PROVEN = "proven"
    VERIFIED = "verified"
    UNVERIFIED = "unverified"
    NO_LEVEL = "no_level"
    NOT_PROVEN = "not_proven"
    NOT_POLYNOMIAL = "not_polynomial"
    TOO_LARGE = "too_large"
    CONTRADICTED = "contradicted"
    FAILED = "failed"


# The statuses where no proof was attempted on a V: there is no area to speak of (NaN, not 0).
_NOT_ATTEMPTED = (CertificateStatus.NOT_POLYNOMIAL, CertificateStatus.TOO_LARGE, CertificateStatus.FAILED)


class LevelFunction(Protocol):
    """What a certificate needs of its ``V``.  ``centre``: the point the slice cuts pass through."""

    centre: np.ndarray
    has_expression: bool  # ``expression`` gives a CasADi expression (else it raises: not a stopping test)

    def values(self, X) -> np.ndarray: ...

    def expression(self, x): ...

    def slice_boundary(self, level: float, indices: tuple[int, int], n: int = 400) -> np.ndarray: ...

    def slice_area(self, level: float, indices: tuple[int, int]) -> float: ...

    def volume(self, level: float) -> float: ...

    def export(self, state_names) -> dict: ...

    def describe(self, state_names) -> dict: ...


@dataclass(frozen=True, kw_only=True, eq=False)
class QuadraticV:
    """``V(x) = (x - centre)^T P (x - centre)``."""

    centre: np.ndarray
    P: np.ndarray
    has_expression = True

    def values(self, X) -> np.ndarray:
        D = np.atleast_2d(np.asarray(X, dtype=float)) - self.centre
        return np.einsum("ni,ij,nj->n", D, self.P, D)

    def expression(self, x):
        """``V`` as a CasADi expression of the states ``x`` (for a simulator's stopping test)."""
        import casadi as ca

        d = x - ca.DM(self.centre)
        return ca.bilin(ca.DM(self.P), d, d)

    def slice_boundary(self, level: float, indices: tuple[int, int], n: int = 400) -> np.ndarray:
        """The cut of ``{V <= level}`` by the plane of states ``indices`` through ``centre``, as a
        closed polygon (empty if the level is not positive)."""
        if not level > 0:
            return np.zeros((0, 2))
        i, j = indices
        L = np.linalg.cholesky(self.P[np.ix_([i, j], [i, j])])
        t = np.linspace(0, 2 * np.pi, n)
        return np.linalg.solve(L.T, np.sqrt(level) * np.vstack([np.cos(t), np.sin(t)])).T + self.centre[[i, j]]

    def slice_area(self, level: float, indices: tuple[int, int]) -> float:
        """``pi level / sqrt(det P_ij)``: the area of that cut."""
        i, j = indices
        return float(np.pi * max(level, 0.0) / np.sqrt(np.linalg.det(self.P[np.ix_([i, j], [i, j])])))

    def volume(self, level: float) -> float:
        """The ellipsoid's volume (the whole set, not only the part inside a domain)."""
        n = len(self.centre)
        unit_ball = math.pi ** (n / 2) / math.gamma(n / 2 + 1)
        return float(unit_ball * max(level, 0.0) ** (n / 2) / np.sqrt(np.linalg.det(self.P)))

    def export(self, state_names) -> dict:
        """V as monomials of ``x - shift`` (exponents in ``state_order``) and their coefficients."""
        n = len(self.centre)
        monomials, coefficients = [], []
        for i in range(n):
            for j in range(i, n):
                e = [0] * n
                e[i] += 1
                e[j] += 1
                monomials.append(e)
                coefficients.append(float(self.P[i, i] if i == j else 2 * self.P[i, j]))
        return {"form": "sum_k coefficients[k] * prod_i (x_i - shift_i) ** monomials[k][i]",
                "state_order": list(state_names), "shift": self.centre.tolist(), "monomials": monomials,
                "coefficients": coefficients}

    def describe(self, state_names) -> dict:
        """The fields an estimator summary shows of this ``V``."""
        return {"P": self.P, "centre": self.centre}


@dataclass(frozen=True, kw_only=True, eq=False)
class PolynomialV:
    """``V(x) = p((x - centre) / scale)`` for a polynomial ``p`` (a
    :class:`casroa.poly.polynomial.Polynomial`), with ``box`` (half-widths in ``w = (x - centre) /
    scale``) a box proven to contain the certified set: slice areas are measured over it."""

    centre: np.ndarray
    scale: np.ndarray
    p: Any
    box: tuple[float, ...]
    has_expression = True
    _areas: dict = field(default_factory=dict, repr=False)  # 160,000 evaluations of p per slice and level

    def values(self, X) -> np.ndarray:
        W = (np.atleast_2d(np.asarray(X, dtype=float)) - self.centre) / self.scale
        return self.p(W)

    def expression(self, x):
        """``V`` as a CasADi expression of the states ``x`` (floating-point coefficients)."""
        import casadi as ca

        w = (x - ca.DM(self.centre)) / ca.DM(self.scale)
        out = 0
        for e, c in self.p.terms.items():
            m = float(c)
            for i, k in enumerate(e):
                if k:
                    m = m * w[i] ** k
            out = out + m
        return out

    def slice_boundary(self, level: float, indices: tuple[int, int], n: int = 400) -> np.ndarray:
        """The cut's boundary for drawing: along ``n`` rays from ``centre``, the first radius past the level."""
        if not level > 0:
            return np.zeros((0, 2))
        i, j = indices
        t = np.linspace(0, 2 * np.pi, n)
        r = np.linspace(0, 1.5 * max(self.box), 2000)
        pts = []
        for a in t:
            W = np.zeros((r.size, len(self.centre)))
            W[:, i], W[:, j] = r * np.cos(a), r * np.sin(a)
            out = np.flatnonzero(self.p(W) > level)
            k = out[0] if out.size else r.size - 1
            pts.append(self.centre[[i, j]] + self.scale[[i, j]] * W[k, [i, j]])
        return np.array(pts)

    def slice_area(self, level: float, indices: tuple[int, int], n: int = 400) -> float:
        """The cut's area, from an ``n x n`` grid over the box (an estimate of a proven set's area)."""
        if not level > 0:
            return 0.0
        key = (level, tuple(indices), n)
        if key not in self._areas:
            i, j = indices
            bi, bj = self.box[i], self.box[j]
            a, b = np.meshgrid(np.linspace(-bi, bi, n), np.linspace(-bj, bj, n))
            W = np.zeros((a.size, len(self.centre)))
            W[:, i], W[:, j] = a.ravel(), b.ravel()
            self._areas[key] = float(np.mean(self.p(W) <= level) * 4 * bi * bj * self.scale[i] * self.scale[j])
        return self._areas[key]

    def volume(self, level: float) -> float:
        """Not in closed form for a polynomial ``V``: the volume estimator measures the set instead."""
        return float("nan")

    def export(self, state_names) -> dict:
        exps = sorted(self.p.terms)
        return {"form": "sum_k coefficients[k] * prod_i ((x_i - shift_i) / scale_i) ** monomials[k][i]",
                "state_order": list(state_names), "shift": self.centre.tolist(), "scale": self.scale.tolist(),
                "monomials": [list(e) for e in exps], "coefficients": [float(self.p.terms[e]) for e in exps],
                "coefficients_exact": [str(self.p.terms[e]) for e in exps]}

    def describe(self, state_names) -> dict:
        """The fields an estimator summary shows of this ``V``."""
        return {"V": self.export(state_names)}


@dataclass(frozen=True, kw_only=True)
class SampledCheck:
    """An independent cross-check of a proof, not part of it: ``points`` drawn in the proven set,
    ``violations`` of them where ``Vdot >= 0`` (must be 0)."""

    points: int
    violations: int


@dataclass(frozen=True, kw_only=True, eq=False)
class Certificate:
    """``{x : V(x) <= level}`` in the region of attraction of the closed loop ``certifies`` names,
    by ``method`` (``status`` PROVEN), or why not.  ``level`` already has :data:`MARGIN` applied;
    it is 0 when nothing is certified.  ``details``: the producer's own record (its ``summary()``
    is merged into :meth:`summary`)."""

    name: str
    V: LevelFunction | None
    level: float
    status: CertificateStatus
    certifies: Certifies = Certifies.PLANT
    method: str = ""
    caveats: tuple[str, ...] = ()
    message: str = ""
    check: SampledCheck | None = None
    wall_time: float = 0.0
    state_names: tuple[str, ...] = ()
    details: Any = None

    @property
    def proven(self) -> bool:
        """A proof (for the loop ``certifies`` names) of a set with positive level."""
        return self.status is CertificateStatus.PROVEN and self.level > 0

    @property
    def certified(self) -> bool:
        """Proven or verified, with a positive level: a set the volume estimator can measure."""
        return self.status in (CertificateStatus.PROVEN, CertificateStatus.VERIFIED) and self.level > 0

    @property
    def time_limited(self) -> bool:
        """A time limit (``time_budget_s``), not the producer's work budget, ended part of its search:
        the set then depends on the machine's speed (its ``details`` say so, where it has one)."""
        return bool(getattr(self.details, "time_limited", False))

    @property
    def of_plant(self) -> bool:
        """About the loop that is simulated (or its Taylor truncation), so measurable against it."""
        return self.certifies in (Certifies.PLANT, Certifies.TRUNCATION)

    @property
    def centre(self) -> np.ndarray:
        return self.V.centre

    def contains(self, X) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if self.V is None or not self.certified:
            return np.zeros(X.shape[0], dtype=bool)
        return self.V.values(X) <= self.level

    def expression(self, x):
        """``V`` as a CasADi expression: ``expression(x) <= level`` is the set (a stopping test)."""
        return self.V.expression(x)

    def boundary(self, slice_, n: int = 400) -> np.ndarray:
        """The cut of the set by ``slice_``'s plane through V's centre (a closed polygon, or empty)."""
        if self.V is None or not self.certified:
            return np.zeros((0, 2))
        return self.V.slice_boundary(self.level, slice_.indices, n)

    def area(self, slice_) -> float:
        """The cut's area (``slice_``'s plane through V's centre); NaN where no V was tried."""
        if slice_ is None or self.V is None or self.status in _NOT_ATTEMPTED:
            return float("nan")
        return self.V.slice_area(self.level if self.certified else 0.0, slice_.indices)

    def volume(self) -> float:
        return float("nan") if self.V is None else self.V.volume(self.level if self.certified else 0.0)

    @property
    def caveat(self) -> str:
        return "; ".join(self.caveats)

    def export(self) -> dict:
        """The JSON form: enough to re-evaluate the set without casroa."""
        return {"name": self.name, "status": self.status.value, "proven": self.proven, "caveat": self.caveat,
                "method": self.method, "level": self.level, "certifies": self.certifies.value,
                "V": None if self.V is None else self.V.export(self.state_names)}

    def summary(self, slice_=None) -> dict:
        """The estimator summary of ``summary.json``: the common fields, then the producer's own."""
        check = self.check or SampledCheck(points=0, violations=0)
        out = {"area": self.area(slice_), "status": self.status.value, "message": self.message, "level": self.level,
               "proven": self.proven, "certifies": self.certifies.value, "how": self.method or None,
               "caveat": self.caveat,
               "sampled_points": check.points, "sampled_violations": check.violations,
               "counts": count_outcomes([]), "n_simulated": 0,
               "wall_time_s": self.wall_time}
        if self.V is not None:
            out.update(self.V.describe(self.state_names))
        if self.details is not None:
            out.update(self.details.summary())
        out["certificate"] = self.export()
        return out


def cross_checked(certificate: Certificate, violations: int, points: int) -> Certificate:
    """``certificate`` with its sampled cross-check.  A proof the samples contradict is a bug (in
    the proof or in the model's evaluation): it is reported, and certifies nothing."""
    check = SampledCheck(points=points, violations=violations)
    if not violations:
        return replace(certificate, check=check)
    log.error("%s certificate contradicted: %d of %d sampled points of V <= %.6g have Vdot >= 0", certificate.name,
              violations, points, certificate.level)
    return replace(certificate, check=check, status=CertificateStatus.CONTRADICTED, level=0.0,
                   message=f"{violations} sampled points of the proven set have Vdot >= 0")
