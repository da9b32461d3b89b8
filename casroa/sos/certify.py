"""The certified ROA: ``{V <= rho}``, ``V = (x-x*)^T S (x-x*)``, by SOS, checked twice,
with an upper bound on what any certificate for this ``V`` could reach."""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np

from casroa.control.controllers import ClosedLoop
from casroa.errors import CasroaError, ModelError
from casroa.poly.extract import check_polynomials, taylor_polynomials, to_polynomials
from casroa.poly.polynomial import Polynomial
from casroa.roa.certificate import QuadraticCertificate, ellipse_slice, ellipse_slice_area, sample_check
from casroa.simulate.settings import count_outcomes
from casroa.sos.check import check_certificate
from casroa.sos.exact import exact_check
from casroa.sos.program import build_program
from casroa.sos.size import SdpTooLarge
from casroa.sos.solve import solve_program

__all__ = ["SosSettings", "SosLevel", "SosResult", "certify_roa", "level_upper_bound", "sample_check"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SosSettings:
    """``lambda_degrees``: multiplier degrees to try (each is one SDP); empty (the default,
    ``"auto"`` in a problem file): degrees 1, 2, ... until ``rho`` is within ``rho_gap``
    (relative) of the bound ``rho*``, a degree gains less than ``rho_gap`` over the one before,
    ``max_lambda_degree`` is reached, or the next degree would pass ``time_budget_s`` (its cost
    taken as the last degree's times the growth from the one before: an estimate, so the budget
    is a soft limit).  ``multiplier``: the
    positive factor on ``V - rho`` is ``(w^T w)^d`` with ``w = diag(sqrt(S_ii)) (x - x*)``
    (``"scaled"``, so every state counts at the scale V gives it) or ``(x^T x)^d``
    (``"identity"``, the textbook form); both give valid certificates, and on the
    quadrotor ``"scaled"`` reaches rho* already with a degree-1 lambda.  ``taylor_degree``:
    if set, a non-polynomial closed loop is replaced by its Taylor truncation at x*
    (an explicit approximation, reported as such); otherwise it is refused."""

    lambda_degrees: tuple[int, ...] = ()
    max_lambda_degree: int = 8
    time_budget_s: float = 60.0
    rho_gap: float = 1e-3
    multiplier: str = "scaled"
    solver: str = "CLARABEL"
    backoff: float = 5e-4
    use_symmetry: bool = True
    n_check_points: int = 100_000
    n_starts: int = 40
    taylor_degree: int | None = None
    seed: int = 0
    max_memory_gb: float = 0.0  # a program needing more is refused with its size (0: half this machine's memory)

    def __post_init__(self):
        object.__setattr__(self, "lambda_degrees", tuple(int(d) for d in self.lambda_degrees))
        if self.lambda_degrees and min(self.lambda_degrees) < 0:
            raise ModelError(f"lambda_degrees must be 'auto' or a list of degrees >= 0, got {self.lambda_degrees!r}")
        if not (isinstance(self.max_lambda_degree, int) and self.max_lambda_degree >= 1):
            raise ModelError(f"max_lambda_degree must be an integer >= 1, got {self.max_lambda_degree!r}")
        if not self.max_memory_gb >= 0:
            raise ModelError(f"max_memory_gb must be >= 0 (0: half this machine's memory), got {self.max_memory_gb!r}")
        if not self.time_budget_s > 0:
            raise ModelError(f"time_budget_s must be > 0, got {self.time_budget_s!r}")
        if not 0 <= self.rho_gap < 1:
            raise ModelError(f"rho_gap must be in [0, 1), got {self.rho_gap!r}")
        if self.multiplier not in ("scaled", "identity"):
            raise ModelError(f"multiplier must be 'scaled' or 'identity', got {self.multiplier!r}")
        if self.solver not in ("CLARABEL", "SCS"):
            raise ModelError(f"solver must be 'CLARABEL' or 'SCS', got {self.solver!r}")
        if not 0 <= self.backoff < 0.5:
            raise ModelError(f"backoff must be in [0, 0.5), got {self.backoff!r}")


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
    exact: dict | None = None  # casroa.sos.exact.ExactCheck, run when the float rule passes

    @property
    def proven(self) -> bool:
        """Exact in every part: identity, Gram PSD, local precondition, nothing left uncovered."""
        return bool(self.verified and self.exact and self.exact["proven"] and not self.exact["not_covered"])


@dataclass(frozen=True, kw_only=True, eq=False)
class SosResult:
    levels: tuple[SosLevel, ...]
    rho: float
    verified: bool
    rho_upper: float
    upper_point: np.ndarray | None
    S: np.ndarray
    centre: np.ndarray
    slice_indices: tuple[int, int] | None
    area: float
    approximation: str
    polynomial_error: float
    equilibrium_residual: float
    symmetry: list
    wall_time: float
    settings: SosSettings
    status: str = "ok"
    message: str = ""
    truncated: bool = False  # the model was replaced by its Taylor truncation (``approximation``)
    certifies: str = "plant"  # or "nominal model": then it is no certificate of the plant simulated

    name = "sos"

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes([])  # a certificate simulates nothing

    def boundary(self, n: int = 400) -> np.ndarray:
        """The slice of ``{V <= rho}`` as a closed polygon (empty if none)."""
        if self.slice_indices is None:
            return np.zeros((0, 2))
        return ellipse_slice(self.S, self.centre, self.rho, self.slice_indices, n)

    def certificate(self, state_names) -> "QuadraticCertificate | None":
        """The certified set, if verified; ``proven`` only if the model itself is polynomial
        (a Taylor truncation certifies the truncation, not the model)."""
        if not (self.verified and self.rho > 0) or self.certifies != "plant":
            return None
        best = self.best_level
        ex = best.exact or {}
        method = (f"SOS, lambda degree {best.lambda_degree}, " + ("proven in exact rational arithmetic"
                  if ex.get("proven") else "checked by the floating-point rule and sampling")
                  + (f" (not covered: {ex['not_covered']})" if ex.get("not_covered") else "")
                  + (f"; {self.approximation}" if self.truncated else ""))
        caveat = ("" if self.proven else "a Taylor truncation" if self.truncated else
                  "f(x*) dropped" if ex.get("not_covered") else "a floating-point check only")
        return QuadraticCertificate(name=self.name, shift=self.centre, P=self.S, level=self.rho,
                                    proven=self.proven, method=method, state_names=tuple(state_names), caveat=caveat)

    @property
    def best_level(self) -> SosLevel:
        return _kept_level(self.levels)

    @property
    def proven(self) -> bool:
        return self.verified and not self.truncated and self.best_level.proven

    def summary(self) -> dict:
        return {
            "area": self.area,
            "status": self.status,
            "message": self.message,
            "rho": self.rho,
            "verified": self.verified,
            "proven": bool(self.levels) and self.proven,
            # What the exact check of the kept level does not cover ("" if nothing, None if not run).
            "not_covered": (self.best_level.exact or {}).get("not_covered") if self.levels else None,
            "rho_upper": self.rho_upper,
            "rho_over_rho_upper": self.rho / self.rho_upper if self.rho_upper and np.isfinite(self.rho_upper) else None,
            "upper_point": None if self.upper_point is None else self.upper_point.tolist(),
            "approximation": self.approximation,
            "truncated": self.truncated,
            "certifies": self.certifies,
            "polynomial_error": self.polynomial_error,
            "equilibrium_residual": self.equilibrium_residual,
            "symmetry_generators": self.symmetry,
            "levels": [{**asdict(lv), "proven": lv.proven} for lv in self.levels],
            "counts": self.counts,
            "n_simulated": 0,
            "wall_time_s": self.wall_time,
            "settings": asdict(self.settings),
        }


def shifted_polynomials(closed_loop: ClosedLoop, x_star: np.ndarray, taylor_degree: int | None, scale=None, *,
                        exact: bool = False):
    """The closed loop in ``w = D^-1 (x - x*)`` (``D = diag(scale)``, identity if None) as
    polynomials, its extraction error, what was approximated, and ``|f(x*)|``.  ``exact``:
    :class:`Fraction` coefficients (see :func:`to_polynomials`)."""
    nx = closed_loop.nx
    D = np.ones(nx) if scale is None else np.asarray(scale, dtype=float)
    w = ca.SX.sym("w", nx)
    rhs = ca.substitute(closed_loop.rhs, closed_loop.x, ca.DM(x_star) + ca.DM(D) * w) / ca.DM(D)
    try:
        polys = to_polynomials(rhs, w, exact=exact)
        approx = "none: the closed loop is polynomial"
    except CasroaError:
        if taylor_degree is None:
            raise
        polys = taylor_polynomials(rhs, w, np.zeros(nx), taylor_degree)
        approx = f"Taylor truncation of degree {taylor_degree} at x* (an approximation of the model)"
    err = check_polynomials(polys, rhs, w, scale=1.0) if approx.startswith("none") and not exact else float("nan")
    # f(x*) is zero up to the root-finder's rounding; the certificate is about the equilibrium itself.
    residual = max((abs(float(p.terms.get((0,) * nx, 0))) for p in polys), default=0.0)
    if not exact:  # the exact check drops (and reports) the constant itself, exactly
        polys = [Polynomial(p.nvars, {e: c for e, c in p.terms.items() if sum(e) > 0}) for p in polys]
    return polys, err, approx, residual


def level_upper_bound(closed_loop: ClosedLoop, x_star, S, *, guess_level: float, n_starts: int, seed: int,
                      order: int = 2):
    """Smallest ``V`` found (multi-start IPOPT) with ``Vdot >= 0`` away from x*: an upper
    bound on the level any certificate for this ``V`` can reach.

    Points are written ``z = s L^-T w`` with ``|w| = 1`` (``S = L L^T``), so ``V = s^2``;
    the constraint ``Vdot / s^order >= 0`` keeps the solver away from ``z = 0``, where
    ``Vdot / s^order`` tends to a negative value (``order`` is the lowest degree of ``Vdot``:
    2, or more for a degenerate linearisation).
    """
    nx = closed_loop.nx
    L = np.linalg.cholesky(S)
    M = ca.DM(np.linalg.inv(L.T))
    w = ca.SX.sym("w", nx)
    sc = ca.SX.sym("s")
    z = sc * ca.mtimes(M, w)
    f = ca.substitute(closed_loop.rhs, closed_loop.x, ca.DM(x_star) + z)
    vdot = 2 * ca.dot(ca.mtimes(ca.DM(S), z), f)
    nlp = {"x": ca.vertcat(w, sc), "f": sc**2, "g": ca.vertcat(ca.dot(w, w) - 1, vdot / sc**order)}
    solver = ca.nlpsol("roa_level_bound", "ipopt", nlp,
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 1000,
                        "ipopt.bound_relax_factor": 0.0, "show_eval_warnings": False})  # IPOPT steps back from a NaN
    rng = np.random.default_rng(seed)
    best, best_z = np.inf, None
    lbx = [-np.inf] * nx + [1e-9]
    for _ in range(n_starts):
        d = rng.normal(size=nx)
        d /= np.linalg.norm(d)
        x0 = np.concatenate([d, [np.sqrt(guess_level * rng.uniform(1.0, 4.0))]])
        sol = solver(x0=x0, lbx=lbx, ubx=[np.inf] * (nx + 1), lbg=[0.0, 0.0], ubg=[0.0, np.inf])
        xs = np.asarray(sol["x"]).ravel()
        zs = xs[-1] * np.linalg.solve(L.T, xs[:-1])
        # Accept only what re-evaluates as feasible on the model itself, to IPOPT's tolerance
        # (relative 1e-7 of V: the bound is then exact to that tolerance).
        F = np.asarray(closed_loop.function()(x_star + zs)).ravel()
        if solver.stats()["success"] and 2 * zs @ S @ F >= -1e-7 * float(zs @ S @ zs):
            val = float(zs @ S @ zs)
            if val < best:
                best, best_z = val, zs
    return best, (None if best_z is None else best_z + x_star)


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


def certify_roa(closed_loop: ClosedLoop, x_star, S, settings: SosSettings = SosSettings(), *,
                slice_indices: tuple[int, int] | None = None) -> SosResult:
    """Build, solve and check the SOS program for each multiplier degree; keep the best verified level."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    S = np.asarray(S, dtype=float)
    S = 0.5 * (S + S.T)  # V sees only the symmetric part; the certificate is stated for it
    # In w = D^-1 (x - x*), V = w^T (D S D) w: the same level sets, the same rho.
    scale = 1 / np.sqrt(np.diag(S)) if settings.multiplier == "scaled" else np.ones(len(x_star))
    polys, err, approx, eq_res = shifted_polynomials(closed_loop, x_star, settings.taylor_degree, scale)
    truncated = not approx.startswith("none")  # the one place the text is read: every other reads the flag
    Sw = S * np.outer(scale, scale)
    levels = []
    gens = []
    auto = not settings.lambda_degrees
    exact_polys = None
    rho_upper, upper_point = None, None
    refused = ""
    order = _lowest_degree(polys, Sw)
    for deg in (range(1, settings.max_lambda_degree + 1) if auto else settings.lambda_degrees):
        if auto and levels:
            if rho_upper is None:  # the bound the search aims at, found once a first level guides it
                rho_upper, upper_point = level_upper_bound(closed_loop, x_star, S,
                                                           guess_level=max(levels[-1].rho, 1e-9),
                                                           n_starts=settings.n_starts, seed=settings.seed,
                                                           order=order)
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
            if time.perf_counter() - t0 + cost > settings.time_budget_s:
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
        sol = solve_program(prog, solver=settings.solver, backoff=settings.backoff)
        chk = check_certificate(polys, Sw, prog, sol.rho, sol.lam, sol.grams)
        bad = sample_check(closed_loop, x_star, S, sol.rho, settings.n_check_points, settings.seed)
        exact = None
        if chk.verified and bad == 0:  # the float rule is the fast filter; the proof comes after it
            if exact_polys is None:
                exact_polys = (shifted_polynomials(closed_loop, x_star, None, scale, exact=True)[0]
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
                                                   n_starts=settings.n_starts, seed=settings.seed, order=order)
    area = float("nan")
    if slice_indices is not None:
        area = ellipse_slice_area(S, best.rho, slice_indices) if best.verified else 0.0
    return SosResult(levels=tuple(levels), rho=best.rho if best.verified else 0.0, verified=best.verified,
                     rho_upper=rho_upper, upper_point=upper_point, S=S, centre=x_star, slice_indices=slice_indices,
                     area=area, approximation=approx, polynomial_error=err, equilibrium_residual=eq_res,
                     symmetry=gens, wall_time=time.perf_counter() - t0, settings=settings,
                     status="verified" if best.verified else "unverified", truncated=truncated,
                     message="; ".join(m for m in ("" if best.verified else "no multiplier degree gave a verified "
                                                   "certificate", refused) if m))
