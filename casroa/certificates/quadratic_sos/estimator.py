"""The certified ROA: ``{V <= rho}``, ``V = (x-x*)^T S (x-x*)``, by SOS, checked twice,
with an upper bound on what any certificate for this ``V`` could reach."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.certificates.certificate import (
    Certificate,
    CertificateStatus,
    Certifies,
    QuadraticV,
    certified_level,
)
from casroa.certificates.quadratic_sos.check import check_certificate
from casroa.certificates.quadratic_sos.exact_check import exact_check
from casroa.certificates.quadratic_sos.program import build_program
from casroa.certificates.quadratic_sos.solve import solve_program
from casroa.certificates.sampled_check import sample_check
from casroa.certificates.upper_bound import level_upper_bound
from casroa.errors import InvalidSetting, NonPolynomialError
from casroa.interrupts import check as check_interrupt
from casroa.poly.extract import loop_polynomials
from casroa.poly.polynomial import Polynomial
from casroa.progress import step as report_step
from casroa.sdp.size import SdpTooLarge

__all__ = ["SosLevel", "SosProof", "SosSettings", "certify_roa", "failed_sos"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SosSettings:
    """The SOS program of the largest ``{V <= rho}`` and its checks.

    Parameters
    ----------
    lambda_degrees : list or "auto"
        Multiplier degrees to try, each one SDP; ``"auto"`` (the default, an empty list in Python):
        degrees 1, 2, ... until ``rho`` is within ``rho_gap`` (relative) of the bound ``rho*``, a
        degree gains less than ``rho_gap`` over the one before, ``max_lambda_degree`` is reached,
        or the next degree's program is refused for its size (``max_memory_gb``); where a
        ``time_budget_s`` is given, also where the next degree would pass it (its cost taken as
        the last degree's times the growth from the one before: an estimate, so a soft limit).
    max_lambda_degree : int
        The highest degree ``"auto"`` tries.
    time_budget_s : float or None
        A time limit (s); absent by default.  ``"auto"`` tries no degree that would pass it, and a
        search it stops says so (``time_limited``), with a warning in the table: such a result
        depends on how fast and how busy the machine is.
    rho_gap : float
        Relative closeness to ``rho*`` (or gain over the last degree) at which ``"auto"`` stops.
    multiplier : {"scaled", "identity"}
        The positive factor on ``V - rho``: ``(w^T w)^d`` with ``w = diag(sqrt(S_ii)) (x - x*)``
        (every state at the scale V gives it) or ``(x^T x)^d`` (the textbook form); both give valid
        certificates, and on the quadrotor ``"scaled"`` reaches rho* already with a degree-1 lambda.
    solver : {"CLARABEL", "SCS"}
        The SDP solver (SCS is also the fallback when Clarabel fails).
    backoff : float
        The kept level is ``(1 - backoff)`` of the SDP optimum, re-solved for a Gram margin.
    use_symmetry : bool
        Split the Gram matrix by the loop's sign symmetries (exact; smaller SDPs).
    n_check_points : int
        Points of the set where ``Vdot < 0`` is checked by sampling (a cross-check).
    n_starts : int
        IPOPT starts of the bound ``rho*`` (a point with ``Vdot >= 0``).
    rho_max_iter : int
        IPOPT iterations per start of ``rho*``: a start not converged by then is dropped (a start
        that converges within them is the same whatever the limit).  Here ``rho*`` also decides
        where ``"auto"`` stops, so a lower limit that drops the best start can change the degrees
        tried and the level kept.
    taylor_degree : int
        If set, a closed loop that is not polynomial is replaced by its Taylor truncation at x* (an
        explicit approximation, reported as such: it certifies the truncation); else it is refused.
    seed : int
        Of the sampled checks and the IPOPT starts (the problem's seed).
    max_memory_gb : float
        A program needing more is refused with its size (0: half this machine's memory).
    max_level : float
        The largest ``rho`` sought where the program is otherwise unbounded (``V`` decreasing on
        every level the program can see, as for ``x' = -x^3``); infinite: no cap, and such a
        program fails with a message that names this key.
    """

    lambda_degrees: tuple[int, ...] = ()
    max_lambda_degree: int = 8
    time_budget_s: float | None = None
    rho_gap: float = 1e-3
    multiplier: str = "scaled"
    solver: str = "CLARABEL"
    backoff: float = 5e-4
    use_symmetry: bool = True
    n_check_points: int = 100_000
    n_starts: int = 40
    rho_max_iter: int = 1000
    taylor_degree: int | None = None
    seed: int = 0
    max_memory_gb: float = 0.0
    max_level: float = math.inf

    def __post_init__(self):
        object.__setattr__(self, "lambda_degrees", tuple(int(d) for d in self.lambda_degrees))
        if self.lambda_degrees and min(self.lambda_degrees) < 0:
            raise InvalidSetting("lambda_degrees", "'auto' or a list of degrees >= 0", self.lambda_degrees)
        if not (isinstance(self.max_lambda_degree, int) and self.max_lambda_degree >= 1):
            raise InvalidSetting("max_lambda_degree", "an integer >= 1", self.max_lambda_degree)
        if not self.max_memory_gb >= 0:
            raise InvalidSetting("max_memory_gb", ">= 0 (0: half this machine's memory)", self.max_memory_gb)
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise InvalidSetting("time_budget_s", "> 0 or absent", self.time_budget_s)
        if not 0 <= self.rho_gap < 1:
            raise InvalidSetting("rho_gap", "in [0, 1)", self.rho_gap)
        if self.multiplier not in ("scaled", "identity"):
            raise InvalidSetting("multiplier", "'scaled' or 'identity'", self.multiplier)
        if self.solver not in ("CLARABEL", "SCS"):
            raise InvalidSetting("solver", "'CLARABEL' or 'SCS'", self.solver)
        if not 0 <= self.backoff < 0.5:
            raise InvalidSetting("backoff", "in [0, 0.5)", self.backoff)
        if not self.max_level > 0:
            raise InvalidSetting("max_level", "a positive number (inf: none)", self.max_level)
        if not (isinstance(self.rho_max_iter, int) and not isinstance(self.rho_max_iter, bool)
                and self.rho_max_iter >= 1):
            raise InvalidSetting("rho_max_iter", "an integer >= 1", self.rho_max_iter)


@dataclass(frozen=True, kw_only=True)
class SosLevel:
    """One multiplier degree: the SDP optimum, the kept level, the checks and the costs."""

    lambda_degree: int
    d: int
    rho_opt: float
    rho: float
    verified: bool
    check: dict
    sampled_points: int
    sampled_violations: int
    basis_size: int
    basis_size_full: int
    blocks: list
    n_lambda_terms: int
    n_constraints: int
    build_time_s: float
    solve_time_s: float
    solver: str
    status: str
    exact: dict | None = None  # casroa.certificates.quadratic_sos.exact_check.ExactCheck, run when the float rule passes

    @property
    def proven(self) -> bool:
        """Exact in every part: identity, Gram PSD, local precondition, nothing left uncovered."""
        return bool(self.verified and self.exact and self.exact["proven"] and not self.exact["not_covered"])


@dataclass(frozen=True, kw_only=True, eq=False)
class SosProof:
    """The SOS estimator's record: every multiplier degree tried, the kept ``rho`` (0 if none is
    verified), the bound ``rho*`` and the point that gives it, what was approximated."""

    levels: tuple[SosLevel, ...]
    rho: float
    verified: bool
    rho_upper: float
    upper_point: np.ndarray | None
    approximation: str
    truncated: bool  # the model was replaced by its Taylor truncation (``approximation``)
    polynomial_error: float
    equilibrium_residual: float
    symmetry: list
    settings: SosSettings
    time_limited: bool = False  # "auto" stopped by ``time_budget_s``, not by its work

    @property
    def best_level(self) -> SosLevel:
        return _kept_level(self.levels)

    @property
    def proven(self) -> bool:
        """Exact in every part, for the model itself (not a truncation)."""
        return bool(self.levels) and self.verified and not self.truncated and self.best_level.proven

    def summary(self) -> dict:
        return {
            "rho": self.rho,
            "verified": self.verified,
            # What the exact check of the kept level does not cover ("" if nothing, None if not run).
            "not_covered": (self.best_level.exact or {}).get("not_covered") if self.levels else None,
            "rho_upper": self.rho_upper,
            "rho_over_rho_upper": self.rho / self.rho_upper if self.rho_upper and np.isfinite(self.rho_upper) else None,
            "upper_point": None if self.upper_point is None else self.upper_point.tolist(),
            "approximation": self.approximation,
            "truncated": self.truncated,
            "polynomial_error": self.polynomial_error,
            "equilibrium_residual": self.equilibrium_residual,
            "symmetry_generators": self.symmetry,
            "levels": [{**asdict(lv), "proven": lv.proven} for lv in self.levels],
            "time_limited": self.time_limited,
            "settings": asdict(self.settings),
        }


def _certificate(proof: SosProof, x_star, S, certifies: Certifies, status_message: str, wall_time: float,
                 names) -> Certificate:
    """The certified set, if verified: proven only where every part is exact for the model itself (a
    Taylor truncation certifies the truncation, not the model)."""
    base = dict(name="sos", V=QuadraticV(centre=x_star, P=S), wall_time=wall_time, state_names=names,
                details=proof, certifies=Certifies.TRUNCATION if proof.truncated and certifies is Certifies.PLANT
                else certifies, message=status_message)
    if not (proof.verified and proof.rho > 0):
        return Certificate(level=0.0, status=CertificateStatus.UNVERIFIED, **base)
    best = proof.best_level
    ex = best.exact or {}
    method = (f"SOS, lambda degree {best.lambda_degree}, " + ("proven in exact rational arithmetic"
              if ex.get("proven") else "checked by the floating-point rule and sampling")
              + (f" (not covered: {ex['not_covered']})" if ex.get("not_covered") else "")
              + (f"; {proof.approximation}" if proof.truncated else ""))
    caveats = (() if proof.proven else ("a Taylor truncation",) if proof.truncated else
               ("f(x*) dropped",) if ex.get("not_covered") else ("a floating-point check only",))
    return Certificate(level=certified_level(proof.rho), method=method, caveats=caveats,
                       status=CertificateStatus.PROVEN if proof.proven else CertificateStatus.VERIFIED, **base)


def _kept_level(levels) -> SosLevel:
    """The level a result keeps: the largest verified one (else the largest)."""
    verified = [lv for lv in levels if lv.verified]
    return max(verified or levels, key=lambda lv: lv.rho)


def _lowest_degree(polys: list[Polynomial], S: np.ndarray) -> int:
    """The lowest degree of ``Vdot = 2 w^T S f`` (2 unless the linearisation is degenerate)."""
    V = Polynomial.quadratic_form(S)
    Vdot = V.along(polys)
    big = max((abs(c) for c in Vdot.terms.values()), default=0.0)
    degrees = [sum(e) for e, c in Vdot.terms.items() if abs(c) > 1e-12 * big]
    return max(2, min(degrees, default=2))


def certify_roa(closed_loop, x_star, S, settings: SosSettings = SosSettings(), *,
                certifies: Certifies = Certifies.PLANT) -> Certificate:
    """Build, solve and check the SOS program for each multiplier degree; keep the best verified level.
    ``certifies``: the loop ``closed_loop`` is (the plant, or the model without the disturbance).
    Raises :class:`~casroa.errors.NonPolynomialError` for a loop that is not polynomial (without
    ``taylor_degree``) and :class:`~casroa.sdp.size.SdpTooLarge` when even the first program is too
    large; :func:`failed_sos` turns those into a certificate's status."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    S = np.asarray(S, dtype=float)
    S = 0.5 * (S + S.T)  # V sees only the symmetric part; the certificate is stated for it
    # In w = D^-1 (x - x*), V = w^T (D S D) w: the same level sets, the same rho.
    scale = 1 / np.sqrt(np.diag(S)) if settings.multiplier == "scaled" else np.ones(len(x_star))
    polys, err, approx, eq_res = loop_polynomials(closed_loop, x_star, settings.taylor_degree, scale)
    truncated = not approx.startswith("none")  # the one place the text is read: every other reads the flag
    Sw = S * np.outer(scale, scale)
    levels = []
    gens = []
    auto = not settings.lambda_degrees
    exact_polys = None
    rho_upper, upper_point = None, None
    refused = ""
    time_limited = False
    order = _lowest_degree(polys, Sw)
    for deg in (range(1, settings.max_lambda_degree + 1) if auto else settings.lambda_degrees):
        check_interrupt()
        report_step(f"lambda degree {deg}")
        if auto and levels:
            if rho_upper is None:  # the bound the search aims at, found once a first level guides it
                rho_upper, upper_point = level_upper_bound(closed_loop, x_star, S,
                                                           guess_level=max(levels[-1].rho, 1e-9),
                                                           n_starts=settings.n_starts, seed=settings.seed,
                                                           order=order, max_iter=settings.rho_max_iter)
            kept = max((lv.rho for lv in levels if lv.verified), default=0.0)
            before = max((lv.rho for lv in levels[:-1] if lv.verified), default=0.0)
            costs = [lv.build_time_s + lv.solve_time_s for lv in levels]
            # The next degree costs at least the last one, times the growth from the one before.
            cost = costs[-1] * (max(1.0, costs[-1] / costs[-2]) if len(costs) > 1 and costs[-2] > 0 else 1.0)
            if kept >= (1 - settings.rho_gap) * rho_upper:
                log.info("lambda degree %d: rho within %.3g of rho* = %.6g; stopping", deg - 1, settings.rho_gap,
                         rho_upper)
                break
            if before > 0 and kept <= before * (1 + settings.rho_gap):
                log.info("lambda degree %d gained less than %.3g over degree %d; stopping", deg - 1, settings.rho_gap,
                         deg - 2)
                break
            if settings.time_budget_s is not None and time.perf_counter() - t0 + cost > settings.time_budget_s:
                time_limited = True
                log.info("lambda degree %d would pass the time budget (%.0f s); stopping", deg,
                         settings.time_budget_s)
                break
        try:
            prog = build_program(polys, Sw, lambda_degree=deg, use_symmetry=settings.use_symmetry,
                                 max_memory_gb=settings.max_memory_gb)
        except SdpTooLarge as exc:
            if not levels:
                raise
            log.info("lambda degree %d: %s; stopping", deg, exc)
            refused = f"lambda degree {deg} not tried: {exc}"
            break
        gens = [g.tolist() for g in prog.generators]
        sol = solve_program(prog, solver=settings.solver, backoff=settings.backoff, max_level=settings.max_level)
        chk = check_certificate(polys, Sw, prog, sol.rho, sol.lam, sol.grams)
        bad = sample_check(closed_loop, x_star, S, sol.rho, settings.n_check_points, settings.seed)
        exact = None
        if chk.verified and bad == 0:  # the float rule is the fast filter; the proof comes after it
            if exact_polys is None:
                exact_polys = (loop_polynomials(closed_loop, x_star, None, scale, exact=True)[0]
                               if not truncated else polys)
            exact = exact_check(exact_polys, S, prog, sol.rho, sol.lam, sol.grams, scale=scale,
                                equilibrium_residual=eq_res)
            log.info("lambda degree %d: exact check %s in %.2f s: %s", deg, exact.proven, exact.time_s, exact.reason)
        levels.append(SosLevel(
            lambda_degree=deg, d=prog.d, rho_opt=sol.rho_opt, rho=sol.rho,
            verified=chk.verified and bad == 0 and exact is not None and exact.proven, exact=None if exact is None
            else asdict(exact),
            check=asdict(chk), sampled_points=settings.n_check_points, sampled_violations=bad,
            basis_size=prog.basis_size, basis_size_full=prog.n_basis_full, blocks=[len(b) for b in prog.blocks],
            n_lambda_terms=len(prog.lambda_basis), n_constraints=len(prog.support), build_time_s=prog.build_time,
            solve_time_s=sol.solve_time, solver=sol.solver, status=sol.status))
        log.info("lambda degree %d: rho %.6g (optimum %.6g), verified %s, %s", deg, sol.rho, sol.rho_opt,
                 levels[-1].verified, chk.reason)
    best = _kept_level(levels)
    if rho_upper is None:
        rho_upper, upper_point = level_upper_bound(closed_loop, x_star, S, guess_level=max(best.rho, 1e-9),
                                                   n_starts=settings.n_starts, seed=settings.seed, order=order,
                                                   max_iter=settings.rho_max_iter)
    proof = SosProof(levels=tuple(levels), rho=best.rho if best.verified else 0.0, verified=best.verified,
                     rho_upper=rho_upper, upper_point=upper_point, approximation=approx, truncated=truncated,
                     polynomial_error=err, equilibrium_residual=eq_res, symmetry=gens, settings=settings,
                     time_limited=time_limited)
    message = "; ".join(m for m in ("" if best.verified else "no multiplier degree gave a verified certificate",
                                    refused) if m)
    return _certificate(proof, x_star, S, certifies, message, time.perf_counter() - t0,
                        tuple(closed_loop.state_names))


def failed_sos(exc: Exception, x_star, S, settings: SosSettings, certifies: Certifies, names) -> Certificate:
    """The certificate of an SOS estimate that could not be tried: not polynomial, too large, or
    another error of the program (its message kept)."""
    status = (CertificateStatus.NOT_POLYNOMIAL if isinstance(exc, NonPolynomialError) else
              CertificateStatus.TOO_LARGE if isinstance(exc, SdpTooLarge) else CertificateStatus.FAILED)
    proof = SosProof(levels=(), rho=0.0, verified=False, rho_upper=float("nan"), upper_point=None, approximation="",
                     truncated=False, polynomial_error=float("nan"), equilibrium_residual=float("nan"), symmetry=[],
                     settings=settings)
    return Certificate(name="sos", V=QuadraticV(centre=np.asarray(x_star, dtype=float), P=np.asarray(S, dtype=float)),
                       level=0.0, status=status, certifies=certifies, message=str(exc), state_names=tuple(names),
                       details=proof)
