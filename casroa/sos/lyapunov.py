"""The ``lyapunov`` estimator: a polynomial ``V`` searched with the help of simulations, then proven.

1. **Simulate** ``n_samples`` uniform points of ``domain`` (the volume estimator's domain by
   default, with a seed of its own, so the points that measure the certificate are not the ones
   that shaped it).  The scaling ``D`` is the largest ``|x_i - x*_i|`` of the converged ones.
2. **Search** (:mod:`casroa.sos.lyapunov_search`) on a polynomial model of the loop in
   ``w = D^-1 (x - x*)``: the loop itself when it is polynomial, else its Taylor truncation of
   degree ``model_degree`` at x* (for the search only; the proof is for the loop itself).
   Counterexamples are labelled by simulating them.
3. **Prove** (:mod:`casroa.sos.polynomial_v`) the largest level of the rounded ``V`` for the
   closed loop itself (Taylor models with proven remainders where it is not polynomial), then
   cross-check ``Vdot < 0`` on sampled points of the proven set.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np

from casroa.errors import CasroaError, ModelError
from casroa.poly.polynomial import Polynomial
from casroa.roa.certificate import PolynomialCertificate
from casroa.simulate.settings import Outcome, count_outcomes
from casroa.sos.lyapunov_search import SearchResult, search_lyapunov
from casroa.sos.polynomial_v import PolynomialLevelProof, PolynomialProofSettings, prove_polynomial_level

__all__ = ["LyapunovResult", "LyapunovSettings", "certify_lyapunov"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class LyapunovSettings:
    """``degree``: of ``V`` (even, 2 to 8); ``multiplier_degree``: of the SOS multiplier on ``V``
    (0: the smallest even degree at least the search model's); ``model_degree``: Taylor degree of the
    search model of a loop that is not polynomial; ``order``: Taylor-model degree of the proof
    (0: the loop's degree if it is polynomial, else ``model_degree``); ``pieces``: the proof's box
    is cut into this many pieces per state, each with its own Taylor models (0: 1 for a polynomial
    loop, whose models are exact, else 4); ``domain``: where the
    training samples are drawn (absolute coordinates; None: the volume estimator's);
    ``time_budget_s``: for the search, and again for the proof (checked between levels);
    ``level_step``: the proof tries levels ``1, 1 - level_step, ...`` of the candidate's;
    ``train_on``: ``"domain"`` (the training samples fill the domain: the certified fraction of a
    full-state volume is what grows) or ``"slice"`` (only the slice's two states vary, the others at
    x*: the slice's certified area is what grows; counterexamples are still full-state)."""

    degree: int = 6
    multiplier_degree: int = 0
    model_degree: int = 5
    order: int = 0
    pieces: int = 0
    n_samples: int = 20_000
    domain: tuple[tuple[float, float], ...] | None = None
    time_budget_s: float = 60.0
    level_step: float = 0.02
    train_on: str = "domain"
    fit_rounds: int = 4
    max_iterations: int = 40
    eps: float = 1e-3
    n_check_points: int = 100_000
    seed: int = 0

    def __post_init__(self):
        if not (isinstance(self.degree, int) and self.degree in (2, 4, 6, 8)):
            raise ModelError(f"degree must be one of 2, 4, 6, 8, got {self.degree!r}")
        if not (isinstance(self.multiplier_degree, int) and self.multiplier_degree >= 0
                and self.multiplier_degree % 2 == 0):
            raise ModelError(f"multiplier_degree must be an even integer >= 0 (0: automatic), got "
                             f"{self.multiplier_degree!r}")
        if not (isinstance(self.order, int) and 0 <= self.order <= 9):
            raise ModelError(f"order must be an integer in 0..9 (0: automatic), got {self.order!r}")
        if self.pieces not in (0, 1, 2, 4, 8):
            raise ModelError(f"pieces must be one of 0 (automatic), 1, 2, 4, 8, got {self.pieces!r}")
        if not (isinstance(self.model_degree, int) and 1 <= self.model_degree <= 9):
            raise ModelError(f"model_degree must be an integer in 1..9, got {self.model_degree!r}")
        if not (isinstance(self.n_samples, int) and self.n_samples >= 100):
            raise ModelError(f"n_samples must be an integer >= 100, got {self.n_samples!r}")
        if not self.time_budget_s > 0:
            raise ModelError(f"time_budget_s must be > 0, got {self.time_budget_s!r}")
        if self.train_on not in ("domain", "slice"):
            raise ModelError(f"train_on must be 'domain' or 'slice', got {self.train_on!r}")
        if not 0 < self.level_step < 0.5:
            raise ModelError(f"level_step must be in (0, 0.5), got {self.level_step!r}")
        if not 0 < self.eps < 1:
            raise ModelError(f"eps must be in (0, 1), got {self.eps!r}")
        if self.domain is not None:
            box = tuple(tuple(float(v) for v in side) for side in self.domain)
            if any(len(side) != 2 or not side[0] < side[1] for side in box):
                raise ModelError(f"domain must be one [low, high] per state with low < high, got {self.domain!r}")
            object.__setattr__(self, "domain", box)


@dataclass(frozen=True, kw_only=True, eq=False)
class LyapunovResult:
    """``{V((x - centre) / scale) <= level}`` proven in the ROA of the variant's closed loop
    (``status == "proven"``), or why not."""

    status: str
    message: str
    V: Polynomial | None
    centre: np.ndarray
    scale: np.ndarray
    level: float
    search: SearchResult | None
    proof: PolynomialLevelProof | None
    search_model: str
    slice_indices: tuple[int, int] | None
    wall_time: float
    settings: LyapunovSettings
    sampled_violations: int = 0
    training: dict | None = None

    name = "lyapunov"
    certifies = "plant"

    @property
    def counts(self) -> dict[str, int]:
        return count_outcomes([])  # the training simulations are not an estimate of the ROA

    def _slice_values(self, n: int = 400):
        """V on a grid of the slice plane through x*, over the proof's box."""
        i, j = self.slice_indices
        bi, bj = self.proof.box[i], self.proof.box[j]
        a, b = np.meshgrid(np.linspace(-bi, bi, n), np.linspace(-bj, bj, n))
        W = np.zeros((a.size, len(self.centre)))
        W[:, i], W[:, j] = a.ravel(), b.ravel()
        return W, self.V(W), 4 * bi * bj * self.scale[i] * self.scale[j]

    @cached_property  # 160,000 evaluations of V; the summary, table and figure each ask for it
    def area(self) -> float:
        """The slice's area, from a 400 x 400 grid over the proven box (an estimate of a proven set)."""
        if self.status != "proven" or self.slice_indices is None:
            return float("nan")
        _, vals, box_area = self._slice_values()
        return float(np.mean(vals <= self.level) * box_area)

    def boundary(self, n: int = 400) -> np.ndarray:
        """The slice's boundary for drawing: along ``n`` rays from x*, the first radius past the level."""
        if self.status != "proven" or self.slice_indices is None:
            return np.zeros((0, 2))
        i, j = self.slice_indices
        t = np.linspace(0, 2 * np.pi, n)
        r = np.linspace(0, 1.5 * max(self.proof.box), 2000)
        pts = []
        for a in t:
            W = np.zeros((r.size, len(self.centre)))
            W[:, i], W[:, j] = r * np.cos(a), r * np.sin(a)
            out = np.flatnonzero(self.V(W) > self.level)
            k = out[0] if out.size else r.size - 1
            pts.append(self.centre[[i, j]] + self.scale[[i, j]] * W[k, [i, j]])
        return np.array(pts)

    def certificate(self, state_names) -> PolynomialCertificate | None:
        if self.status != "proven":
            return None
        return PolynomialCertificate(name=self.name, shift=self.centre, scale=self.scale, V=self.V,
                                     level=self.level * (1 - 1e-9), proven=True, method=self.proof.method,
                                     state_names=tuple(state_names))

    def summary(self) -> dict:
        s = self.search
        return {
            "area": self.area, "status": self.status, "message": self.message, "level": self.level,
            "certifies": self.certifies, "search_model": self.search_model,
            "how": None if self.proof is None else self.proof.method,
            "V": None if self.V is None else PolynomialCertificate(
                name=self.name, shift=self.centre, scale=self.scale, V=self.V, level=self.level,
                proven=self.status == "proven", method="", state_names=()).describe()["V"],
            "search": None if s is None else {
                "path": s.path, "covered": s.covered, "degree": s.degree, "multiplier_degree": s.multiplier_degree,
                "stopped": s.stopped, "time_s": s.time_s, "iterations": [asdict(it) for it in s.iterations]},
            "proof": None if self.proof is None else self.proof.summary(),
            "training": self.training,
            "sampled_points": self.settings.n_check_points if self.status == "proven" else 0,
            "sampled_violations": self.sampled_violations,
            "counts": self.counts, "n_simulated": 0, "wall_time_s": self.wall_time, "settings": asdict(self.settings),
        }


def _fitted_model(closed_loop, x_star, D, W: np.ndarray, degree: int) -> tuple[list[Polynomial], float]:
    """``dw/dt`` fitted by least squares on the points ``W`` with monomials of degree 2..``degree``,
    the linear part the exact Jacobian at x* (so the search's local conditions are the loop's),
    and its largest error on ``W`` relative to the largest ``|dw/dt|`` there."""
    from casroa.sos.program import monomials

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
    from casroa.sos.certify import shifted_polynomials

    try:
        polys, _, _, _ = shifted_polynomials(closed_loop, x_star, None, D)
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
                     slice_indices: tuple[int, int] | None = None) -> LyapunovResult:
    """The three steps of the module docstring.  ``P``: the quadratic the search starts from
    (``V0 = (x - x*)^T P (x - x*)``); ``settings.domain`` must be set (the caller fills in the
    volume estimator's)."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float)
    n = len(x_star)
    base = dict(centre=x_star, slice_indices=slice_indices, settings=settings)

    def failed(status, message, **kw):
        return LyapunovResult(status=status, message=message, V=None, scale=np.ones(n), level=0.0, search=None,
                              proof=None, search_model="", wall_time=time.perf_counter() - t0, **{**base, **kw})

    if settings.domain is None:
        return failed("failed", "no domain: set [estimators.lyapunov] domain or [estimators.volume] domain")
    if len(settings.domain) != n:
        return failed("failed", f"domain has {len(settings.domain)} sides, the model has {n} states")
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
        return failed("failed", f"{int(conv.sum())} of {X.shape[0]} training samples converged: too few to search "
                      "with", training=training)
    box_x = np.maximum(np.abs(lo - x_star), np.abs(hi - x_star))
    D = np.abs(X[conv] - x_star).max(axis=0)
    if on_slice:  # the states held at x*: scaled by the domain
        D[fixed] = box_x[fixed]
    W = (X - x_star) / D
    box = box_x / D
    try:
        f, model, poly_degree = _search_model(closed_loop, x_star, D, settings.model_degree, W[conv])
    except CasroaError as exc:
        return failed("failed", f"no polynomial model for the search: {exc}", scale=D, training=training)
    V0 = Polynomial.quadratic_form(np.asarray(P, dtype=float) * np.outer(D, D))

    def label(Wp):
        return simulator.run(x_star + Wp * D).outcome == Outcome.CONVERGED

    search = search_lyapunov(f, V0, degree=settings.degree, converged=W[conv], diverged=W[~conv], label=label,
                             box=box, multiplier_degree=settings.multiplier_degree or None, eps=settings.eps,
                             fit_rounds=settings.fit_rounds, max_iterations=settings.max_iterations,
                             time_budget_s=settings.time_budget_s, seed=settings.seed)
    log.info("lyapunov: search %s, %.2f %% of the training set covered (%.1f s)", search.path, 100 * search.covered,
             search.time_s)
    order = settings.order or poly_degree or settings.model_degree
    pieces = settings.pieces or (1 if poly_degree else 4)
    proof_settings = PolynomialProofSettings(order=order, multiplier_degree=search.multiplier_degree, pieces=pieces,
                                             step=settings.level_step, time_budget_s=settings.time_budget_s,
                                             seed=settings.seed)
    Vq, proof = prove_polynomial_level(closed_loop, x_star, D, search.V, proof_settings, search_box=box)
    kw = dict(V=Vq, scale=D, search=search, proof=proof, search_model=model, training=training)
    if not proof.level > 0:
        return LyapunovResult(status="not_proven", message=proof.method, level=0.0,
                              wall_time=time.perf_counter() - t0, **base, **kw)
    bad = _sampled_violations(closed_loop, x_star, D, Vq, proof.inner_level, proof.level, proof.box, settings.n_check_points,
                              settings.seed)
    if bad:
        log.error("lyapunov certificate contradicted: %d sampled points of V <= %.6g have Vdot >= 0", bad, proof.level)
        return LyapunovResult(status="contradicted", message=f"{bad} sampled points of the proven set have Vdot >= 0",
                              level=0.0, sampled_violations=bad, wall_time=time.perf_counter() - t0, **base, **kw)
    return LyapunovResult(status="proven", message="", level=proof.level, wall_time=time.perf_counter() - t0,
                          **base, **kw)
