"""The converged set: the neighbourhood of x* in which a trajectory is known to have converged.

SPEC.md: a sublevel set ``{(x-x*)^T P (x-x*) <= level}`` of a quadratic Lyapunov
function of the linearisation at ``x*`` whose level is *proven* to lie in the
region of attraction, never sampled:

- ``method = "interval"`` (the default, any closed loop the interval evaluator
  replays): contraction near ``x*`` and branch and bound beyond, in outward-rounded
  interval arithmetic (:mod:`casroa.interval.level`);
- ``method = "sos"`` (polynomial closed loops): the SOS program of
  :mod:`casroa.certificates.quadratic_sos` for this ``V``, accepted only if
  :func:`~casroa.certificates.quadratic_sos.check.check_certificate` (the floating-point
  filter) and then :func:`~casroa.certificates.quadratic_sos.exact_check.exact_check`
  (exact rational arithmetic) verify it.

``P`` is the LQR's ``S`` when the controller has one and ``S`` is a strict
Lyapunov matrix of the linearisation at ``x*`` (else the solution of
``(J + aI)^T P + P (J + aI) = -S``, ``a`` half the slowest decay rate); without
an LQR, the solution of ``J^T P + P J = -I``.  Nothing here depends on a seed.

An equilibrium whose linearisation is not Hurwitz but has no pole in the right half plane (non-
hyperbolic: Drake's star, whose linearisation is zero) is not refused: contraction cannot hold
there, so the level is the largest the SOS program of ``V = (x-x*)^T P (x-x*)`` proves with the
exact check (multiplier degrees raised until ``rho*``, ``P`` the problem's ``[certificate] P``, else
the identity), for polynomial loops; otherwise no converged set can be proven and it says why.
The result is a :class:`~casroa.certificates.certificate.Certificate` named
``converged_set``; the simulators stop a trajectory in it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from casroa.certificates.certificate import (
    Certificate,
    CertificateStatus,
    QuadraticV,
    certified_level,
)
from casroa.errors import CasroaError, InvalidSetting, ModelError, NonPolynomialError
from casroa.interval.level import LevelProofSettings, NoProvenLevel, prove_level

__all__ = ["CONVERGED_SET_METHODS", "ConvergedSetProof", "ConvergedSetSettings", "certificate_candidate",
           "describe_converged_set", "lyapunov_matrix", "prove_converged_set"]

log = logging.getLogger(__name__)

CONVERGED_SET_METHODS = ("interval", "sos")


@dataclass(frozen=True, kw_only=True)
class ConvergedSetSettings:
    """How the converged set's level is proven (the problem file's ``[target]`` table).

    Parameters
    ----------
    method : {"interval", "sos"}
        ``interval``: contraction and branch and bound in interval arithmetic, for any loop the
        interval evaluator replays; ``sos``: the SOS program of the same ``V``, polynomial loops
        only, accepted only when its exact check proves it.
    proof : LevelProofSettings
        The interval proof's settings (its keys sit in the same table).
    """

    method: str = "interval"
    proof: LevelProofSettings = field(default_factory=LevelProofSettings)

    def __post_init__(self):
        if self.method not in CONVERGED_SET_METHODS:
            raise InvalidSetting("method", f"one of {', '.join(CONVERGED_SET_METHODS)}", self.method)


@dataclass(frozen=True, kw_only=True)
class ConvergedSetProof:
    """How the converged set's level was proven: ``proof_method`` (interval or sos), ``how`` in
    words, where ``P`` came from, and the time the proof took."""

    proof_method: str
    how: str
    P_source: str
    proof_time_s: float

    def summary(self) -> dict:
        return {"P_source": self.P_source, "proof_method": self.proof_method, "proof_time_s": self.proof_time_s}


def describe_converged_set(converged_set: Certificate) -> dict:
    """The ``converged_set`` block of ``summary.json``."""
    d: ConvergedSetProof = converged_set.details
    return {"centre": converged_set.V.centre.tolist(), "P": converged_set.V.P.tolist(), "P_source": d.P_source,
            "level": converged_set.level, "proof_method": d.proof_method, "how": d.how,
            "proof_time_s": d.proof_time_s, "proven": converged_set.proven, "certificate": converged_set.export()}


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


def _sos_level(closed_loop, x_star: np.ndarray, P: np.ndarray) -> tuple[float, str, bool]:
    # Imported here: cvxpy is loaded only when an SOS converged set is asked for.
    from casroa.certificates.quadratic_sos.check import check_certificate
    from casroa.certificates.quadratic_sos.exact_check import exact_check
    from casroa.certificates.quadratic_sos.program import build_program
    from casroa.certificates.quadratic_sos.solve import solve_program
    from casroa.poly.extract import loop_polynomials

    scale = 1 / np.sqrt(np.diag(P))
    polys, _, _, residual = loop_polynomials(closed_loop, x_star, None, scale)
    Pw = P * np.outer(scale, scale)
    prog = build_program(polys, Pw, lambda_degree=1)
    sol = solve_program(prog)
    chk = check_certificate(polys, Pw, prog, sol.rho, sol.lam, sol.grams)
    if not chk.verified:
        raise NoProvenLevel(f"the SOS certificate for the target set is not verified: {chk.reason}")
    exact = exact_check(loop_polynomials(closed_loop, x_star, None, scale, exact=True)[0], P, prog, sol.rho,
                        sol.lam, sol.grams, scale=scale, equilibrium_residual=residual)
    if not exact.proven:
        raise NoProvenLevel(f"the SOS certificate for the target set fails the exact check: {exact.reason}")
    how = f"SOS (lambda degree 1), {exact.reason}" + (f"; not covered: {exact.not_covered}" if exact.not_covered else "")
    return sol.rho, how, not exact.not_covered


def certificate_candidate(equilibrium, P: np.ndarray | None, P_source: str = "") -> tuple[np.ndarray, str]:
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


def _non_hyperbolic_set(closed_loop, equilibrium, P, P_source: str, max_level: float) -> Certificate:
    """The converged set of a non-hyperbolic equilibrium: the SOS certificate of ``V``, proven
    exactly (see the module docstring)."""
    from casroa.certificates.quadratic_sos.estimator import SosSettings, certify_roa

    t0 = time.perf_counter()
    if P is None:
        P, P_source = np.eye(len(equilibrium.x_star)), "the identity (the linearisation at x* gives no P)"
    P = np.asarray(P, dtype=float)
    P = 0.5 * (P + P.T)
    why = f"the linearisation at x* has poles {equilibrium.poles.tolist()} on the imaginary axis (non-hyperbolic)"
    try:
        sos = certify_roa(closed_loop, equilibrium.x_star, P, SosSettings(n_starts=20, max_level=max_level))
    except NonPolynomialError as exc:
        raise NoProvenLevel(f"{why}: contraction cannot hold there, and the SOS proof needs a polynomial loop "
                            f"({str(exc).split(', so')[0]}); no converged set can be proven for it") from None
    except CasroaError as exc:
        raise NoProvenLevel(f"{why}, so only an SOS proof can show it stable, and there is none: {exc}") from None
    if not sos.proven:
        raise NoProvenLevel(f"{why}, and the SOS program proves no level of V ({sos.status.value}: "
                            f"{sos.message or sos.caveat})")
    capped = sos.level >= 0.99 * max_level
    how = (f"{sos.method} (non-hyperbolic equilibrium: contraction cannot hold, the SOS proof is exact"
           + (f"; the level is capped at [target] max_level = {max_level:g}" if capped else "") + ")")
    details = ConvergedSetProof(proof_method="sos", how=how, P_source=P_source, proof_time_s=time.perf_counter() - t0)
    return Certificate(name="converged_set", V=QuadraticV(centre=equilibrium.x_star.copy(), P=P), level=sos.level,
                       status=CertificateStatus.PROVEN, method=f"sos: {how}", wall_time=details.proof_time_s,
                       state_names=tuple(closed_loop.state_names), details=details)


def prove_converged_set(closed_loop, equilibrium, *, P: np.ndarray | None = None, P_source: str = "",
                        settings: ConvergedSetSettings = ConvergedSetSettings()) -> Certificate:
    """The converged neighbourhood of ``equilibrium`` (see the module docstring).

    ``P``: a candidate matrix (the LQR's ``S``); it is used only if it is a strict Lyapunov
    matrix of the linearisation at ``x*`` (and as it is for a non-hyperbolic one).  Raises
    :class:`ModelError` if ``x*`` is unstable (a pole in the right half plane) and
    :class:`NoProvenLevel` if no level can be proven.
    """
    if equilibrium.non_hyperbolic:
        return _non_hyperbolic_set(closed_loop, equilibrium, P, P_source, settings.proof.max_level)
    if not equilibrium.stable:
        raise ModelError(f"the equilibrium {equilibrium.x_star.tolist()} is not locally stable "
                         f"(poles {equilibrium.poles.tolist()}): it has no region of attraction")
    t0 = time.perf_counter()
    P, P_source = certificate_candidate(equilibrium, P, P_source)
    xs = equilibrium.x_star.copy()
    if settings.method == "sos":
        try:
            level, how, complete = _sos_level(closed_loop, xs, P)
        except CasroaError as exc:
            raise NoProvenLevel(f"method 'sos': {exc}") from None
    else:
        proof = prove_level(closed_loop.rhs, closed_loop.x, xs, P, settings.proof)
        level, how, complete = proof.level, proof.method, True
    details = ConvergedSetProof(proof_method=settings.method, how=how, P_source=P_source,
                                proof_time_s=time.perf_counter() - t0)
    return Certificate(name="converged_set", V=QuadraticV(centre=xs, P=P), level=certified_level(level),
                       status=CertificateStatus.PROVEN if complete else CertificateStatus.VERIFIED,
                       method=f"{settings.method}: {how}", caveats=() if complete else ("f(x*) dropped",),
                       wall_time=details.proof_time_s, state_names=tuple(closed_loop.state_names), details=details)
