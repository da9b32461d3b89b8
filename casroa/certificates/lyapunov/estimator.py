"""The ``lyapunov`` estimator: a polynomial ``V`` searched with the help of simulations, then proven.

1. **Simulate** ``n_samples`` uniform points of ``domain`` (the volume estimator's domain by
   default, with a seed of its own, so the points that measure the certificate are not the ones
   that shaped it).  The scaling ``D`` is the largest ``|x_i - x*_i|`` of the converged ones.
2. **Search** (:mod:`casroa.certificates.lyapunov.search`) on a polynomial model of the loop in
   ``w = D^-1 (x - x*)``: the loop itself when it is polynomial, else its Taylor truncation of
   degree ``model_degree`` at x* (for the search only; the proof is for the loop itself).
   Counterexamples are labelled by simulating them.
3. **Prove** (:mod:`casroa.certificates.polynomial_level`) the largest level of the rounded ``V`` for the
   closed loop itself (Taylor models with proven remainders where it is not polynomial), then
   cross-check ``Vdot < 0`` on sampled points of the proven set.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from casroa.certificates.certificate import (
    Certificate,
    CertificateStatus,
    PolynomialV,
    certified_level,
    cross_checked,
)
from casroa.certificates.lyapunov.search import SearchResult, search_lyapunov
from casroa.certificates.polynomial_level import (
    PolynomialLevelProof,
    PolynomialProofSettings,
    prove_polynomial_level,
)
from casroa.errors import CasroaError, InvalidSetting
from casroa.poly.extract import loop_polynomials
from casroa.poly.monomials import monomials
from casroa.poly.polynomial import Polynomial
from casroa.sdp.size import SdpTooLarge
from casroa.simulate.settings import Outcome

__all__ = ["LyapunovProof", "LyapunovSettings", "certify_lyapunov"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class LyapunovSettings:
    """The search for a polynomial ``V`` and its proof.

    Parameters
    ----------
    degree : int
        Of ``V``: 2, 4, 6 or 8.
    multiplier_degree : int
        Of the SOS multiplier on ``V`` (even; 0: the smallest even degree at least the search model's).
    model_degree : int
        Degree of the least-squares polynomial the search uses for a loop that is not polynomial.
    order : int
        Taylor-model degree of the proof (0: the loop's degree if it is polynomial, else ``model_degree``).
    pieces : int
        The proof's box is cut into this many pieces per state, each with its own Taylor models
        (0: 1 for a polynomial loop, whose models are exact, else 4).
    n_samples : int
        Training samples simulated (with a seed of their own: not the volume estimator's points);
        100 to ``1e7``.
    domain : list
        One ``[low, high]`` per state where the training samples are drawn (absent: the volume
        estimator's domain).
    time_budget_s : float or None
        A time limit (s) for the search, and again for the proof (checked between steps and
        levels); absent by default: the search ends by its work (``fit_rounds``,
        ``max_iterations``, the coverage gain) and the proof by ``level_step``.  A result a time
        limit stopped says so (``time_limited``), with a warning in the table: it depends on how
        fast and how busy the machine is.
    level_step : float
        The proof tries levels ``1, 1 - level_step, ...`` of the candidate's.
    train_on : {"domain", "slice"}
        ``domain``: the samples fill the domain (the certified fraction of a full-state volume is
        what grows); ``slice``: only the slice's two states vary, the others at x* (the slice's
        certified area is what grows; counterexamples are still full-state).
    fit_rounds : int
        Rounds of fitting to the samples, each adding the simulated counterexamples.
    max_iterations : int
        Level/shape alternations at most.
    eps : float
        ``V - eps |w|^2`` and ``-Vdot - eps |w|^2`` must be SOS.
    n_check_points : int
        Points of the proven shell where ``Vdot < 0`` is checked by sampling (a cross-check).
    max_memory_gb : float
        A search whose SOS programs would need more memory than this to solve is refused before one is
        built, with their size (0: half this machine's memory).
    seed : int
        Of the samples and checks (the problem's seed).
    """

    degree: int = 6
    multiplier_degree: int = 0
    model_degree: int = 5
    order: int = 0
    pieces: int = 0
    n_samples: int = 20_000
    domain: tuple[tuple[float, float], ...] | None = None
    time_budget_s: float | None = None
    level_step: float = 0.02
    train_on: str = "domain"
    fit_rounds: int = 4
    max_iterations: int = 40
    eps: float = 1e-3
    n_check_points: int = 100_000
    max_memory_gb: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if not (isinstance(self.degree, int) and self.degree in (2, 4, 6, 8)):
            raise InvalidSetting("degree", "one of 2, 4, 6, 8", self.degree)
        if not (isinstance(self.multiplier_degree, int) and self.multiplier_degree >= 0
                and self.multiplier_degree % 2 == 0):
            raise InvalidSetting("multiplier_degree", "an even integer >= 0 (0: automatic)", self.multiplier_degree)
        if not (isinstance(self.order, int) and 0 <= self.order <= 9):
            raise InvalidSetting("order", "an integer in 0..9 (0: automatic)", self.order)
        if self.pieces not in (0, 1, 2, 4, 8):
            raise InvalidSetting("pieces", "one of 0 (automatic), 1, 2, 4, 8", self.pieces)
        if not (isinstance(self.model_degree, int) and 1 <= self.model_degree <= 9):
            raise InvalidSetting("model_degree", "an integer in 1..9", self.model_degree)
        if not (isinstance(self.n_samples, int) and 100 <= self.n_samples <= 10**7):
            raise InvalidSetting("n_samples", "an integer in [100, 1e7]", self.n_samples)
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise InvalidSetting("time_budget_s", "> 0 or absent", self.time_budget_s)
        if not self.max_memory_gb >= 0:
            raise InvalidSetting("max_memory_gb", ">= 0 (0: half this machine's memory)", self.max_memory_gb)
        if self.train_on not in ("domain", "slice"):
            raise InvalidSetting("train_on", "'domain' or 'slice'", self.train_on)
        if not 0 < self.level_step < 0.5:
            raise InvalidSetting("level_step", "in (0, 0.5)", self.level_step)
        if not 0 < self.eps < 1:
            raise InvalidSetting("eps", "in (0, 1)", self.eps)
        if self.domain is not None:
            box = tuple(tuple(float(v) for v in side) for side in self.domain)
            if any(len(side) != 2 or not side[0] < side[1] for side in box):
                raise InvalidSetting("domain", "one [low, high] per state with low < high", self.domain)
            object.__setattr__(self, "domain", box)


@dataclass(frozen=True, kw_only=True, eq=False)
class LyapunovProof:
    """The polynomial-V estimator's record: the search (None if it never ran), the proof, the model
    the search used, the training samples, the settings."""

    search: SearchResult | None
    proof: PolynomialLevelProof | None
    search_model: str
    training: dict | None
    settings: LyapunovSettings

    @property
    def degree(self) -> int | None:
        return None if self.search is None else self.search.degree

    @property
    def time_limited(self) -> bool:
        """A time limit, not the work budget, ended the search or the proof."""
        return bool((self.search and self.search.time_limited) or (self.proof and self.proof.time_limited))

    def summary(self) -> dict:
        s = self.search
        return {
            "search_model": self.search_model,
            "search": None if s is None else {
                "path": s.path, "covered": s.covered, "degree": s.degree, "multiplier_degree": s.multiplier_degree,
                "stopped": s.stopped, "time_limited": s.time_limited, "time_s": s.time_s,
                "iterations": [asdict(it) for it in s.iterations]},
            "proof": None if self.proof is None else self.proof.summary(),
            "training": self.training,
            "settings": asdict(self.settings),
        }


def _fitted_model(closed_loop, x_star, D, W: np.ndarray, degree: int) -> tuple[list[Polynomial], float]:
    """``dw/dt`` fitted by least squares on the points ``W`` with monomials of degree 2..``degree``,
    the linear part the exact Jacobian at x* (so the search's local conditions are the loop's),
    and its largest error on ``W`` relative to the largest ``|dw/dt|`` there."""
    import casadi as ca

    n = len(x_star)
    F = np.asarray(closed_loop.function().map(W.shape[0])((x_star + W * D).T)).T / D
    J = np.asarray(ca.Function("jacobian", [closed_loop.x], [ca.jacobian(closed_loop.rhs, closed_loop.x)])(x_star))
    Jw = J * D[None, :] / D[:, None]
    high = monomials(n, degree, 2)
    Phi = np.column_stack([Polynomial(n, {e: 1.0})(W) for e in high])
    R = F - W @ Jw.T
    C, *_ = np.linalg.lstsq(Phi, R, rcond=None)
    polys = []
    for i in range(n):
        terms = {tuple(int(j == k) for k in range(n)): float(Jw[i, j]) for j in range(n) if Jw[i, j] != 0}
        terms.update({e: float(c) for e, c in zip(high, C[:, i]) if c != 0})
        polys.append(Polynomial(n, terms))
    err = float(np.max(np.abs(Phi @ C - R)) / max(np.max(np.abs(F)), 1e-300))
    return polys, err


def _search_model(closed_loop, x_star, D, model_degree: int, W: np.ndarray) -> tuple[list[Polynomial], str, int]:
    try:
        polys, _, _, _ = loop_polynomials(closed_loop, x_star, None, D)
        return polys, "the closed loop itself (polynomial)", max(p.degree for p in polys)
    except CasroaError:
        # A least-squares fit over the converged samples: a Taylor truncation at x* is far off at the
        # ROA's edge (the power system's sine: degree 7 is 0.05 off at x1 = 3).
        polys, err = _fitted_model(closed_loop, x_star, D, W, model_degree)
        return polys, (f"a least-squares polynomial of degree {model_degree} fitted to the loop on the converged "
                       f"training samples (largest error {100 * err:.2g} % of the largest |f| there; the search "
                       "only: the proof is for the closed loop itself)"), 0


def _sampled_violations(closed_loop, x_star, D, V: Polynomial, inner: float, level: float, box, n: int,
                        seed: int) -> int:
    """Points of the proven shell ``inner <= V <= level`` where ``Vdot >= 0`` on the loop itself (a
    cross-check, not the proof; inside ``inner`` the contraction of V's quadratic part is what holds)."""
    if n <= 0:
        return 0
    rng = np.random.default_rng(seed)
    W = rng.uniform(-1, 1, size=(n, len(x_star))) * np.asarray(box)
    v = V(W)
    W = W[(v <= level) & (v >= inner)]
    if W.shape[0] == 0:
        return 0
    F = np.asarray(closed_loop.function().map(W.shape[0])((x_star + W * D).T)).T
    grad = np.column_stack([V.derivative(i)(W) for i in range(len(x_star))])
    return int(np.sum(np.einsum("ni,ni->n", grad / D, F) >= 0))


def certify_lyapunov(closed_loop, x_star, P, simulator, settings: LyapunovSettings, *,
                     slice_indices: tuple[int, int] | None = None) -> Certificate:
    """The three steps of the module docstring.  ``P``: the quadratic the search starts from
    (``V0 = (x - x*)^T P (x - x*)``); ``settings.domain`` must be set (the caller fills in the
    volume estimator's); ``slice_indices``: the slice that ``train_on = "slice"`` trains on."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    n = len(x_star)
    names = tuple(closed_loop.state_names)

    def failed(message, training=None, status=CertificateStatus.FAILED) -> Certificate:
        return Certificate(name="lyapunov", V=None, level=0.0, status=status, message=message,
                           wall_time=time.perf_counter() - t0, state_names=names,
                           details=LyapunovProof(search=None, proof=None, search_model="", training=training,
                                                 settings=settings))

    if settings.domain is None:
        return failed("no domain: set [estimators.lyapunov] domain or [estimators.volume] domain")
    if len(settings.domain) != n:
        return failed(f"domain has {len(settings.domain)} sides, the model has {n} states")
    lo, hi = np.array(settings.domain).T
    rng = np.random.default_rng(settings.seed + 7919)  # not the volume estimator's points
    X = lo + rng.uniform(size=(settings.n_samples, n)) * (hi - lo)
    on_slice = settings.train_on == "slice" and slice_indices is not None
    if on_slice:
        fixed = [i for i in range(n) if i not in slice_indices]
        X[:, fixed] = x_star[fixed]
    out = simulator.run(X).outcome
    conv = out == Outcome.CONVERGED
    training = {"n_samples": int(X.shape[0]), "converged": int(conv.sum()), "seed": settings.seed + 7919}
    if conv.sum() < 10:
        return failed(f"{int(conv.sum())} of {X.shape[0]} training samples converged: too few to search with",
                      training)
    box_x = np.maximum(np.abs(lo - x_star), np.abs(hi - x_star))
    D = np.abs(X[conv] - x_star).max(axis=0)
    if on_slice:  # the states held at x*: scaled by the domain
        D[fixed] = box_x[fixed]
    W = (X - x_star) / D
    box = box_x / D
    try:
        f, model, poly_degree = _search_model(closed_loop, x_star, D, settings.model_degree, W[conv])
    except CasroaError as exc:
        return failed(f"no polynomial model for the search: {exc}", training)
    V0 = Polynomial.quadratic_form(np.asarray(P, dtype=float) * np.outer(D, D))

    def label(Wp):
        return simulator.run(x_star + Wp * D).outcome == Outcome.CONVERGED

    try:
        search = search_lyapunov(f, V0, degree=settings.degree, converged=W[conv], diverged=W[~conv], label=label,
                                 box=box, multiplier_degree=settings.multiplier_degree or None, eps=settings.eps,
                                 fit_rounds=settings.fit_rounds, max_iterations=settings.max_iterations,
                                 time_budget_s=settings.time_budget_s, max_memory_gb=settings.max_memory_gb,
                                 seed=settings.seed)
    except SdpTooLarge as exc:  # refused before any program is built: the message gives its size
        return failed(f"no search: {exc}; a lower model_degree or multiplier_degree makes it smaller", training,
                      CertificateStatus.TOO_LARGE)
    log.info("lyapunov: search %s, %.2f %% of the training set covered (%.1f s)", search.path, 100 * search.covered,
             search.time_s)
    order = settings.order or poly_degree or settings.model_degree
    pieces = settings.pieces or (1 if poly_degree else 4)
    proof_settings = PolynomialProofSettings(order=order, multiplier_degree=search.multiplier_degree, pieces=pieces,
                                             step=settings.level_step, time_budget_s=settings.time_budget_s,
                                             seed=settings.seed)
    Vq, proof = prove_polynomial_level(closed_loop, x_star, D, search.V, proof_settings, search_box=box)
    details = LyapunovProof(search=search, proof=proof, search_model=model, training=training, settings=settings)
    V = PolynomialV(centre=x_star, scale=D, p=Vq, box=proof.box)
    if not proof.level > 0:
        return Certificate(name="lyapunov", V=V, level=0.0, status=CertificateStatus.NOT_PROVEN, message=proof.method,
                           wall_time=time.perf_counter() - t0, state_names=names, details=details)
    bad = _sampled_violations(closed_loop, x_star, D, Vq, proof.inner_level, proof.level, proof.box,
                              settings.n_check_points, settings.seed)
    cert = Certificate(name="lyapunov", V=V, level=certified_level(proof.level), status=CertificateStatus.PROVEN,
                       method=proof.method, wall_time=time.perf_counter() - t0, state_names=names, details=details)
    return cross_checked(cert, bad, settings.n_check_points)
