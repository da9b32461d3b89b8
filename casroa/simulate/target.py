"""The neighbourhood of x* in which a trajectory is known to have converged.

SPEC.md: a sublevel set ``{(x-x*)^T P (x-x*) <= level}`` of a quadratic Lyapunov
function of the linearisation at ``x*`` whose level is *proven* to lie in the
region of attraction, never sampled:

- ``method = "interval"`` (the default, any closed loop the interval evaluator
  replays): contraction near ``x*`` and branch and bound beyond, in outward-rounded
  interval arithmetic (:mod:`casroa.interval.level`);
- ``method = "sos"`` (polynomial closed loops): the SOS program of
  :mod:`casroa.sos` for this ``V``, accepted only if :func:`check_certificate`
  (the floating-point filter) and then :func:`casroa.sos.exact.exact_check` (exact
  rational arithmetic) verify it.

``P`` is the LQR's ``S`` when the controller has one and ``S`` is a strict
Lyapunov matrix of the linearisation at ``x*`` (else the solution of
``(J + aI)^T P + P (J + aI) = -S``, ``a`` half the slowest decay rate); without
an LQR, the solution of ``J^T P + P J = -I``.  Nothing here depends on a seed.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from casroa.control.controllers import ClosedLoop
from casroa.control.equilibrium import Equilibrium
from casroa.errors import CasroaError, ModelError
from casroa.interval.level import LevelProofSettings, NoProvenLevel, prove_level
from casroa.roa.certificate import QuadraticCertificate, ellipse_slice

__all__ = ["TARGET_METHODS", "CertifiedTarget", "TargetSet", "TargetSettings", "local_target"]

log = logging.getLogger(__name__)

TARGET_METHODS = ("interval", "sos")


@dataclass(frozen=True, kw_only=True)
class TargetSettings:
    """How the level is proven (see the module docstring); ``proof`` tunes the interval method."""

    method: str = "interval"
    proof: LevelProofSettings = field(default_factory=LevelProofSettings)

    def __post_init__(self):
        if self.method not in TARGET_METHODS:
            raise ModelError(f"method must be one of {', '.join(TARGET_METHODS)}, got {self.method!r}")


@dataclass(frozen=True, kw_only=True, eq=False)
class TargetSet:
    """``{x : (x - centre)^T P (x - centre) <= level}``, with how ``level`` was proven."""

    centre: np.ndarray
    P: np.ndarray
    level: float
    method: str = ""
    how: str = ""
    P_source: str = ""
    proof_time_s: float = 0.0
    proven: bool = True  # False: proven only up to what ``how`` says is not covered

    def contains(self, X) -> np.ndarray:
        D = np.atleast_2d(X) - self.centre
        return np.einsum("ni,ij,nj->n", D, self.P, D) <= self.level

    def expression(self, x: ca.SX) -> ca.SX:
        d = x - ca.DM(self.centre)
        return ca.bilin(ca.DM(self.P), d, d)

    def slice_boundary(self, indices: tuple[int, int], n: int = 200) -> np.ndarray:
        """The set's cut by the plane of states ``indices`` through its centre, as a closed polygon."""
        return ellipse_slice(self.P, self.centre, self.level, indices, n)

    def certificate(self, state_names) -> QuadraticCertificate:
        """The converged set is itself a certificate (it lies in the ROA)."""
        return QuadraticCertificate(name="converged_set", shift=self.centre, P=self.P, level=self.level,
                                    proven=self.proven, method=f"{self.method}: {self.how}",
                                    state_names=tuple(state_names), caveat="" if self.proven else "f(x*) dropped")

    def describe(self) -> dict:
        return {"centre": self.centre.tolist(), "P": self.P.tolist(), "P_source": self.P_source,
                "level": self.level, "proof_method": self.method, "how": self.how,
                "proof_time_s": self.proof_time_s, "proven": self.proven}


@dataclass(frozen=True, kw_only=True, eq=False)
class CertifiedTarget:
    """The converged set joined by proven certificates of the same closed loop: a trajectory that
    enters any of them is proven to converge, so it can stop there.  ``expression(x) <= level``
    is ``min_k V_k(x) / level_k <= 1`` (the converged set among the ``k``)."""

    base: TargetSet
    certificates: tuple = ()
    level: float = 1.0

    @property
    def centre(self) -> np.ndarray:
        return self.base.centre

    @property
    def P(self) -> np.ndarray:
        return self.base.P

    def contains(self, X) -> np.ndarray:
        out = self.base.contains(X)
        for c in self.certificates:
            out = out | c.contains(X)
        return out

    def expression(self, x: ca.SX) -> ca.SX:
        out = self.base.expression(x) / self.base.level
        for c in self.certificates:
            out = ca.fmin(out, c.expression(x) / c.level)
        return out


def lyapunov_matrix(J: np.ndarray, Q: np.ndarray | None = None) -> np.ndarray:
    """``P`` with ``J^T P + P J = -Q`` (``Q = I`` if None), symmetrised."""
    Q = np.eye(J.shape[0]) if Q is None else Q
    P = scipy.linalg.solve_continuous_lyapunov(J.T, -Q)
    return 0.5 * (P + P.T)


def _is_lyapunov_matrix(P: np.ndarray, J: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return False
    return bool(np.linalg.eigvalsh(P @ J + J.T @ P).max() < 0)


def _sos_level(closed_loop: ClosedLoop, x_star: np.ndarray, P: np.ndarray) -> tuple[float, str, bool]:
    # Imported here: cvxpy is loaded only when an SOS target is asked for.
    from casroa.sos.check import check_certificate
    from casroa.sos.certify import shifted_polynomials
    from casroa.sos.exact import exact_check
    from casroa.sos.program import build_program
    from casroa.sos.solve import solve_program

    scale = 1 / np.sqrt(np.diag(P))
    polys, _, _, residual = shifted_polynomials(closed_loop, x_star, None, scale)
    Pw = P * np.outer(scale, scale)
    prog = build_program(polys, Pw, lambda_degree=1)
    sol = solve_program(prog)
    chk = check_certificate(polys, Pw, prog, sol.rho, sol.lam, sol.grams)
    if not chk.verified:
        raise NoProvenLevel(f"the SOS certificate for the target set is not verified: {chk.reason}")
    exact = exact_check(shifted_polynomials(closed_loop, x_star, None, scale, exact=True)[0], P, prog, sol.rho,
                        sol.lam, sol.grams, scale=scale, equilibrium_residual=residual)
    if not exact.proven:
        raise NoProvenLevel(f"the SOS certificate for the target set fails the exact check: {exact.reason}")
    how = f"SOS (lambda degree 1), {exact.reason}" + (f"; not covered: {exact.not_covered}" if exact.not_covered else "")
    return sol.rho, how, not exact.not_covered


def certificate_candidate(equilibrium: Equilibrium, P: np.ndarray | None, P_source: str = "") -> tuple[np.ndarray, str]:
    """The ``P`` of a quadratic ``V`` for ``equilibrium``: ``P`` itself (the LQR's ``S``) if it is a
    strict Lyapunov matrix of the linearisation there, else the shifted Lyapunov equation's
    solution for it; ``J^T P + P J = -I`` without one."""
    J = equilibrium.jacobian
    if P is None:
        P, P_source = lyapunov_matrix(J), "J^T P + P J = -I at x*"
    else:
        S = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
        if _is_lyapunov_matrix(S, J):
            P = S
        else:
            # S still carries the design's scaling of the states, which -I would throw away; the
            # shift by half the slowest decay rate keeps V decreasing at a rate of its own (on the
            # learned test problem's re-designed loop: target extents 10x those of the unshifted P).
            a = 0.5 * float(-equilibrium.poles.real.max())
            log.info("%s is not a Lyapunov matrix of the linearisation at x*: using (J + aI)^T P + P (J + aI) = -S",
                     P_source)
            P = lyapunov_matrix(J + a * np.eye(J.shape[0]), S)
            P_source = f"(J + aI)^T P + P (J + aI) = -S at x*, a = {a:.4g} (S: {P_source}, not a Lyapunov matrix there)"
    return P, P_source


def local_target(closed_loop: ClosedLoop, equilibrium: Equilibrium, *, P: np.ndarray | None = None,
                 P_source: str = "", settings: TargetSettings = TargetSettings()) -> TargetSet:
    """The converged neighbourhood of ``equilibrium`` (see the module docstring).

    ``P``: a candidate matrix (the LQR's ``S``); it is used only if it is a strict Lyapunov
    matrix of the linearisation at ``x*``.  Raises :class:`ModelError` if ``x*`` is not
    locally stable and :class:`NoProvenLevel` if no level can be proven.
    """
    if not equilibrium.stable:
        raise ModelError(f"the equilibrium {equilibrium.x_star.tolist()} is not locally stable "
                         f"(poles {equilibrium.poles.tolist()}): it has no region of attraction")
    t0 = time.perf_counter()
    P, P_source = certificate_candidate(equilibrium, P, P_source)
    xs = equilibrium.x_star.copy()
    if settings.method == "sos":
        try:
            level, how, proven = _sos_level(closed_loop, xs, P)
        except CasroaError as exc:
            raise NoProvenLevel(f"method 'sos': {exc}") from None
        level *= 1 - 1e-6  # the simulator's own rounding of V must not carry a point past the proven level
        return TargetSet(centre=xs, P=P, level=level, method="sos", how=how, P_source=P_source,
                         proof_time_s=time.perf_counter() - t0, proven=proven)
    proof = prove_level(closed_loop.rhs, closed_loop.x, xs, P, settings.proof)
    level = proof.level * (1 - 1e-6)
    return TargetSet(centre=xs, P=P, level=level, method="interval", how=proof.method, P_source=P_source,
                     proof_time_s=time.perf_counter() - t0)
