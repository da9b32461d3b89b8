"""A proven ROA for a closed loop that is not polynomial: SOS robust to a proven remainder.

For ``V = (x-x*)^T S (x-x*)`` this proves ``{V <= level}`` in the ROA of the closed loop
itself (trig, ``|v|`` drag, saturation, tanh networks), in three parts:

1. **Near x*: interval contraction** (:func:`casroa.interval.level.prove_level`, contraction
   only): ``{V <= c_0}`` is forward invariant and attracted to x*.
2. **Shells ``c_k <= V <= c_k+1``: robust SOS.**  On the bounding box of ``{V <= c_k+1}`` the
   closed loop is a Taylor model (:mod:`casroa.poly.taylor_model`): ``f(x) = p(x) + e`` with
   ``p`` polynomial of degree ``order`` and each ``e_i`` in a proven interval, one model per
   region where a kink (``|v|``, ``fmin``, ``fmax``) has a sign.  For every region,
   :func:`casroa.sdp.positivity.prove_nonnegative` proves, in exact arithmetic,
   ``-dV/dx (p + e) - delta >= 0`` on ``{c_k <= V <= c_k+1}`` intersected with the region's
   constraints and ``e`` in its intervals (S-procedure multipliers; the remainder enters as
   new variables).  So ``Vdot <= -delta < 0`` on the shell for the true closed loop.
3. **Chain.**  Shells grow by ``growth`` from ``c_0``; a shell that fails is retried thinner
   (down to ``1 + tolerance``); the search stops there, at ``max_level``, after ``max_shells``
   programs, or at a time limit if one is given (then the record says ``time_limited``).

Every trajectory from ``{V <= level}`` stays in it (``Vdot < 0`` on each shell's outer
boundary), loses at least ``delta`` of ``V`` per second in the shells, so it enters
``{V <= c_0}`` and converges.  What is exact and what is interval-bounded is said in
``method``: the shells' identities are exact rational arithmetic; the remainders and the
contraction level are outward-rounded interval arithmetic (the contraction's dense linear
algebra is floating point with a margin, see :mod:`casroa.interval.level`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field

import casadi as ca
import numpy as np

from casroa.certificates.certificate import (
    Certificate,
    CertificateStatus,
    Certifies,
    QuadraticV,
    certified_level,
    cross_checked,
)
from casroa.certificates.sampled_check import sample_check
from casroa.certificates.shell import prove_shell
from casroa.certificates.upper_bound import level_upper_bound
from casroa.errors import CasroaError, InvalidSetting
from casroa.exact import Rational, rational
from casroa.interrupts import check as check_interrupt
from casroa.interval.level import LevelProofSettings, prove_level
from casroa.poly.polynomial import Polynomial
from casroa.poly.taylor_model import TaylorModelError, taylor_models
from casroa.progress import step as report_step
from casroa.sdp.positivity import CONES
from casroa.sdp.rational import dyadic_sqrt_above, inverse

__all__ = ["RobustLevelProof", "RobustProof", "RobustShell", "RobustSosSettings", "certify_robust",
           "prove_robust_level", "robust_name"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RobustSosSettings:
    """The chain of shells proven by SOS robust to a Taylor-model remainder.

    Parameters
    ----------
    order : int
        Degree of the Taylor models (the SOS identity has degree ``order + 1`` rounded up to even);
        0 (the default): 5 for closed loops of up to 4 states, 3 beyond (a degree-6 identity in 6
        states plus the remainder variables did not finish in 5 minutes on 2 cores).
    growth : float
        Ratio of a shell's outer to its inner level.
    tolerance : float
        The thinnest shell tried has ratio ``1 + tolerance``.
    decrease : float
        ``delta`` as a fraction of the shell's outer level: the proven rate of decrease of ``V``.
    max_level : float
        The search stops there.
    max_shells : int
        Shell programs tried at most, proven or not (a work budget: the result does not depend on
        the machine's speed).
    time_budget_s : float or None
        A time limit (s); absent by default.  No shell is started past it, and a search it stops
        says so (``time_limited``), with a warning in the table: such a result depends on how
        fast and how busy the machine is.
    solver : {"CLARABEL", "SCS"}
        The SDP solver.
    cone : {"sos", "sdsos", "dsos"}
        The shells' Gram matrices: positive semidefinite (an SDP), or scaled diagonally dominant
        (an SOCP) or diagonally dominant (an LP), inner approximations (Ahmadi and Majumdar 2019)
        whose programs stay sparse where a 12-state SDP does not fit in memory; they prove less per
        shell.  The exact check is the same.
    bits : int
        Gram matrices are rounded to a grid of ``2^-bits`` before the exact check.
    n_check_points : int
        Points of the proven set where ``Vdot < 0`` is checked by sampling (a cross-check).
    n_starts : int
        IPOPT starts of the bound ``rho*``.
    rho_max_iter : int
        IPOPT iterations per start of ``rho*``: a start not converged by then is dropped (a start
        that converges within them is the same whatever the limit; a lower one saves the time of
        the starts that fail).
    seed : int
        Of the sampled check and the starts (the problem's seed).
    max_memory_gb : float
        A shell program needing more is not solved, and says its size (0: half this machine's memory).
    """

    order: int = 0
    growth: float = 4.0
    tolerance: float = 0.02
    decrease: float = 1e-6
    max_level: float = 1e6
    max_shells: int = 100
    time_budget_s: float | None = None
    solver: str = "CLARABEL"
    cone: str = "sos"
    bits: int = 40
    n_check_points: int = 100_000
    n_starts: int = 40
    rho_max_iter: int = 1000
    seed: int = 0
    max_memory_gb: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.order, int) and 0 <= self.order <= 7):
            raise InvalidSetting("order", "an integer in 0..7 (0: automatic)", self.order)
        if not self.growth > 1:
            raise InvalidSetting("growth", "> 1", self.growth)
        if not (isinstance(self.rho_max_iter, int) and not isinstance(self.rho_max_iter, bool)
                and self.rho_max_iter >= 1):
            raise InvalidSetting("rho_max_iter", "an integer >= 1", self.rho_max_iter)
        if not 0 < self.tolerance < self.growth - 1:
            raise InvalidSetting("tolerance", "in (0, growth - 1)", self.tolerance)
        if not 0 < self.decrease < 1:
            raise InvalidSetting("decrease", "in (0, 1)", self.decrease)
        if self.cone not in CONES:
            raise InvalidSetting("cone", f"one of {list(CONES)}", self.cone)
        if not self.max_memory_gb >= 0:
            raise InvalidSetting("max_memory_gb", ">= 0 (0: half this machine's memory)", self.max_memory_gb)
        if not (isinstance(self.max_shells, int) and not isinstance(self.max_shells, bool) and self.max_shells >= 1):
            raise InvalidSetting("max_shells", "a positive integer", self.max_shells)
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise InvalidSetting("time_budget_s", "> 0 or absent", self.time_budget_s)


@dataclass(frozen=True, kw_only=True)
class RobustShell:
    """One proven shell ``inner <= V <= outer``: its regions, the largest remainder radius per state
    row (in that state's units per second, over all regions), the SDP sizes and times."""

    inner: float
    outer: float
    regions: int
    remainder: dict
    basis_size: int
    multiplier_sizes: list
    time_s: float


@dataclass(frozen=True, kw_only=True)
class RobustLevelProof:
    """The chain's proof: ``level`` proven, ``local_level`` by contraction, the shells beyond, why the
    search stopped, the Taylor models' degree, and the last failures."""

    level: float
    local_level: float
    shells: tuple[RobustShell, ...]
    stopped: str
    order: int
    time_s: float
    failures: tuple[str, ...] = field(default=())
    time_limited: bool = False  # stopped by ``time_budget_s``, not by the work it was given
    cone: str = "sos"  # the shells' Gram matrices (RobustSosSettings.cone)

    @property
    def method(self) -> str:
        text = f"interval contraction on V <= {self.local_level:.6g}"
        if self.shells:
            rem = {}
            for sh in self.shells:
                for k, v in sh.remainder.items():
                    rem[k] = max(rem.get(k, 0.0), v)
            worst = ", ".join(f"|e_{k}| <= {v:.3g}" for k, v in rem.items() if v > 1e-12) or "none above 1e-12"
            text += (f"; {CONES[self.cone]} robust to the proven Taylor-model remainder (degree {self.order}; largest remainders above 1e-12 "
                     f"{worst}) on {len(self.shells)} shells up to V <= {self.level:.6g}, each identity exact")
        return text + f"; search stopped: {self.stopped}"

    def summary(self) -> dict:
        return {"level": self.level, "local_level": self.local_level, "order": self.order, "stopped": self.stopped,
                "time_limited": self.time_limited, "time_s": self.time_s, "method": self.method,
                "shells": [asdict(s) for s in self.shells],
                "failures": list(self.failures)}


def _linear_rows(M: list[list[Rational]], nv: int) -> list[Polynomial]:
    """The rows of ``M w`` as linear polynomials in the first ``len(M[0])`` of ``nv`` variables."""
    out = []
    for row in M:
        terms = {}
        for j, c in enumerate(row):
            if c:
                e = [0] * nv
                e[j] = 1
                terms[tuple(e)] = c
        out.append(Polynomial(nv, terms))
    return out


class _Shells:
    """The shell proofs of one closed loop and ``V``, in ``w`` with ``x = x* + T w``, ``T =
    diag(1 / sqrt(S_ii))`` (floats, each entry then exact): every state at the scale ``V`` gives it.
    ``V`` and ``Vdot`` are formed exactly from ``S`` and ``T``, with ``f`` in the states' own units.
    (Whitening instead, ``T = L^-T`` with ``S = L L^T``, was measured worse: the pendulum's level
    6.81 against 8.10, the learned quadrotor loop's 1.00 against 1.62: a function of one state
    then depends on all of ``w``, and its model's remainder grows with that.)"""

    def __init__(self, closed_loop, x_star: np.ndarray, S: np.ndarray, settings: RobustSosSettings):
        n = closed_loop.nx
        self.n = n
        self.settings = settings
        self.order = settings.order or (5 if n <= 4 else 3)
        self.names = tuple(closed_loop.state_names)  # the remainder is reported per state row (its units per second)
        T = np.diag(1 / np.sqrt(np.diag(S)))
        w = ca.SX.sym("w", n)
        self.w = w
        self.rhs = ca.substitute(closed_loop.rhs, closed_loop.x, ca.DM(x_star) + ca.mtimes(ca.DM(T), w))
        Tq = [[rational(float(v)) for v in row] for row in T]
        Sq = [[(rational(float(S[i, j])) + rational(float(S[j, i]))) / 2 for j in range(n)] for i in range(n)]
        # grad_x V = 2 S (x - x*) = 2 (S T) w; V = w^T (T^T S T) w: both exact.
        self.ST = [[sum(Sq[i][k] * Tq[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
        self.M = [[sum(Tq[k][i] * self.ST[k][j] for k in range(n)) for j in range(n)] for i in range(n)]
        self.Minv = inverse(self.M)
        # The Taylor models of the last shell that failed, by its outer level: it is retried thinner,
        # and the shell after a thinner success ends at that outer level again, on the same box.
        self._failed: tuple | None = None

    def box(self, level: Rational) -> list[Rational]:
        """Half-widths of a box containing ``{w^T M w <= level}``: ``sqrt(level (M^-1)_ii)``, above."""
        return [dyadic_sqrt_above(level * self.Minv[i][i]) for i in range(self.n)]

    def prove(self, inner: float, outer: float) -> tuple[bool, str, RobustShell | None]:
        t0 = time.perf_counter()
        n, st = self.n, self.settings
        a, b = rational(inner), rational(outer)
        box = self.box(b)
        if self._failed is not None and self._failed[0] == b:
            regions = self._failed[1]
        else:
            try:
                regions = taylor_models(self.rhs, self.w, box, order=self.order)
            except TaylorModelError as exc:
                return False, f"Taylor model: {exc}", None
        s = dyadic_sqrt_above(b)  # v = w / s: the shell is O(1) in v
        # |dV/dx_i| <= 2 sum_j |(S T)_ij| box_j on the box: what a row's small remainder can add to Vdot.
        grad_bound = [2 * sum(abs(self.ST[i][j]) * box[j] for j in range(n)) for i in range(n)]
        V = Polynomial.quadratic_form([[c * s * s for c in row] for row in self.M], n)  # V at w = s v
        grad = [g.scale(2 * s) for g in _linear_rows(self.ST, n)]  # grad_x V at w = s v
        proof = prove_shell(regions, V, grad, a, b, s=s, delta=rational(st.decrease) * b, grad_bound=grad_bound,
                            degree=self.order + 1 + (self.order + 1) % 2, names=self.names, solver=st.solver,
                            bits=st.bits, max_memory_gb=st.max_memory_gb, cone=st.cone)
        if not proof.proven:
            self._failed = (b, regions)
            return False, proof.reason, None
        return True, "", RobustShell(inner=inner, outer=outer, regions=proof.regions, remainder=proof.remainder,
                                     basis_size=proof.basis_size, multiplier_sizes=proof.multiplier_sizes,
                                     time_s=time.perf_counter() - t0)


def prove_robust_level(closed_loop, x_star, S, settings: RobustSosSettings = RobustSosSettings(), *,
                       local_settings: LevelProofSettings | None = None, progress=None) -> RobustLevelProof:
    """The largest level of ``V = (x-x*)^T S (x-x*)`` proven by the chain of the module docstring."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    S = 0.5 * (np.asarray(S, dtype=float) + np.asarray(S, dtype=float).T)
    local = prove_level(closed_loop.rhs, closed_loop.x, x_star, S,
                        local_settings or LevelProofSettings(max_annuli=0, max_level=settings.max_level))
    # The contraction level as a float ``c`` is what was proven; the shells start exactly there.
    level = local.local_level
    shells_proof = _Shells(closed_loop, x_star, S, settings)
    shells, failures = [], []
    growth = settings.growth
    stopped = ""
    tried, time_limited = 0, False
    while True:
        check_interrupt()
        report_step(f"shell from level {level:.4g}")
        if level >= settings.max_level:
            stopped = "max_level reached"
            break
        if tried >= settings.max_shells:
            stopped = f"{tried} shell programs tried (max_shells)"
            break
        if settings.time_budget_s is not None and time.perf_counter() - t0 > settings.time_budget_s:
            stopped, time_limited = f"time limit ({settings.time_budget_s:.0f} s) reached", True
            break
        tried += 1
        outer = min(level * growth, settings.max_level)
        ok, why, shell = shells_proof.prove(level, outer)
        if ok:
            shells.append(shell)
            log.info("shell [%.6g, %.6g] proven (%d regions, %.2f s)", level, outer, shell.regions, shell.time_s)
            if progress is not None:
                progress(len(shells), outer)
            level = outer
        else:
            failures.append(why)
            log.info("%s", why)
            if growth <= 1 + settings.tolerance * 1.0001:
                stopped = f"a shell of ratio {growth:.4g} beyond V = {level:.6g} was not proven ({why})"
                break
            growth = max(math.sqrt(growth), 1 + settings.tolerance)
    return RobustLevelProof(level=level, local_level=local.local_level, shells=tuple(shells), stopped=stopped,
                             order=shells_proof.order, time_s=time.perf_counter() - t0, failures=tuple(failures[-5:]),
                             time_limited=time_limited, cone=settings.cone)


# Which closed loop a robust certificate is about, by the model its controller is closed around.
_CERTIFIES = {"plant": Certifies.PLANT, "learned": Certifies.LEARNED_MODEL, "nominal": Certifies.NOMINAL_MODEL}


@dataclass(frozen=True, kw_only=True)
class RobustProof:
    """The robust estimator's record: the chain's proof (None if there is none), where ``P`` came
    from, the bound ``rho*`` (no certificate of this ``V`` can pass it: a point with ``Vdot >= 0``
    was found there) and the settings."""

    proof: RobustLevelProof | None
    P_source: str
    rho_upper: float
    settings: RobustSosSettings

    @property
    def time_limited(self) -> bool:
        """A time limit, not the work budget, ended the shells."""
        return self.proof is not None and self.proof.time_limited

    def summary(self) -> dict:
        p = self.proof
        return {"P_source": self.P_source, "proof": None if p is None else p.summary(), "rho_upper": self.rho_upper,
                "reached_max_level": p is not None and p.level >= self.settings.max_level,
                "settings": asdict(self.settings)}


def robust_name(model: str) -> str:
    """The certificate's name for the model its controller is closed around."""
    return "robust" if model == "plant" else f"robust_{model}"


def certify_robust(closed_loop, x_star, P, *, P_source: str, settings: RobustSosSettings,
                   model: str = "plant") -> Certificate:
    """:func:`prove_robust_level`, cross-checked by sampling (a contradicted proof certifies nothing).
    ``model``: the model the controller is closed around (``"plant"``, ``"learned"``, ``"nominal"``),
    which names the certificate and what it certifies."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    P = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
    base = dict(name=robust_name(model), V=QuadraticV(centre=x_star, P=P), certifies=_CERTIFIES[model],
                state_names=tuple(closed_loop.state_names))

    def no_level(message: str) -> Certificate:
        return Certificate(level=0.0, status=CertificateStatus.NO_LEVEL, message=message,
                           wall_time=time.perf_counter() - t0,
                           details=RobustProof(proof=None, P_source=P_source, rho_upper=float("nan"), settings=settings),
                           **base)

    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:  # e.g. the shifted matrix of an unstable loop
        return no_level("P is not positive definite: V is no Lyapunov function candidate")
    try:
        proof = prove_robust_level(closed_loop, x_star, P, settings)
    except CasroaError as exc:  # not locally decreasing, or an operation with no interval rule
        return no_level(str(exc))
    bad = sample_check(closed_loop, x_star, P, proof.level, settings.n_check_points, settings.seed)
    upper = float("nan")
    if not bad:
        upper, _ = level_upper_bound(closed_loop, x_star, P, guess_level=max(proof.level, 1e-9),
                                     n_starts=settings.n_starts, seed=settings.seed,
                                     max_iter=settings.rho_max_iter)
    cert = Certificate(level=certified_level(proof.level), status=CertificateStatus.PROVEN, method=proof.method,
                       wall_time=time.perf_counter() - t0,
                       details=RobustProof(proof=proof, P_source=P_source, rho_upper=upper, settings=settings), **base)
    return cross_checked(cert, bad, settings.n_check_points)
