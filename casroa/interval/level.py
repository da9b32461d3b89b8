"""A proven level ``c``: the set ``{(x - x*)^T P (x - x*) <= c}`` lies in the region of attraction.

Two interval-arithmetic arguments, for any Lipschitz CasADi closed loop the evaluator can
replay (trig, ``|v|``, ``tanh`` networks, ``fmin``/``fmax`` saturation, ...).  A closed loop
with a discontinuous operation (``sign``, comparisons, ``if_else``, ``floor``) is refused: the
Jacobian CasADi builds for it misses the jumps, so neither argument would hold.  ``atan2`` jumps
too, but only across its cut ``{x <= 0, y = 0}``: a box that may meet the cut proves nothing, so
a proof holds where every box keeps off it (the loop is smooth there).

1. **Near x*, contraction.**  Boxes covering ``E_c = {V <= c}`` (in ``w = L^T (x - x*)``,
   ``P = L L^T``, where ``E_c`` is a ball) are split until, on each box ``B``, the interval
   Jacobian ``[J(B)] = J(m) + [-R, R]`` about the box centre ``m`` satisfies, for every ``A`` in it,
   ``L^T A L^-T + (.)^T <= lambda_max(L^T J(m) L^-T + (.)^T) + 2 || |L^T| R |L^-T| ||_2 <= -kappa``
   with ``kappa > 0``.  The averaged Jacobian between two points of the convex set ``E_c`` is a
   convex combination of such ``A``, so the flow contracts in the ``P``-norm on ``E_c``.  On its
   boundary ``Vdot <= 2 sqrt(c) |f(x*)|_P - kappa c``, with ``f(x*)`` enclosed by intervals (the
   root-finder's residual); when that is negative ``E_c`` is forward invariant, so it holds one
   equilibrium, which attracts all of ``E_c``.  The largest such ``c`` (bisection on
   ``log c``; each accepted level is itself proven) is ``local_level``.
2. **Beyond, branch and bound.**  In ``w = L^T (x - x*)`` (so ``V ~ |w|^2``), annuli
   ``c_k <= V <= c_{k+1} = growth c_k`` are covered by boxes (an annulus that fails is tried
   again with thinner ones, down to the fourth root of ``growth``, or to ``1 + tolerance``); a box is discarded when it lies
   outside the annulus (``|w|^2`` bounded with the computed ``||L^-1 P L^-T - I||``), or when the
   enclosure of ``Vdot`` over it is negative: the natural extension, intersected with the
   second-order Taylor form for smooth loops or with the first-order mean-value form for loops
   with kinks (``|v|``, ``fmin``, ``fmax``: a Hessian would miss them, the interval gradient
   still encloses the generalised one), and is otherwise split along its widest side.  An annulus whose boxes run past
   ``max_boxes`` ends the search.  On the proven annuli ``Vdot < 0``, so every trajectory in
   ``{V <= level}`` reaches ``E_local`` in finite time.

Rigour: the model is evaluated in outward-rounded interval arithmetic (see
:mod:`casroa.interval.arithmetic`); the dense n x n linear algebra (Cholesky factor, one
eigenvalue, one spectral norm) is floating point, covered by a relative margin
(``linear_algebra_margin``) on the contraction rate and on ``|w|^2``.  No point is
sampled, so nothing depends on a seed.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from casroa.errors import CasroaError, InvalidSetting
from casroa.interrupts import check as check_interrupt
from casroa.interval.arithmetic import Interval, round_down, round_up
from casroa.interval.evaluate import IntervalFunction, smoothness
from casroa.progress import step as report_step

__all__ = ["LevelProof", "LevelProofSettings", "NoProvenLevel", "prove_level"]

log = logging.getLogger(__name__)


class NoProvenLevel(CasroaError, ValueError):
    """No level of ``V`` could be proven (the linearisation at x* is not stable for ``P``)."""


@dataclass(frozen=True, kw_only=True)
class LevelProofSettings:
    """How a level of a quadratic ``V`` is proven: contraction near x*, then branch and bound over
    annuli (see the module docstring).

    Parameters
    ----------
    max_level : float
        The search stops there (a converged set is a neighbourhood, not the ROA).
    growth : float
        Ratio of the outer to the inner level of an annulus.
    max_annuli : int
        Annuli tried beyond the contraction level (0: contraction only).
    max_boxes : int
        Boxes examined per annulus (and for the contraction); past it the annulus fails.
    bnb_max_states : int
        The branch and bound runs only for closed loops of at most this many states (on the
        6-state quadrotor one annulus needed more than two million boxes, 80 s, and was still open).
    batch : int
        Boxes evaluated at once.
    linear_algebra_margin : float
        Relative margin for the floating-point n x n linear algebra (Cholesky, eigenvalues, norms).
    tolerance : float
        > 0: a failed annulus is tried again thinner until its ratio is at most ``1 + tolerance``
        (the level is then within that of what the method proves); 0: the fourth root of
        ``growth`` is the thinnest.
    """

    max_level: float = 1e6
    growth: float = 4.0
    max_annuli: int = 12
    max_boxes: int = 20_000
    bnb_max_states: int = 4
    batch: int = 4096
    linear_algebra_margin: float = 1e-9
    tolerance: float = 0.0

    def __post_init__(self):
        if not (self.max_level > 0 and math.isfinite(self.max_level)):
            raise InvalidSetting("max_level", "a positive number", self.max_level)
        if not self.growth > 1:
            raise InvalidSetting("growth", "> 1", self.growth)
        for name in ("max_annuli", "max_boxes", "batch", "bnb_max_states"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (0 if name == "max_annuli" else 1)):
                raise InvalidSetting(name, "a positive integer", v)
        if not 0 <= self.tolerance < 1:
            raise InvalidSetting("tolerance", "in [0, 1)", self.tolerance)


@dataclass(frozen=True, kw_only=True)
class LevelProof:
    """``level`` is proven; ``local_level`` by contraction, the rest by ``boxes`` boxes over
    ``annuli`` (``(c_k, c_k+1)`` each)."""

    level: float
    local_level: float
    contraction_rate: float
    annuli: tuple[tuple[float, float], ...]
    boxes: int
    stopped: str
    time_s: float
    settings: LevelProofSettings = field(repr=False)

    @property
    def method(self) -> str:
        text = (f"interval arithmetic: contraction (rate {self.contraction_rate:.3g}) on V <= {self.local_level:.6g}")
        if self.annuli:
            text += (f", Vdot < 0 on {self.local_level:.6g} <= V <= {self.level:.6g} by branch and bound over "
                     f"{self.boxes} boxes")
        return text + f"; search stopped: {self.stopped}"


class _Model:
    """The interval evaluators a proof needs, built once per closed loop and ``P``."""

    def __init__(self, rhs: ca.SX, x: ca.SX, x_star: np.ndarray, P: np.ndarray):
        n = x.numel()
        self.n = n
        self.x_star = x_star
        self.P = P
        self.L = np.linalg.cholesky(P)
        self.Lit = np.linalg.inv(self.L.T)
        f = ca.Function("f_interval", [x], [rhs])
        self.smoothness = smoothness(f)
        if self.smoothness == "discontinuous":
            raise NoProvenLevel("the closed loop has a discontinuous operation (sign, a comparison, if_else, floor "
                                "or ceil): the interval proofs need a Lipschitz right-hand side")
        self.f = IntervalFunction(f)
        self.jac = IntervalFunction(ca.Function("jac_interval", [x], [ca.densify(ca.jacobian(rhs, x))]))
        self._rhs, self._x = rhs, x
        self._vdot = None  # built on first use: the branch and bound alone needs it
        # |w|^2 versus V: V = w^T G w with G = L^-1 P L^-T, which is I up to rounding.
        G = self.Lit.T @ P @ self.Lit
        # ||G - I|| as computed, plus a bound on the rounding of the product itself (it grows with
        # P's condition number, which the computed difference can hide by cancelling).
        rounding = 4 * n * np.finfo(float).eps * float(np.linalg.norm(np.abs(self.Lit.T) @ np.abs(P) @ np.abs(self.Lit)))
        self.g_err = float(np.linalg.norm(G - np.eye(n), "fro")) * 2 + rounding + 1e-15

    def x_boxes(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The x-box of each w-box (rows): centre ``x* + L^-T m``, half-width ``|L^-T| h`` plus
        rounding slack."""
        eps = np.finfo(float).eps
        absLit = np.abs(self.Lit)
        m, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
        xm = self.x_star + m @ self.Lit.T
        xr = h @ absLit.T * (1 + 1e-12) + 4 * self.n * eps * (np.abs(m) @ absLit.T + np.abs(self.x_star))
        return xm, xr

    def off_cuts(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Per w-box, True when no atan2 of the loop may jump over it: the Jacobian, gradient and
        Hessian CasADi builds miss that jump, so a box where it may happen proves nothing."""
        if not self.f.has_cuts:
            return np.ones(lo.shape[0], dtype=bool)
        xm, xr = self.x_boxes(lo, hi)
        return self.f.off_cuts(xm - xr, xm + xr)

    def jacobian_enclosure(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.jac.boxes(lo[None, :], hi[None, :])
        n = self.n
        return a.reshape(n, n, order="F"), b.reshape(n, n, order="F")  # CasADi stores column-major

    def _vdot_functions(self):
        if self._vdot is None:
            w = ca.SX.sym("w", self.n)
            z = ca.mtimes(ca.DM(self.Lit), w)
            fz = ca.substitute(self._rhs, self._x, ca.DM(self.x_star) + z)
            vdot = 2 * ca.dot(ca.mtimes(ca.DM(self.P), z), fz)
            g = ca.gradient(vdot, w)
            # The Hessian only where it means something: loops with kinks use the gradient alone.
            hessian = (IntervalFunction(ca.Function("vdot_w_hessian", [w], [ca.densify(ca.jacobian(g, w))]))
                       if self.smoothness == "smooth" else None)
            self._vdot = (IntervalFunction(ca.Function("vdot_w", [w], [vdot])),
                          IntervalFunction(ca.Function("vdot_w_taylor", [w], [vdot, ca.densify(g)])),
                          hessian,
                          IntervalFunction(ca.Function("vdot_w_gradient", [w], [ca.densify(g)])))
        return self._vdot

    def vdot_enclosure(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Upper bound of Vdot over each box (rows of ``lo``, ``hi``): the smaller of the natural
        extension and the second-order Taylor form about the box centre ``m``,
        ``Vdot(m) + g(m) (w - m) + (w - m)^T [H(box)] (w - m) / 2``; NaN (nothing proven) on a box
        that an atan2's cut may cross."""
        bound = self._vdot_bound(lo, hi)
        return bound if not self.f.has_cuts else np.where(self.off_cuts(lo, hi), bound, np.nan)

    def _vdot_bound(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        n = self.n
        vdot, vdot_taylor, vdot_hessian, vdot_gradient = self._vdot_functions()
        box = [Interval(lo[:, j], hi[:, j]) for j in range(n)]
        natural = vdot(box)[0][0]
        mid = 0.5 * (lo + hi)
        at_mid, grad = vdot_taylor([Interval.point(mid[:, j]) for j in range(n)])
        d = [Interval(round_down(lo[:, j] - mid[:, j]), round_up(hi[:, j] - mid[:, j])) for j in range(n)]
        if self.smoothness != "smooth":
            # Kinks: no Hessian, but the interval gradient over the box encloses the generalised
            # gradient, so the first-order mean-value form holds.
            slope = vdot_gradient(box)[0]
            mv = at_mid[0]
            for j in range(n):
                mv = mv + slope[j] * d[j]
            return np.fmin(natural.hi, mv.hi)
        hess = vdot_hessian(box)[0]
        taylor = at_mid[0]
        for j in range(n):
            taylor = taylor + grad[j] * d[j]
        half = Interval.point(np.full(lo.shape[0], 0.5))
        for i in range(n):
            taylor = taylor + half * hess[i + n * i] * d[i].sq()
            for j in range(i + 1, n):
                taylor = taylor + hess[i + n * j] * (d[i] * d[j])
        return np.fmin(natural.hi, taylor.hi)  # a NaN in one form leaves the other


def _split_widest(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each box cut in two across its widest side: ``(lo, hi)`` of the ``2N`` halves."""
    k = np.argmax(hi - lo, axis=1)
    rows = np.arange(lo.shape[0])
    mid = 0.5 * (lo[rows, k] + hi[rows, k])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[rows, k] = mid
    right_lo[rows, k] = mid
    return np.vstack([lo, right_lo]), np.vstack([left_hi, hi])


def _outside_or_inside(model: _Model, lo, hi, c_in: float, c_out: float) -> np.ndarray:
    """Boxes (in ``w``) that lie wholly outside ``{V <= c_out}`` or wholly inside ``{V < c_in}``."""
    e = model.g_err
    a, b = lo * lo, hi * hi
    w2_lo = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(a, b)).sum(axis=1) * (1 - 1e-12)
    w2_hi = np.maximum(a, b).sum(axis=1) * (1 + 1e-12)
    return ((1 - e) * w2_lo > c_out) | ((1 + e) * w2_hi < c_in)


def _contraction(model: _Model, c: float, settings: LevelProofSettings) -> tuple[float, int]:
    """Smallest contraction rate ``kappa`` over boxes covering ``{V <= c}`` (module docstring,
    step 1), each box tested with the Jacobian at its own centre; ``nan`` when some box still
    fails after ``max_boxes``.  Returns ``(kappa, boxes examined)``."""
    n, margin = model.n, settings.linear_algebra_margin
    r = math.sqrt(c / (1 - model.g_err)) * (1 + 1e-9)
    lo, hi = np.full((1, n), -r), np.full((1, n), r)
    absLt, absLit = np.abs(model.L.T), np.abs(model.Lit)
    eps = np.finfo(float).eps
    kappa, examined = np.inf, 0
    while lo.shape[0]:
        check_interrupt()
        report_step(f"contraction: {lo.shape[0]} boxes open")
        if examined + lo.shape[0] > settings.max_boxes:
            return float("nan"), examined
        examined += lo.shape[0]
        keep = ~_outside_or_inside(model, lo, hi, 0.0, c)
        lo, hi = lo[keep], hi[keep]
        if not lo.shape[0]:
            break
        xm, xr = model.x_boxes(lo, hi)
        with np.errstate(all="ignore"):
            jlo, jhi = model.jac.boxes(xm - xr, xm + xr)
            jlo, jhi = jlo.reshape(-1, n, n, order="F"), jhi.reshape(-1, n, n, order="F")  # column-major
            Jm = 0.5 * (jlo + jhi)
            R = np.maximum(jhi - Jm, Jm - jlo) * (1 + 1e-12)
            A = model.L.T @ Jm @ model.Lit
            finite = np.isfinite(R).all(axis=(1, 2)) & np.isfinite(A).all(axis=(1, 2))
            finite &= model.f.off_cuts(xm - xr, xm + xr)  # the Jacobian misses atan2's jump across its cut
        lam = np.full(lo.shape[0], np.inf)
        pert = np.full(lo.shape[0], np.inf)
        if finite.any():
            lam[finite] = np.linalg.eigvalsh(A[finite] + np.swapaxes(A[finite], 1, 2)).max(axis=1)
            # The perturbation, plus the rounding of forming A = L^T J L^-T and of its eigenvalue,
            # which scales with |L^T| |J| |L^-T|, not with the eigenvalue itself.
            scale = np.linalg.norm(absLt @ np.abs(Jm[finite]) @ absLit, 2, axis=(1, 2))
            pert[finite] = (2 * np.linalg.norm(absLt @ R[finite] @ absLit, 2, axis=(1, 2)) * (1 + 1e-9)
                            + 8 * n * eps * scale)
        with np.errstate(invalid="ignore"):
            k = -(lam + pert) - margin * (np.abs(lam) + pert)
        good = k > 0
        if good.any():
            kappa = min(kappa, float(k[good].min()))
        lo, hi = _split_widest(lo[~good], hi[~good])
    return kappa, examined


def _local_level(model: _Model, settings: LevelProofSettings) -> tuple[float, float, int]:
    """The largest level proven by contraction (bisection on ``log c``), its rate, boxes used."""
    margin = settings.linear_algebra_margin
    x_star = model.x_star
    flo, fhi = model.f.boxes(x_star[None, :], x_star[None, :])
    fb = np.maximum(np.abs(flo), np.abs(fhi)).ravel()
    f_norm_P = float(np.sqrt(np.linalg.eigvalsh(model.P).max()) * np.linalg.norm(fb)) * (1 + margin)
    jlo, jhi = model.jacobian_enclosure(x_star, x_star)
    A0 = model.L.T @ (0.5 * (jlo + jhi)) @ model.Lit
    lam0 = float(np.linalg.eigvalsh(A0 + A0.T).max())
    # A decay rate at rounding level (a zero linearisation, Drake's star) is none: no contraction can hold.
    if not lam0 < -1e-12 * max(1.0, float(np.abs(A0).max())):
        raise NoProvenLevel(f"the linearisation at x* does not decrease V = (x-x*)^T P (x-x*) "
                            f"(largest eigenvalue of L^T J L^-T + its transpose: {lam0:.3g}), so no level can be "
                            "proven by contraction")
    total = 0

    def proven(c: float) -> float:
        nonlocal total
        kappa, used = _contraction(model, c, settings)
        total += used
        if not kappa > 0:
            return 0.0
        # Forward invariance: Vdot <= 2 sqrt(c) |f(x*)|_P - kappa c < 0 on V = c.
        return kappa if 2 * math.sqrt(c) * f_norm_P < kappa * c else 0.0

    lo = min(1.0, settings.max_level)
    while not proven(lo):
        lo /= 10
        if lo < 1e-30:
            if not model.f.off_cuts(x_star[None, :], x_star[None, :])[0]:
                raise NoProvenLevel("x* lies on the cut of an atan2(y, x) (y = 0, x <= 0), across which the closed "
                                    "loop jumps: it is not continuous at x*, so no level can be proven")
            raise NoProvenLevel("no level of V could be proven by contraction near x* (the Jacobian varies "
                                "too fast, or f(x*) is far from zero)")
    hi = lo * 10
    while hi <= settings.max_level and proven(hi):
        lo, hi = hi, hi * 10
    if lo * 10 > settings.max_level:
        return lo, proven(lo), total
    for _ in range(60):
        check_interrupt()
        report_step(f"level bisection [{lo:.4g}, {hi:.4g}]")
        if hi / lo < 1.1:
            break
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if proven(mid) else (lo, mid)
    return lo, proven(lo), total


def _annulus(model: _Model, c_in: float, c_out: float, settings: LevelProofSettings) -> tuple[bool, int]:
    """Prove ``Vdot < 0`` on ``c_in <= V <= c_out``; returns (proven, boxes examined)."""
    n = model.n
    r = math.sqrt(c_out / (1 - model.g_err)) * (1 + 1e-9)
    lo, hi = np.full((1, n), -r), np.full((1, n), r)
    examined = 0
    while lo.shape[0]:
        keep_lo, keep_hi = [], []
        for s in range(0, lo.shape[0], settings.batch):
            check_interrupt()
            report_step(f"annulus to level {c_out:.4g}: {examined} boxes")
            blo, bhi = lo[s:s + settings.batch], hi[s:s + settings.batch]
            examined += blo.shape[0]
            if examined > settings.max_boxes:
                return False, examined
            keep = ~_outside_or_inside(model, blo, bhi, c_in * (1 - 1e-9), c_out)
            blo, bhi = blo[keep], bhi[keep]
            if blo.shape[0]:
                bad = ~(model.vdot_enclosure(blo, bhi) < 0)
                keep_lo.append(blo[bad])
                keep_hi.append(bhi[bad])
        lo, hi = (_split_widest(np.vstack(keep_lo), np.vstack(keep_hi)) if keep_lo
                  else (np.zeros((0, n)), np.zeros((0, n))))
    return True, examined


def prove_level(rhs: ca.SX, x: ca.SX, x_star, P, settings: LevelProofSettings = LevelProofSettings()) -> LevelProof:
    """The largest level of ``V = (x - x*)^T P (x - x*)`` proven (module docstring) up to
    ``settings.max_level``.  Raises :class:`NoProvenLevel` when not even a small one is."""
    t0 = time.perf_counter()
    x_star = np.asarray(x_star, dtype=float).ravel()
    P = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
    model = _Model(rhs, x, x_star, P)
    local, kappa, boxes = _local_level(model, settings)
    level, annuli = local, []
    stopped = "max_level reached" if local >= settings.max_level else ""
    if not stopped and model.n > settings.bnb_max_states:
        stopped = f"branch and bound not tried beyond {settings.bnb_max_states} states (bnb_max_states)"
    growth = settings.growth
    thinnest = 1 + settings.tolerance if settings.tolerance > 0 else settings.growth ** 0.25
    while not stopped and len(annuli) < settings.max_annuli:
        check_interrupt()
        report_step(f"annulus {len(annuli) + 1} from level {level:.4g}")
        c_out = min(level * growth, settings.max_level)
        ok, used = _annulus(model, level, c_out, settings)
        boxes += used
        if ok:
            annuli.append((level, c_out))
            level = c_out
            stopped = "max_level reached" if level >= settings.max_level else ""
        elif growth > thinnest:
            growth = math.sqrt(growth)  # a thinner annulus before giving up
        else:
            stopped = f"annulus V in [{level:.6g}, {c_out:.6g}] not proven within {settings.max_boxes} boxes"
    stopped = stopped or f"max_annuli ({settings.max_annuli}) reached"
    proof = LevelProof(level=level, local_level=local, contraction_rate=kappa, annuli=tuple(annuli), boxes=boxes,
                       stopped=stopped, time_s=time.perf_counter() - t0, settings=settings)
    log.info("proven level %.6g (%s) in %.2f s", level, proof.method, proof.time_s)
    return proof
