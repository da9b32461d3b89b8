"""Validated integration: where a whole set of initial states goes, proven, step after step.

The set carried is a Lohner set ``X = {c + A u + Q v : |u|_inf <= 1, |v| <= rho}``: a centre, a
linear image ``A`` of a box (``A`` is ``n x m``: the cell's ``m`` = 2 sides to start with), and a
remainder box ``rho`` in an orthogonal frame ``Q`` (Lohner's QR method, as in CAPD's C1 Lohner
algorithm).  One step of length ``h``, every bound in outward-rounded interval arithmetic
(:mod:`casroa.interval.arithmetic`):

1. **A priori enclosure** (Picard-Lindelof): a box ``B`` with ``X_box + [0, h] f(B) subset B`` holds every
   trajectory from ``X`` over ``[0, h]``; the same for the single point ``c`` gives ``B_c``.  Where no
   such box is found ``h`` is halved.
2. **The centre**: ``phi_h(c) in c + h f(c) + h^2/2 [f' f](B_c)`` (Taylor's formula with the
   remainder in integral form; ``f' f`` is CasADi's exact ``jtimes(f, x, f)``).
3. **The flow's Jacobian over X** (the variational equation ``V' = J V``): for smooth loops
   ``[V] = I + h [J](X) + h^2/2 ([J' f](B) + [J](B)^2) [V~]``, with ``[V~] = I + [-b, b]``,
   ``b = e^(h |[J](B)|_inf) - 1`` (Gronwall); for loops with kinks (``|v|`` drag, ``fmin``/``fmax``
   saturation), on a step whose boxes meet a kink, Picard's iterates of ``Phi = I + int G Phi`` from
   ``[V~]`` with ``G`` in ``[J](B)`` (:meth:`ValidatedFlow._picard_jacobian`), which need only the
   interval Jacobian, and that encloses Clarke's generalised one.  In the smooth step the first-order part ``h [J](X)``
   is enclosed over the set itself, not its box: the plain enclosure intersected with the centred
   form ``J(c) + sum_k (sum_i [dJ/dx_i](X) A_ik) u_k`` in the set's generators.  A box forgets how
   the states move together (a thrust ``-K x`` over a thin, tilted cell of a stiff loop ranges over
   ``sum |K_i| w_i`` on its box, and hardly at all on the cell); on the planar quadrotor this was
   the first term of the remainder, and a 10 m cell blew up within 2 s without it.  The mean-value
   theorem on the convex hull of ``X`` gives ``phi_h(x) - phi_h(c) in [V] (x - c)``.  A loop with
   kinks takes the smooth step where the a priori boxes keep every kink's argument of one strict
   sign (it is smooth there, :mod:`casroa.interval.kinks`), the first-order one where they meet a
   kink.
4. The new set: ``c'`` the middle of step 2's box, ``A' = M A`` (``M`` the middle of ``[V]``),
   ``Q'`` from the QR factorisation of ``M Q``, and ``rho'`` bounding ``Q'^-1`` of everything else:
   ``M Q v``, ``([V] - M)(x - c)``, step 2's half-width and the rounding of ``M A``.

Why this method (rather than a ball in a fixed norm, which grows with the worst direction's stretch,
or a Taylor-model flowpipe, which needs derivatives of every order and fails at kinks): the linear
part of the flow is followed exactly (a cell far out is carried as the flow carries it, stretched
one way and squeezed the other), the derivatives it needs (to order ``p + 1``) are CasADi's exact
ones, and loops with kinks keep a sound, if wider, first-order step where a kink is met.  A set
stretched too far is cut in two in flight (:meth:`ValidatedFlow.integrate`), its remainder first
folded into generators so that the cut halves it too.  Discontinuous loops (``sign``, comparisons, ``if_else``)
are refused; a box that ``atan2``'s cut may cross ends the cell's integration.

What this set boxes into its remainder at every step is the flow's curvature over it,
``1/2 D^2 phi[A u, A u]``, quadratic in the cell's side; far from x* that outgrows the cell.  With
``set_order = 2`` the sets carry it as a quadratic part in their own coordinates,
``c + A u + 1/2 B[u, u] + Q v``, and the remainder takes only third-order terms
(:mod:`casroa.interval.second_order`); a set that has shrunk to ``flatten_below`` of its start, where
the flow is nearly linear over it, goes on as a first-order one.  On a loop with kinks a second-order
set takes that step where the step's boxes keep every kink's argument of one sign, and where they meet
a kink a step linear in the set that maps its quadratic part along (:meth:`ValidatedFlow._kinked_terms`).

A stiff loop may be integrated in balanced coordinates ``y = x / d`` (``d`` powers of two from
Osborne's balancing of the Jacobian at x*, :func:`balancing_scale`): the step's bounds use the
Jacobian's row norms (the Gronwall factor ``e^(h |[J](B)|_inf)``, the a priori enclosure), which on
the planar quadrotor's LQR loop fall from 122 to 45 while its eigenvalues stay.  There cells near
x* then take longer steps, while farther out the nonlinear terms over a cell, which balancing does
not change, still set the step: so it is an option (``balance`` in a problem file), off by
default.  Nothing else changes: the sets go to the targets in ``x``, exactly.

Rigour rests on the interval rules (see ``docs/concepts.md``) and, as for the converged set's
proof, on a relative margin (``linear_algebra_margin``) for the floating-point linear algebra: the
departure of the computed ``Q`` from orthogonality is measured and bounded, the matrix products are
bounded by the standard ``n eps |X| |Y|`` error terms, and the one eigenvalue a target's test uses
carries the margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.errors import CasroaError, InvalidSetting
from casroa.heap import roomy_heap
from casroa.interrupts import check as check_interrupt
from casroa.interval import second_order
from casroa.interval.arithmetic import Interval, round_down, round_up
from casroa.interval.evaluate import IntervalFunction, smoothness
from casroa.interval.kinks import kink_arguments, with_abs_kinks

__all__ = ["ExpressionTarget", "FlowOutcome", "FlowSettings", "LohnerSets", "QuadraticTarget", "UnsupportedFlow", "ValidatedFlow",
           "balancing_scale"]

_EPS = np.finfo(float).eps


def balancing_scale(J: np.ndarray) -> np.ndarray:
    """Powers of two ``d`` that balance the rows and columns of ``D^-1 J D`` (Osborne's algorithm,
    scipy's ``matrix_balance``): a stiff loop's largest row norm, which bounds the Taylor step's
    remainder and the a priori enclosure, falls toward its spectral radius (the planar quadrotor's
    LQR loop: 122 to 45), and the same sets take longer steps."""
    from scipy.linalg import matrix_balance

    _, (d, _) = matrix_balance(np.asarray(J, dtype=float), permute=False, separate=True)
    return np.asarray(d, dtype=float)


class UnsupportedFlow(CasroaError, ValueError):
    """The closed loop cannot be integrated rigorously here (a discontinuous operation)."""


@dataclass(frozen=True, kw_only=True)
class FlowSettings:
    """How the sets are integrated.

    Parameters
    ----------
    step : float
        The first and largest step (s); a step whose a priori enclosure fails is halved, and a
        step that succeeds lets the next grow by 1.25, up to this.
    min_step : float
        A set that needs a smaller step is given up ("enclosure").
    horizon : float
        Integration time after which a set not yet in a target is given up ("horizon").
    max_growth : float
        A set whose ``P``-norm radius exceeds this multiple of its initial one is given up ("growth").
    order : int
        The Taylor order of a step for smooth loops (loops with kinks use first order, the most
        their derivatives allow): the step's error is of order ``h^(order + 1)``.
    split_growth : float
        A set whose linear part's ``P``-norm radius exceeds this multiple of its start is cut in two
        (see :meth:`ValidatedFlow.integrate`).
    max_pieces : int
        A set cut into more pieces is given up ("pieces").
    max_steps : int
        A set whose pieces together tried more steps is given up ("steps"): a work budget, so a
        result never depends on how fast the machine is.
    max_remainder : float
        A set whose remainder's ``P``-norm radius exceeds this multiple of the largest linear part a
        piece may have (``split_growth`` times the start's) is given up ("remainder"): the flow is
        too nonlinear over it, a smaller cell does better.
    linear_algebra_margin : float
        Relative margin for the floating-point linear algebra (module docstring).
    set_order : int
        1: first-order Lohner sets (the flow's linear part followed, its curvature boxed into the
        remainder); 2: second-order ones, which carry the curvature over the set as a quadratic part
        (:mod:`casroa.interval.second_order`; across a kink, a linear step that keeps it).
    curvature_order : int
        With ``set_order = 2``: the Taylor order of the enclosure of ``D^2 phi_h`` at a set's centre
        (at most ``order``); its error is of order ``h^(curvature_order + 1)``, its cost grows fast.
    flatten_below : float
        With ``set_order = 2``: a set whose linear part's ``P``-norm radius has fallen below this
        fraction of its start becomes a first-order one (its quadratic part into the remainder): the
        flow is then nearly linear over it, and the first-order step costs a third.  0: never.
    """

    step: float = 0.05
    min_step: float = 1e-5
    horizon: float = 100.0
    max_growth: float = 1e6
    max_remainder: float = 1.0
    order: int = 4
    split_growth: float = 4.0
    max_pieces: int = 256
    max_steps: int = 50_000
    linear_algebra_margin: float = 1e-9
    set_order: int = 1
    curvature_order: int = 4
    flatten_below: float = 0.5

    def __post_init__(self):
        if not (isinstance(self.flatten_below, (int, float)) and not isinstance(self.flatten_below, bool)
                and 0 <= self.flatten_below < 1):
            raise InvalidSetting("flatten_below", "a number in [0, 1)", self.flatten_below)
        for name in ("step", "min_step", "horizon", "max_growth", "max_remainder", "split_growth"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise InvalidSetting(name, "a positive finite number", v)
        if self.min_step > self.step:
            raise InvalidSetting("min_step", f"<= step ({self.step})", self.min_step)
        if not self.max_growth > 1:
            raise InvalidSetting("max_growth", "> 1", self.max_growth)
        if not self.split_growth > 1:
            raise InvalidSetting("split_growth", "> 1", self.split_growth)
        for name in ("max_pieces", "max_steps"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InvalidSetting(name, "a positive integer", v)
        if not (isinstance(self.order, int) and not isinstance(self.order, bool) and 1 <= self.order <= 8):
            raise InvalidSetting("order", "an integer in [1, 8]", self.order)
        if not (isinstance(self.curvature_order, int) and not isinstance(self.curvature_order, bool)
                and 1 <= self.curvature_order <= 8):
            raise InvalidSetting("curvature_order", "an integer in [1, 8]", self.curvature_order)
        if self.set_order not in (1, 2) or isinstance(self.set_order, bool):
            raise InvalidSetting("set_order", "1 or 2", self.set_order)
        if not 0 <= self.linear_algebra_margin < 1:
            raise InvalidSetting("linear_algebra_margin", "in [0, 1)", self.linear_algebra_margin)


@dataclass(kw_only=True, eq=False)
class LohnerSets:
    """Rows of Lohner sets ``c + A u + Q v``, ``|u|_inf <= 1``, ``|v| <= rho`` (module docstring); with ``B``,
    second-order sets ``c + A u + 1/2 B[u, u] + Q v`` (:mod:`casroa.interval.second_order`)."""

    c: np.ndarray  # (N, n)
    A: np.ndarray  # (N, n, m)
    Q: np.ndarray  # (N, n, n)
    rho: np.ndarray  # (N, n), >= 0
    B: np.ndarray | None = None  # (N, n, m, m)
    curved: np.ndarray | None = None  # (N,) with B: the sets that take the second-order step (the others' B is 0)

    @classmethod
    def boxes(cls, centre: np.ndarray, half: np.ndarray, sides: tuple[int, ...], generators: int = 0) -> "LohnerSets":
        """Boxes ``centre +- half`` whose only nonzero half-widths are in the states ``sides``, with room
        for ``generators`` columns of ``A`` (at least ``len(sides)``; the rest start at zero)."""
        N, n = centre.shape
        A = np.zeros((N, n, max(generators, len(sides))))
        for k, i in enumerate(sides):
            A[:, i, k] = half[:, i]
        return cls(c=centre.copy(), A=A, Q=np.broadcast_to(np.eye(n), (N, n, n)).copy(), rho=np.zeros((N, n)))

    def with_curvature(self) -> "LohnerSets":
        """The same sets as second-order ones (``B`` zero where there is none)."""
        if self.B is not None:
            return self
        N, n, m = self.A.shape
        return LohnerSets(c=self.c, A=self.A, Q=self.Q, rho=self.rho, B=np.zeros((N, n, m, m)),
                          curved=np.ones(N, dtype=bool))

    def uncurve(self, rows: np.ndarray) -> None:
        """The sets ``rows`` made first-order ones, in place: the quadratic part's centre added to ``c``,
        its half-widths (and the shift's rounding) into the remainder through ``Q^-1 = Q^T + D``
        (``|D|_2 <= 2 eta``, ``eta < 0.01`` for a frame that passed the step's test), ``B`` zero."""
        if not rows.size:
            return
        c = self.c[rows]
        shift, half = second_order.quadratic_bounds(self.B[rows])
        rest = round_up(half + 2 * _EPS * (np.abs(c) + np.abs(shift)))
        self.rho[rows] = round_up(self.rho[rows] + _into_frame(self.Q[rows], rest, 0.01))
        self.c[rows] = c + shift
        self.B[rows] = 0.0
        self.curved[rows] = False

    def flat(self) -> "LohnerSets":
        """A first-order Lohner set holding each set (itself, without ``B``): the quadratic part as a
        shifted centre and ``n`` more generators (:func:`casroa.interval.second_order.flatten`)."""
        if self.B is None:
            return self
        c, A = second_order.flatten(self.c, self.A, self.B, self.Q, self.rho)
        return LohnerSets(c=c, A=A, Q=self.Q, rho=self.rho)

    def take(self, rows) -> "LohnerSets":
        if self.B is None:
            return LohnerSets(c=self.c[rows], A=self.A[rows], Q=self.Q[rows], rho=self.rho[rows])
        return LohnerSets(c=self.c[rows], A=self.A[rows], Q=self.Q[rows], rho=self.rho[rows], B=self.B[rows],
                          curved=self.curved[rows])

    def put(self, rows, other: "LohnerSets") -> None:
        self.c[rows], self.A[rows], self.Q[rows], self.rho[rows] = other.c, other.A, other.Q, other.rho
        if self.B is not None:
            self.B[rows], self.curved[rows] = other.B, other.curved

    def concat(self, other: "LohnerSets") -> "LohnerSets":
        out = LohnerSets(c=np.vstack([self.c, other.c]), A=np.concatenate([self.A, other.A]),
                         Q=np.concatenate([self.Q, other.Q]), rho=np.vstack([self.rho, other.rho]))
        if self.B is not None:
            out.B, out.curved = np.concatenate([self.B, other.B]), np.concatenate([self.curved, other.curved])
        return out

    def halves(self, P: np.ndarray) -> tuple["LohnerSets", "LohnerSets"]:
        """Each set cut in two across the side of ``A`` longest in the ``P``-norm: ``u_k`` in ``[0, 1]``
        and in ``[-1, 0]``, centres ``c +- A_k / 2`` (and, with ``B``, the quadratic part rewritten in
        the half's own ``u_k``, :func:`casroa.interval.second_order.halve`); their rounding goes to the
        remainder (through ``Q^-1``, whose norm is below 1.01 for a frame that passed the step's
        orthogonality test)."""
        N = self.c.shape[0]
        # First the remainder into generators (a frame that passed the step's test has eta < 0.01),
        # so that the cut halves it too.
        A, B, rho = _absorb(self.A, self.Q, self.rho, 0.01, P, B=self.B)
        col = np.sqrt(np.abs(_column_forms(A, P))).argmax(axis=1)
        if B is not None:
            out = []
            for sign in (1.0, -1.0):
                c, A_h, B_h, err = second_order.halve(self.c, A, B, col, sign)
                r = round_up(rho + (np.linalg.norm(err, axis=1) * 1.1)[:, None])
                out.append(LohnerSets(c=c, A=A_h, Q=self.Q.copy(), rho=r, B=B_h, curved=self.curved.copy()))
            return out[0], out[1]
        half = A[np.arange(N), :, col] * 0.5  # exact (a power of two)
        A[np.arange(N), :, col] = half
        up, down = self.c + half, self.c - half
        err = np.linalg.norm(_EPS * (np.abs(self.c) + np.abs(half)), axis=1) * 1.1
        rho = round_up(rho + err[:, None])
        return (LohnerSets(c=up, A=A, Q=self.Q.copy(), rho=rho),
                LohnerSets(c=down, A=A.copy(), Q=self.Q.copy(), rho=rho.copy()))

    def half_widths(self) -> np.ndarray:
        """Of the bounding box about ``c``: ``|A| 1 + |Q| rho``, rounded up.  With ``B``, the flattened set's,
        about *its* centre ``flat().c`` (the quadratic part shifts it), not about ``c``."""
        if self.B is not None:
            return self.flat().half_widths()
        n = self.c.shape[1]
        s = np.abs(self.A).sum(axis=2) + _times(np.abs(self.Q), self.rho)
        return round_up(s * (1 + 2 * n * _EPS))

    def radii(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Upper bounds of ``|A u|_P`` and ``|Q v|_P`` over the set: ``sqrt(1^T |A^T P A| 1)`` and
        ``sqrt(rho^T |Q^T P Q| rho)`` (the flattened set's, with ``B``: the quadratic part counts as
        linear)."""
        if self.B is not None:
            return self.flat().radii(P)
        n = self.c.shape[1]
        grow = 1 + 4 * (n + 2) * _EPS * 4
        AtPA = np.abs(_congruence(self.A, P))
        err_a = 2 * (n + 2) * _EPS * _congruence(np.abs(self.A), np.abs(P))
        lin = np.sqrt((AtPA + err_a).sum(axis=(1, 2)) * grow)
        # |Q^T P Q| bounded by |Q|^T |P| |Q| would lose the frame; its float value plus the error bound.
        QtPQ = _congruence(self.Q, P)
        err = 2 * (n + 2) * _EPS * _congruence(np.abs(self.Q), np.abs(P))
        rem = np.sqrt((_times(np.abs(QtPQ) + err, self.rho) * self.rho).sum(axis=1) * grow)
        return lin * (1 + 2 * _EPS), rem * (1 + 2 * _EPS)


@dataclass(frozen=True, kw_only=True, eq=False)
class QuadraticTarget:
    """A proven set ``{(x - centre)^T P (x - centre) <= level}``; a Lohner set lies in it when
    ``|c - centre|_P + |A u|_P + |Q v|_P <= sqrt(level)`` (each term bounded above)."""

    name: str
    centre: np.ndarray
    P: np.ndarray
    level: float

    def holds(self, sets: LohnerSets) -> np.ndarray:
        c = sets.c
        if not self.level > 0:
            return np.zeros(c.shape[0], dtype=bool)
        n = c.shape[1]
        d = c - self.centre
        e = _EPS * (np.abs(c) + np.abs(self.centre))  # the rounding of the difference itself
        absP, ad = np.abs(self.P), np.abs(d)
        with np.errstate(all="ignore"):
            q = ((d @ self.P) * d).sum(axis=1)
            q_up = (q + 2 * (n + 2) * _EPS * ((ad @ absP) * ad).sum(axis=1)
                    + 2 * ((ad @ absP) * e).sum(axis=1) + ((e @ absP) * e).sum(axis=1))
            dist = np.sqrt(np.maximum(q_up, 0.0)) * (1 + 2 * _EPS)
            lin, rem = sets.radii(self.P)
            total = round_up(round_up(dist + lin) + rem)
            return total * (1 + 4 * _EPS) <= math.sqrt(self.level) * (1 - 2 * _EPS)


class ExpressionTarget:
    """A proven set ``{V(x) <= level}`` for any ``V`` CasADi can write (a polynomial ``V``): a Lohner set
    lies in it when the mean-value bound ``V(c) + sum_k |[g] A_k| + |[g]| |Q| rho``, ``[g]`` the
    interval gradient of ``V`` over the set's box, is at most ``level``."""

    def __init__(self, name: str, V: ca.SX, x: ca.SX, level: float, *, within=None, slack: float = 0.0):
        """``within``: ``(lo, hi)``, a box a set's box must lie in for the test to apply, and
        ``slack`` what ``V`` may differ by from the proven one there (its coefficients' rounding)."""
        self.name = name
        self.level = float(level)
        self.within = within
        self.slack = float(slack)
        self._V = IntervalFunction(ca.Function("target_V", [x], [V]))
        self._g = IntervalFunction(ca.Function("target_grad", [x], [ca.densify(ca.gradient(V, x))]))

    def holds(self, sets: LohnerSets) -> np.ndarray:
        c = sets.c
        if not self.level > 0 or not c.shape[0]:
            return np.zeros(c.shape[0], dtype=bool)
        w = sets.half_widths()
        with np.errstate(all="ignore"):
            v_hi = self._V.boxes(c, c)[1][:, 0]
            glo, ghi = self._g.boxes(round_down(c - w), round_up(c + w))
            gm, gr = 0.5 * (glo + ghi), round_up(0.5 * (ghi - glo))
            ga = np.abs(gm) + gr
            n, m = c.shape[1], sets.A.shape[2]
            lin = (np.abs(np.einsum("ni,nik->nk", gm, sets.A)) + np.einsum("ni,nik->nk", gr, np.abs(sets.A))
                   + (n + 2) * _EPS * np.einsum("ni,nik->nk", np.abs(gm), np.abs(sets.A))).sum(axis=1)
            rem = np.einsum("ni,nij,nj->n", ga, np.abs(sets.Q), sets.rho)
            total = round_up(round_up(v_hi + round_up(lin * (1 + (m + 2) * _EPS))) + round_up(rem * (1 + (2 * n + 2) * _EPS)))
            ok = round_up(total + self.slack) <= self.level
            if self.within is not None:
                ok &= ((round_down(c - w) >= self.within[0]) & (round_up(c + w) <= self.within[1])).all(axis=1)
            return ok


@dataclass(frozen=True, kw_only=True)
class FlowOutcome:
    """Per set: ``entered`` the index of the target it entered (-1: none), ``time`` when (or how far
    it got), ``why`` it stopped (``"target"``, ``"horizon"``, ``"growth"``, ``"remainder"``,
    ``"enclosure"``, ``"pieces"``, ``"steps"``), the ``steps`` taken (all its pieces') and the ``pieces`` it was cut
    into."""

    entered: np.ndarray
    time: np.ndarray
    why: np.ndarray
    steps: np.ndarray
    pieces: np.ndarray


def _times(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M v`` for stacks ``(N, r, n)`` and ``(N, n)``, by BLAS (einsum's loops were half the step)."""
    return (M @ v[..., None])[..., 0]


def _congruence(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``A^T P A`` for a stack ``A`` ``(N, n, m)`` and one ``P``, as two matrix products.  Every
    rounding bound beside it (``gamma |A|^T |P| |A|``) holds for any order of summation."""
    return np.swapaxes(A, 1, 2) @ (P @ A)


def _column_forms(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``A_k^T P A_k`` for every column ``k`` of every set: the diagonal of :func:`_congruence`."""
    return ((P @ A) * A).sum(axis=1)


def _mr_product(am, ar, bm, br):
    """Midpoint-radius interval matrix product (stacks ``(N, n, k)`` by ``(N, k, m)``): a midpoint and
    a radius that encloses every product, with the floating-point error of forming it (Rump)."""
    k = am.shape[-1]
    with np.errstate(all="ignore"):
        mid = am @ bm
        rad = np.abs(am) @ br + ar @ (np.abs(bm) + br)
        rad = round_up((rad + (k + 2) * _EPS * (np.abs(am) @ np.abs(bm))) * (1 + (k + 2) * _EPS) + 1e-300)
    return mid, rad


def _mid_rad(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds as a midpoint and a radius that covers both, rounded up."""
    with np.errstate(all="ignore"):
        mid = 0.5 * (lo + hi)
        return mid, round_up(np.maximum(hi - mid, mid - lo))


def _into_frame(Q: np.ndarray, rest: np.ndarray, eta: float) -> np.ndarray:
    """A box ``rest`` (componentwise, in ``x``) as a remainder box in the frame ``Q``: ``|Q^-1| rest`` with
    ``Q^-1 = Q^T + D``, ``|D|_2 <= 2 eta``, rounded up."""
    n = Q.shape[1]
    with np.errstate(all="ignore"):
        back = _times(np.abs(Q).swapaxes(1, 2), rest) * (1 + (n + 2) * _EPS)
        back = back + (2 * eta / (1 - eta) * (1 + eta) * np.linalg.norm(rest, axis=1))[:, None]
        return round_up(back * (1 + 4 * _EPS))


def _absorb(A: np.ndarray, Q: np.ndarray, rho: np.ndarray, eta: np.ndarray, P: np.ndarray, *, B=None):
    """The remainder turned into generators, so the flow carries it linearly from now on instead of
    stretching its box (a zonotope's step): of the columns of ``[A, Q diag(rho)]`` the ``m`` longest
    in the ``P``-norm stay in ``A``; the others (Girard's reduction), and the rounding of
    ``Q diag(rho)``, go back into the remainder through ``Q^-1 = Q^T + D``, ``|D|_2 <= 2 eta``.  With
    a quadratic part ``B`` (the new columns have none) its rows and columns follow theirs, and its
    terms in a dropped column go to the remainder too: ``(A, B, rho)``."""
    N, n, m = A.shape
    with np.errstate(all="ignore"):
        G = np.concatenate([A, Q * rho[:, None, :]], axis=2)
        norms = _column_forms(G, P)
        order = np.argsort(-norms, axis=1, kind="stable")
        G = np.take_along_axis(G, order[:, None, :], axis=2)
        rest = np.abs(G[:, :, m:]).sum(axis=2) + 2 * _EPS * _times(np.abs(Q), rho)
        if B is not None:
            Bx = np.zeros((N, n, m + n, m + n))
            Bx[:, :, :m, :m] = B
            Bx = np.take_along_axis(Bx, order[:, None, :, None], axis=2)
            Bx = np.take_along_axis(Bx, order[:, None, None, :], axis=3)
            dropped = np.ones((m + n, m + n))
            dropped[:m, :m] = 0.0  # the terms with a dropped u_k or u_l
            rest = rest + 0.5 * (np.abs(Bx) * dropped).sum(axis=(2, 3)) * (1 + 4 * (m + n) ** 2 * _EPS)
            B = Bx[:, :, :m, :m].copy()
        rest = round_up(rest * (1 + (n + m + 2) * _EPS))
    return G[:, :, :m].copy(), B, _into_frame(Q, rest, eta)


def _c_order_derivatives(e: ca.SX, x: ca.SX, order: int) -> ca.SX:
    """Every ``d^k e_r / dx_c dx_i ...`` (``k = order``) as one sparse column in C order, ``[r, c, i, ...]``."""
    n, rows = x.numel(), e.numel()
    d = ca.vec(e)
    for _ in range(order):
        d = ca.vec(ca.jacobian(d, x))  # column-major: the new index is the slowest
    # d's index is r + rows c + rows n i + ...: reversed, to r n^k + c n^(k-1) + ... + the last.
    idx = np.arange(rows * n ** order).reshape((n,) * order + (rows,)).transpose(*range(order, -1, -1)).ravel()
    return d[idx.tolist()]


def _derivatives(e: ca.SX, x: ca.SX, order: int) -> ca.SX:
    """:func:`_c_order_derivatives`, dense: the evaluated rows reshape to the tensor without a copy."""
    return ca.densify(_c_order_derivatives(e, x, order))


def _sparse_derivatives(e: ca.SX, x: ca.SX, order: int) -> tuple[ca.SX, second_order.SparseTensor]:
    """The structural nonzeros of :func:`_derivatives`' tensor as a column, and their pattern."""
    n = x.numel()
    d = _c_order_derivatives(e, x, order)
    rows = np.asarray(d.sparsity().row(), dtype=np.int64)
    nz = d.nonzeros()
    index = np.stack(np.unravel_index(rows, (e.numel(),) + (n,) * order), axis=1) if rows.size else np.zeros((0, order + 1))
    return (ca.vertcat(*nz) if nz else ca.SX.zeros(1)), second_order.SparseTensor(index, e.numel())


class _Series:
    """The Taylor step of one order: the series of the flow in ``h`` (the Lie derivatives
    ``f^[k+1] = (f^[k])' f``, exact in CasADi), the remainder's ``f^[p+1]``, and for the flow's
    Jacobian their Jacobians (``jacobian=False``: the first-order form, from ``[J]`` alone)."""

    def __init__(self, rhs: ca.SX, x: ca.SX, order: int, *, jacobian: bool, hessian: bool = False):
        self.order = order
        lie = [x, rhs]
        for _ in range(order):
            lie.append(ca.jtimes(lie[-1], x, rhs))
        hs = ca.SX.sym("h")
        series = sum((hs ** k / math.factorial(k) * lie[k] for k in range(1, order + 1)), lie[0])
        self.series = IntervalFunction(ca.Function("flow_series", [x, hs], [series]))
        self.remainder = IntervalFunction(ca.Function("flow_remainder", [x], [lie[order + 1]]))
        self.series_jac = self.remainder_jac = None
        if jacobian or hessian:
            self.remainder_jac = IntervalFunction(ca.Function("flow_remainder_jac", [x],
                                                              [ca.densify(ca.jacobian(lie[order + 1], x))]))
        if jacobian:
            # The series' Jacobian less its first-order part I + h J, which the step encloses apart,
            # in a centred form over the set itself (ValidatedFlow._jacobian_over_set).
            higher = sum((hs ** k / math.factorial(k) * lie[k] for k in range(2, order + 1)), ca.SX.zeros(x.numel()))
            self.series_jac = IntervalFunction(ca.Function("flow_series_jac", [x, hs],
                                                           [ca.densify(ca.jacobian(higher, x))]))
        self.series_hess = self.remainder_hess = None
        if hessian:  # for second-order sets: D^2 of the whole series (k >= 1), and of f^[p+1]
            whole = sum((hs ** k / math.factorial(k) * lie[k] for k in range(1, order + 1)), ca.SX.zeros(x.numel()))
            self.series_hess = IntervalFunction(ca.Function("flow_series_hess", [x, hs], [_derivatives(whole, x, 2)]))
            self.remainder_hess = IntervalFunction(ca.Function("flow_remainder_hess", [x],
                                                               [_derivatives(lie[order + 1], x, 2)]))

    def factor(self, h: np.ndarray) -> Interval:
        """``h^(p+1) / (p+1)!``, enclosed."""
        hh = Interval.point(h)
        out = hh
        for _ in range(self.order):
            out = out * hh
        return out / Interval.point(np.full(h.shape, float(math.factorial(self.order + 1))))


class ValidatedFlow:
    """Validated integration of ``x' = rhs(x)`` for Lohner sets (module docstring); ``P`` measures
    the sets' size (the converged set's matrix)."""

    def __init__(self, rhs: ca.SX, x: ca.SX, P: np.ndarray, settings: FlowSettings = FlowSettings(), *,
                 scale: np.ndarray | None = None):
        """``scale``: powers of two ``d``; the sets are then integrated in ``y = x / d`` (``y' = f(d y) / d``),
        where the Jacobian's row norms are balanced (:func:`balancing_scale`), and handed to the targets
        and the caller in ``x``.  Exact both ways: scaling by a power of two rounds nothing."""
        self.scale = None
        if scale is not None:
            d = np.asarray(scale, dtype=float).reshape(-1)
            if d.size != x.numel() or not (np.isfinite(d).all() and (d > 0).all() and (np.frexp(d)[0] == 0.5).all()):
                raise ValueError(f"scale must be {x.numel()} positive powers of two (balancing_scale gives them), "
                                 f"not {d.tolist()}")
            y = ca.SX.sym("y", x.numel())
            rhs = ca.substitute(rhs, x, ca.DM(d) * y) / ca.DM(d)
            x = y
            P = np.asarray(P, dtype=float) * d[:, None] * d[None, :]
            self.scale = d
        f = ca.Function("flow_f", [x], [rhs])
        kind = smoothness(f)
        if kind == "discontinuous":
            raise UnsupportedFlow("the closed loop has a discontinuous operation (sign, a comparison, if_else, "
                                  "floor or ceil): validated integration needs a Lipschitz right-hand side")
        self.smooth = kind == "smooth"
        self.n = x.numel()
        self.settings = settings
        self.P = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
        self.f = IntervalFunction(f)
        clarke = rhs if self.smooth else with_abs_kinks(rhs, x)  # casroa.interval.kinks
        jac = ca.jacobian(clarke, x)
        self.jac = IntervalFunction(ca.Function("flow_jac", [x], [ca.densify(jac)]))
        # The Jacobian's own derivatives (every entry's gradient), for its centred form over a set.  For
        # a loop with kinks it is used only on boxes that keep every kink's argument of one strict sign
        # (the smooth step's rows: a kink's Clarke Jacobian has no derivative there), where
        # |.|' = sign is constant and its derivative 0 is exact.
        self.hess = IntervalFunction(ca.Function("flow_hess", [x], [ca.densify(ca.jacobian(ca.vec(jac), x))]))
        # Order p where the loop is smooth over the step's boxes (everywhere, without kinks); first
        # order, from the Clarke-safe form, on boxes that meet a kink.
        # Second-order sets of a loop with kinks take the second-order step where the step's boxes are
        # kink-free and a linear one that keeps their quadratic part where they meet a kink
        # (_kinked_terms).
        self.second_order = settings.set_order == 2
        self.high = _Series(rhs, x, settings.order, jacobian=True)
        # D^2 phi_h(c) by a series of its own order: its remainder's Hessian is the largest expression
        # of the step (29,000 instructions at order 4 on the planar quadrotor, 10,800 at order 3).
        self.curvature = _Series(rhs, x, min(settings.order, settings.curvature_order), jacobian=False,
                                 hessian=True) if self.second_order else None
        # D^2 f and D^3 f for the second-order step, by their nonzeros (few: the curvature is in a few
        # states), in C order [r, c, i, ...] (_sparse_derivatives).
        self.hess_c = self.third = None
        if self.second_order:
            e2, self.hess_pattern = _sparse_derivatives(rhs, x, 2)
            e3, self.third_pattern = _sparse_derivatives(rhs, x, 3)
            self.hess_c = IntervalFunction(ca.Function("flow_hess_nz", [x], [e2]))
            self.third = IntervalFunction(ca.Function("flow_third_nz", [x], [e3]))
        self.low = None if self.smooth else _Series(clarke, x, 1, jacobian=False)
        kinks = kink_arguments(rhs, x)
        self.kinks = None if kinks is None else IntervalFunction(ca.Function("flow_kinks", [x], [kinks]))

    def kink_free(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Per box: every kink's argument keeps one strict sign over it (the loop is smooth there)."""
        if self.kinks is None:
            return np.ones(lo.shape[0], dtype=bool)
        a, b = self._eval(self.kinks, lo, hi)
        return ((a > 0) | (b < 0)).all(axis=1)

    def _eval(self, fn: IntervalFunction, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(all="ignore"):
            return fn.boxes(lo, hi)

    def _matrix(self, fn: IntervalFunction, lo: np.ndarray, hi: np.ndarray, h=None) -> tuple[np.ndarray, np.ndarray]:
        """An n x n matrix function over boxes (and the steps ``h``, if it takes them), as midpoint and
        radius stacks (CasADi is column-major)."""
        n = self.n
        a, b = self._eval(fn, lo, hi) if h is None else self._eval_h(fn, lo, hi, h)
        return _mid_rad(a.reshape(-1, n, n, order="F"), b.reshape(-1, n, n, order="F"))

    def _eval_h(self, fn: IntervalFunction, lo, hi, h) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(all="ignore"):
            return fn.stacked(np.column_stack([lo, h]), np.column_stack([hi, h]))

    def _apriori(self, lo: np.ndarray, hi: np.ndarray, h: np.ndarray):
        """Boxes holding every solution from ``[lo, hi]`` over ``[0, h]`` (rows), and where found."""
        hcol = h[:, None]

        def reach(blo, bhi):  # X + [0, h] f(B)
            flo, fhi = self._eval(self.f, blo, bhi)
            with np.errstate(all="ignore"):
                return (round_down(lo + np.minimum(round_down(hcol * flo), 0.0)),
                        round_up(hi + np.maximum(round_up(hcol * fhi), 0.0)))

        glo, ghi = reach(lo, hi)
        ok = np.zeros(lo.shape[0], dtype=bool)
        out_lo, out_hi = glo.copy(), ghi.copy()
        for _ in range(6):  # epsilon inflation (Rump): B = reach(B) widened, until it maps into itself
            with np.errstate(all="ignore"):
                mid, rad = 0.5 * (glo + ghi), 0.5 * (ghi - glo)
                pad = 0.1 * rad + 1e-3 * rad.max(axis=1, keepdims=True) + 1e-12 * (np.abs(mid) + 1e-6)
                glo, ghi = round_down(glo - pad), round_up(ghi + pad)
            rlo, rhi = reach(glo, ghi)
            inside = ((rlo >= glo) & (rhi <= ghi)).all(axis=1) & ~ok
            if self.f.has_cuts:
                inside &= self.f.off_cuts(glo, ghi)
            out_lo[inside], out_hi[inside] = rlo[inside], rhi[inside]
            ok |= inside
            if ok.all():
                break
            glo, ghi = rlo, rhi
        return out_lo, out_hi, ok

    def _jacobian_over_set(self, c, A, Q, rho, xlo, xhi):
        """``[J]`` over the set ``c + A u + Q v`` (its box ``[xlo, xhi]``), as midpoint and radius: the
        plain enclosure over the box, intersected with the centred form ``J(c) + sum_i [dJ/dx_i](X)
        (x - c)_i`` written in the set's own generators, ``sum_k (sum_i [dJ/dx_i] A_ik) u_k``.  The
        box loses how the states move together (a thrust ``-K x`` over a box is ``sum |K_i| w_i``,
        over the set it hardly changes); the generators keep it.  Sound: the set is convex, so the
        segment from ``c`` to any of its points lies in ``X``."""
        n = self.n
        Jm, Jr = self._matrix(self.jac, xlo, xhi)
        if self.hess is None:
            return Jm, Jr
        cm, cr = self._matrix(self.jac, c, c)
        a, b = self._eval(self.hess, xlo, xhi)
        with np.errstate(all="ignore"):
            Hm = 0.5 * (a + b).reshape(-1, n, n, n, order="F")  # [N, row, column, i]: d J_rc / d x_i
            Hr = round_up(np.maximum(b.reshape(Hm.shape, order="F") - Hm, Hm - a.reshape(Hm.shape, order="F")))
            absA = np.abs(A)
            N = Hm.shape[0]
            Hm, Hr = Hm.reshape(N, n * n, n), Hr.reshape(N, n * n, n)  # rows (r, c) of the Jacobian, by x_i
            Gm = Hm @ A
            Gr = Hr @ absA + (n + 2) * _EPS * (np.abs(Hm) @ absA)
            q = _times(np.abs(Q), rho) * (1 + (n + 2) * _EPS)
            rad = (cr + ((np.abs(Gm) + Gr).sum(axis=2) + _times(np.abs(Hm) + Hr, q)).reshape(N, n, n)) \
                * (1 + (A.shape[2] + n + 4) * _EPS)
            lo = np.maximum(Jm - Jr, round_down(cm - round_up(rad)))
            hi = np.minimum(Jm + Jr, round_up(cm + round_up(rad)))
            bad = ~(np.isfinite(lo) & np.isfinite(hi)).all(axis=(1, 2))
            lo[bad], hi[bad] = (Jm - Jr)[bad], (Jm + Jr)[bad]
        return _mid_rad(lo, hi)

    def _gronwall(self, Jm, Jr, h):
        """``L``, a bound of the row norm of ``[J]``, and ``b >= e^(h L) - 1``, which bounds ``|Phi - I|``
        entrywise over a step where ``[J]`` holds (Gronwall)."""
        n = self.n
        with np.errstate(all="ignore"):
            L = round_up((np.abs(Jm) + Jr).sum(axis=2).max(axis=1) * (1 + 2 * n * _EPS))
            b = Interval.point(round_up(h * L)).exp().hi - 1.0
            return L, round_up(b * (1 + 2 * _EPS))

    def _flow_jacobian(self, xlo, xhi, blo, bhi, h, c, A, Q, rho, series: "_Series", *, point: bool = False):
        """``[V]``, an enclosure of the flow map's Jacobian over the set ``c + A u + Q v`` (its box
        ``X``) for a step ``h`` whose solutions stay in ``B`` (module docstring, step 3), by ``series``:
        midpoint and radius stacks.  ``point``: the set is its centre alone (``xlo = xhi = c``), where
        the plain enclosure is already the centred one."""
        n = self.n
        eye = np.broadcast_to(np.eye(n), (h.size, n, n))
        hb = h[:, None, None]
        Jm, Jr = self._matrix(self.jac, blo, bhi)
        _, b = self._gronwall(Jm, Jr, h)
        Vm, Vr = eye, np.broadcast_to(b[:, None, None], (h.size, n, n))
        if series.series_jac is None:  # from [J](B) alone: Picard's iterates (_picard_jacobian)
            return self._picard_jacobian(Jm, Jr, Vm, Vr, h)
        # The series' Jacobian over X: I + h [J] (the centred form over the set) + its higher terms;
        # and h^(p+1)/(p+1)! [D f^[p+1]](B) [V~] for the rest.
        Hm_, Hr_ = self._matrix(series.series_jac, xlo, xhi, h)
        Jm1, Jr1 = self._matrix(self.jac, xlo, xhi) if point else self._jacobian_over_set(c, A, Q, rho, xlo, xhi)
        with np.errstate(all="ignore"):
            Sm = eye + hb * Jm1 + Hm_
            Sr = round_up((hb * Jr1 + Hr_) * (1 + 4 * _EPS) + 4 * _EPS * (1 + hb * np.abs(Jm1) + np.abs(Hm_)))
        Dm, Dr = self._matrix(series.remainder_jac, blo, bhi)
        Tm, Tr = _mr_product(Dm, Dr, Vm, Vr)
        k = series.factor(h)
        km, kr = 0.5 * (k.lo + k.hi), round_up(0.5 * (k.hi - k.lo))
        with np.errstate(all="ignore"):
            km, kr = km[:, None, None], kr[:, None, None]
            mid = Sm + km * Tm
            rad = (Sr + km * Tr + kr * (np.abs(Tm) + Tr)) * (1 + 8 * _EPS) + 4 * _EPS * (np.abs(Sm) + km * np.abs(Tm))
        return mid, round_up(rad)

    def _picard_jacobian(self, Jm, Jr, Vm, Vr, h, iterates: int = 6):
        """``[V]`` from ``[J](B)`` alone, for a step across a kink.  ``delta = x - c`` moves as
        ``delta' = G(t) delta`` with ``G(t)`` in ``[J](B)`` (Clarke's mean-value theorem on the segment
        between the two solutions, which stay in the box ``B``), so ``delta(h) = Phi delta(0)``,
        ``Phi = I + int G Phi``.  From Gronwall's ``Phi(s) in [V~] = I + [-b, b]``, Picard's iterates
        (each integral of ``s^j`` times a point of a convex set lies in ``s^(j+1)/(j+1)`` times it):
        ``Phi(h) in I + sum_(j<k) h^j/j! [J]^j + h^k/k! [J]^(k-1) [J] [V~]``, intersected with the first,
        ``I + h [J] [V~]``.  The first iterate's radius is ``h |J| b``, about ``(h L)^2``: on the payload
        plant's balanced loop (``h L = 0.24``) a 12.5 m cell's remainder grew by 7 % of its side per 5 ms
        step with it, by 0.04 % with three; ``k`` of them leave about ``(h L)^(k+1) / k!``, and what
        remains is ``[J]``'s own width over ``B``."""
        n = self.n
        eye = np.broadcast_to(np.eye(n), Jm.shape)
        hb = h[:, None, None]
        K1m, K1r = _mr_product(Jm, Jr, Vm, Vr)  # Phi(s) - I in s [J][V~]
        with np.errstate(all="ignore"):
            first_m = eye + hb * K1m
            first_r = round_up(hb * K1r * (1 + 4 * _EPS) + 2 * _EPS * (1 + hb * np.abs(K1m)))
            mid, rad = eye.copy(), np.zeros_like(Jm)
            Pm, Pr = eye, np.zeros_like(Jm)  # [J]^(j-1)
            coef = np.ones_like(hb)
            for j in range(1, iterates + 1):
                # h^j / j!, rounded up: at most (1 + 8 eps)^j times the true coefficient.
                coef = round_up(coef * hb / j * (1 + 4 * _EPS))
                Tm, Tr = _mr_product(Pm, Pr, *((Jm, Jr) if j < iterates else (K1m, K1r)))
                mid = mid + coef * Tm
                # The term's radius, its coefficient's excess (8 j eps) and the product's and the
                # sum's rounding ((iterates + 2) eps), each of the term's own size.
                rad = rad + coef * Tr + (8 * j + iterates + 4) * _EPS * coef * (np.abs(Tm) + Tr)
                if j < iterates:
                    Pm, Pr = Tm, Tr
            rad = round_up(rad * (1 + (2 * iterates + 4) * _EPS) + (iterates + 2) * _EPS)  # the identity's share
            lo = np.maximum(round_down(first_m - first_r), round_down(mid - rad))
            hi = np.minimum(round_up(first_m + first_r), round_up(mid + rad))
            bad = ~(np.isfinite(lo) & np.isfinite(hi)).all(axis=(1, 2)) | (lo > hi).any(axis=(1, 2))
            lo[bad], hi[bad] = round_down(first_m - first_r)[bad], round_up(first_m + first_r)[bad]
        return _mid_rad(lo, hi)

    def _centre(self, c, bclo, bchi, h, series: "_Series"):
        """An enclosure of ``phi_h(c)`` (step 2): the series at ``c``, the remainder over ``B_c``."""
        n = self.n
        slo, shi = self._eval_h(series.series, c, c, h)
        rlo, rhi = self._eval(series.remainder, bclo, bchi)
        k = series.factor(h)
        elo, ehi = np.empty_like(c), np.empty_like(c)
        for j in range(n):
            e = Interval(slo[:, j], shi[:, j]) + k * Interval(rlo[:, j], rhi[:, j])
            elo[:, j], ehi[:, j] = e.lo, e.hi
        return elo, ehi

    def _by_smoothness(self, smooth: np.ndarray, fn, *rows):
        """``fn(*rows, series)`` on the smooth rows with the high order, on the others with the first,
        put back together in the rows' order."""
        if smooth.all() or self.low is None:
            return fn(*rows, self.high)
        if not smooth.any():
            return fn(*rows, self.low)
        a = fn(*(r[smooth] for r in rows), self.high)
        b = fn(*(r[~smooth] for r in rows), self.low)
        out = []
        for x_a, x_b in zip(a, b):
            x = np.empty((smooth.size,) + x_a.shape[1:])
            x[smooth], x[~smooth] = x_a, x_b
            out.append(x)
        return tuple(out)

    def step(self, sets: LohnerSets, h: np.ndarray) -> tuple[LohnerSets, np.ndarray]:
        """One step of every set (steps ``h``): the new sets, and where the step holds (elsewhere the
        set is returned unchanged and its step must shrink).  On a flow with a ``scale`` the sets are
        in its coordinates ``y`` (:meth:`_scaled`).  Sets with a quadratic part take the second-order
        step (:meth:`_second_order_step`)."""
        if sets.B is not None:
            return self._mixed_step(sets, h)
        c = sets.c
        w = sets.half_widths()
        xlo, xhi = round_down(c - w), round_up(c + w)
        blo, bhi, bclo, bchi, ok = self._apriori_pair(xlo, xhi, c, h)
        # The centre (step 2), order p where the loop is smooth over both a priori boxes.
        smooth = self.kink_free(blo, bhi) & self.kink_free(bclo, bchi)
        elo, ehi = self._by_smoothness(smooth, self._centre, c, bclo, bchi, h)
        with np.errstate(all="ignore"):
            c_new = 0.5 * (elo + ehi)
            z = np.maximum(round_up(ehi - c_new), round_up(c_new - elo))
        # The linear part and the remainder (steps 3-4).
        Vm, Vr = self._by_smoothness(smooth, self._flow_jacobian, xlo, xhi, blo, bhi, h, c, sets.A, sets.Q, sets.rho)
        m = sets.A.shape[2]
        with np.errstate(all="ignore"):
            A_new = Vm @ sets.A
            z = z + _times(Vr, w)  # ([V] - M)(x - c)
            z = z + (m + 2) * _EPS * (np.abs(Vm) @ np.abs(sets.A)).sum(axis=2)  # M A rounded
        Q_new, rho, eta = self._reframe(Vm, sets.Q, sets.rho, z)
        ok &= (np.isfinite(c_new).all(axis=1) & np.isfinite(rho).all(axis=1) & np.isfinite(A_new).all(axis=(1, 2))
               & (eta < 0.01))
        new = LohnerSets(c=np.where(ok[:, None], c_new, c), A=np.where(ok[:, None, None], A_new, sets.A),
                         Q=np.where(ok[:, None, None], Q_new, sets.Q), rho=np.where(ok[:, None], rho, sets.rho))
        return new, ok

    def _mixed_step(self, sets: LohnerSets, h: np.ndarray) -> tuple[LohnerSets, np.ndarray]:
        """Second-order sets: the curved ones by :meth:`_second_order_step`, the others (``B`` zero) by the
        first-order step."""
        cur = sets.curved
        if cur.all():
            return self._second_order_step(sets, h)
        out, ok = sets.take(np.arange(sets.c.shape[0])), np.zeros(cur.size, dtype=bool)
        rows = np.flatnonzero(cur)
        if rows.size:
            new, ok[rows] = self._second_order_step(sets.take(rows), h[rows])
            out.put(rows, new)
        rows = np.flatnonzero(~cur)
        first = sets.take(rows)
        new, ok[rows] = self.step(LohnerSets(c=first.c, A=first.A, Q=first.Q, rho=first.rho), h[rows])
        out.c[rows], out.A[rows], out.Q[rows], out.rho[rows] = new.c, new.A, new.Q, new.rho
        return out, ok

    def _apriori_pair(self, xlo, xhi, c, h):
        """The a priori boxes of the sets' boxes and of their centres, and where both were found."""
        N = c.shape[0]
        blo, bhi, ok = self._apriori(np.vstack([xlo, c]), np.vstack([xhi, c]), np.concatenate([h, h]))
        return blo[:N], bhi[:N], blo[N:], bhi[N:], ok[:N] & ok[N:]

    def _reframe(self, Vm, Q, rho, z):
        """Step 4's frame: ``Q'`` from the QR factorisation of ``M Q``, and ``rho'`` bounding ``Q'^-1`` of
        ``M Q v`` and of the box ``z`` (everything else the step left out); with ``eta``, the measured
        departure of ``Q'`` from orthogonality."""
        n = self.n
        with np.errstate(all="ignore"):
            MQ = Vm @ Q
            Q_new, R = np.linalg.qr(MQ)
            # Keep the frame's orientation (R with a positive diagonal): deterministic, and Q^T M Q ~ R.
            sign = np.where(np.diagonal(R, axis1=1, axis2=2) < 0, -1.0, 1.0)
            Q_new = Q_new * sign[:, None, :]
            QtMQ = np.swapaxes(Q_new, 1, 2) @ MQ
            err = (2 * n + 4) * _EPS * (np.abs(np.swapaxes(Q_new, 1, 2)) @ (np.abs(Vm) @ np.abs(Q)))
            y = _times(np.abs(MQ) + err, rho) + z  # |M Q v + z|, componentwise bound
            rho = (_times(np.abs(QtMQ) + err, rho)
                   + _times(np.abs(Q_new).swapaxes(1, 2), z) * (1 + (n + 2) * _EPS))
            # Q_new^-1 = Q_new^T + D, |D|_2 <= 2 eta for eta = |Q^T Q - I| (measured) well below 1.
            eta = np.linalg.norm(np.swapaxes(Q_new, 1, 2) @ Q_new - np.eye(n), axis=(1, 2)) + 4 * n * n * _EPS
            eta = eta * (1 + self.settings.linear_algebra_margin)
            rho = rho + (2 * eta / (1 - eta) * (1 + eta) * np.linalg.norm(y, axis=1))[:, None]
            rho = round_up(rho * (1 + 4 * _EPS))
        return Q_new, rho, eta

    def _tensor(self, fn: IntervalFunction, lo, hi, order: int, h=None):
        """A derivative tensor of ``order`` indices after the row over boxes (``[r, c, i, ...]``, a function
        of :func:`_derivatives`): its midpoint and radius."""
        n = self.n
        a, b = self._eval(fn, lo, hi) if h is None else self._eval_h(fn, lo, hi, h)
        shape = (-1,) + (n,) * (order + 1)
        # Written in C order (_derivatives); the evaluator's rows are boxes' columns: one copy into rows.
        return _mid_rad(np.ascontiguousarray(a).reshape(shape), np.ascontiguousarray(b).reshape(shape))

    def _nonzeros(self, fn: IntervalFunction, pattern, lo, hi):
        """A tensor's nonzeros (:func:`_sparse_derivatives`) over boxes: midpoint and radius ``(N, nnz)``."""
        a, b = self._eval(fn, lo, hi)
        k = pattern.index.shape[0]
        return _mid_rad(np.ascontiguousarray(a[:, :k]), np.ascontiguousarray(b[:, :k]))

    def _second_derivative(self, c, bclo, bchi, h):
        """``D^2 phi_h(c)`` enclosed (:mod:`casroa.interval.second_order`): the series' Hessian at ``c`` and
        the Lagrange remainder over the centre's a priori box, as midpoint and radius ``(N, n, n, n)``."""
        n, series = self.n, self.curvature
        Sm, Sr = self._tensor(series.series_hess, c, c, 2, h)
        Gm, Gr = self._tensor(series.remainder_hess, bclo, bchi, 2)
        Dm, Dr = self._matrix(series.remainder_jac, bclo, bchi)
        Jm, Jr = self._matrix(self.jac, bclo, bchi)
        Hm, Hr = self._nonzeros(self.hess_c, self.hess_pattern, bclo, bchi)
        L, b = self._gronwall(Jm, Jr, h)
        with np.errstate(all="ignore"):
            H_norm = round_up(((np.abs(Hm) + Hr) @ self.hess_pattern.rows).max(axis=1) * (1 + 2 * n * n * _EPS))
            beta = round_up(h * Interval.point(round_up(3 * h * L)).exp().hi * H_norm * (1 + 4 * _EPS))
            G = np.abs(Gm) + Gr
            bb = b[:, None, None, None]
            # |G[V, V]| with |V_aj| <= delta_aj + b: G_ijk + b (sum_a G_iak + sum_a G_ija) + b^2 sum_ab G_iab
            GV = (G + bb * (G.sum(axis=2, keepdims=True) + G.sum(axis=3, keepdims=True))
                  + bb * bb * G.sum(axis=(2, 3), keepdims=True))
            DW = (beta[:, None] * (np.abs(Dm) + Dr).sum(axis=2))[:, :, None, None]  # |D f^[p+1] W|, W <= beta
            k = series.factor(h).hi[:, None, None, None]
            R = round_up(k * round_up((GV + DW) * (1 + 4 * (n * n + 2) * _EPS)) * (1 + 2 * _EPS))
        return Sm, round_up(Sr + R)

    def _second_order_step(self, sets: LohnerSets, h: np.ndarray) -> tuple[LohnerSets, np.ndarray]:
        """The step of :mod:`casroa.interval.second_order` for sets with a quadratic part ``B``; on a loop
        with kinks, where the step's a priori boxes meet one, the linear step of :meth:`_kinked_terms`."""
        c, A, B, Q, rho = sets.c, sets.A, sets.B, sets.Q, sets.rho
        w = second_order.widths(A, B, Q, rho)
        xlo, xhi = round_down(c - w), round_up(c + w)
        blo, bhi, bclo, bchi, ok = self._apriori_pair(xlo, xhi, c, h)
        smooth = self.kink_free(blo, bhi) & self.kink_free(bclo, bchi)
        c_new, z, M, A_new, B_new = self._by_smoothness(smooth, self._curved_or_kinked, c, A, B, Q, rho, w, xlo, xhi,
                                                        blo, bhi, bclo, bchi, h)
        Q_new, rho_new, eta = self._reframe(M, Q, rho, z)
        ok &= (np.isfinite(c_new).all(axis=1) & np.isfinite(rho_new).all(axis=1)
               & np.isfinite(A_new).all(axis=(1, 2)) & np.isfinite(B_new).all(axis=(1, 2, 3)) & (eta < 0.01))
        new = LohnerSets(c=np.where(ok[:, None], c_new, c), A=np.where(ok[:, None, None], A_new, A),
                         Q=np.where(ok[:, None, None], Q_new, Q), rho=np.where(ok[:, None], rho_new, rho),
                         B=np.where(ok[:, None, None, None], B_new, B), curved=sets.curved.copy())
        return new, ok

    def _curved_or_kinked(self, *args):
        """``(*rows, series)`` as :meth:`_by_smoothness` passes them: :meth:`_curved_terms` for its smooth
        rows (the high-order series), :meth:`_kinked_terms` for those that meet a kink."""
        *rows, series = args
        return self._curved_terms(*rows) if series is self.high else self._kinked_terms(*rows)

    def _kinked_terms(self, c, A, B, Q, rho, w, xlo, xhi, blo, bhi, bclo, bchi, h):
        """A second-order set's step across a kink, linear in the set: with ``[V]`` the first-order
        enclosure of the flow's (Clarke) Jacobian over the set's a priori box, ``M`` its middle,
        ``phi_h(x) - phi_h(c) in [V] (x - c)`` (Clarke's mean-value theorem, ``phi_h`` Lipschitz) with
        ``x - c = A u + 1/2 B[u, u] + Q v`` gives ``A' = M A``, ``B' = M B`` and the remainder
        ``|[V] - M| w`` (``w`` bounds ``|x - c|``) with the rounding of ``M A`` and ``M B``.  The
        quadratic part is carried through the kink instead of boxed, and the second-order step takes
        the set on where the loop is smooth again.  Returns ``(c', z, M, A', B')``, ``z`` the box of what
        is left for the remainder besides ``M Q v``."""
        N, n, m = A.shape
        elo, ehi = self._centre(c, bclo, bchi, h, self.low)
        Vm, Vr = self._flow_jacobian(xlo, xhi, blo, bhi, h, c, A, Q, rho, self.low)
        with np.errstate(all="ignore"):
            c_new = 0.5 * (elo + ehi)
            z = np.maximum(round_up(ehi - c_new), round_up(c_new - elo))
            A_new = Vm @ A
            B_new = (Vm @ B.reshape(N, n, m * m)).reshape(N, n, m, m)
            absV = np.abs(Vm)
            rounding = (absV @ np.abs(A)).sum(axis=2) + 0.5 * (absV @ np.abs(B).reshape(N, n, m * m)).sum(axis=2)
            z = round_up(round_up(z + _times(Vr, w)) + round_up(2 * (n + 2) * _EPS * rounding * (1 + (m * m + 2) * _EPS)))
        return c_new, z, Vm, A_new, B_new

    def _curved_terms(self, c, A, B, Q, rho, w, xlo, xhi, blo, bhi, bclo, bchi, h):
        """The second-order step's new centre, remainder box (besides ``M Q v``), ``M`` and the new
        ``A`` and ``B`` (:mod:`casroa.interval.second_order`), where the loop is smooth over the boxes."""
        elo, ehi = self._centre(c, bclo, bchi, h, self.high)
        with np.errstate(all="ignore"):
            c_new = 0.5 * (elo + ehi)
            z = np.maximum(round_up(ehi - c_new), round_up(c_new - elo))
            # D phi_h(c): the flow Jacobian's enclosure at the centre alone (a set of no width).
            Dm, Dr = self._flow_jacobian(c, c, bclo, bchi, h, c, None, Q, None, self.high, point=True)
            Nm, Nr = self._second_derivative(c, bclo, bchi, h)
            # The cubic term over the set's a priori box.
            Jm, Jr = self._matrix(self.jac, blo, bhi)
            J_abs = np.abs(Jm) + Jr
            L, _ = self._gronwall(Jm, Jr, h)
            Hm, Hr = self._nonzeros(self.hess_c, self.hess_pattern, blo, bhi)
            Tm, Tr = self._nonzeros(self.third, self.third_pattern, blo, bhi)
            rest = second_order.widths(A[:, :, 2:], B, Q, rho)  # beside the two thinnest-kept generators
            cubic = second_order.third_order_bound(h, A, rest, J_abs, self.hess_pattern, np.abs(Hm) + Hr,
                                                   self.third_pattern, Tm, Tr, L, thin=2)
            A_new, B_new, z2 = second_order.second_order_terms(A, B, Q, rho, Dm, Nm, Nr, Dr, w)
            z = round_up(round_up(z + z2) + cubic)
        return c_new, z, Dm, A_new, B_new

    def _scaled(self, sets: LohnerSets, *, down: bool) -> LohnerSets:
        """A copy of ``sets`` in the flow's coordinates ``y = x / d`` (``down``) or back in ``x``.  The
        centre and generators scale exactly (``d`` powers of two).  Into ``y`` the remainder becomes
        the box ``|D^-1 Q| rho``, rounded up, in the identity frame: the step needs an orthogonal
        frame and ``D^-1 Q`` is not one.  Back into ``x`` ``Q`` is scaled with the rest, exactly (the
        targets' tests hold for any frame).  Without a scale, ``sets`` themselves."""
        if self.scale is None:
            return sets
        d = 1.0 / self.scale if down else self.scale
        Q, rho = sets.Q * d[None, :, None], sets.rho
        if down:
            n = sets.c.shape[1]
            box = round_up(_times(np.abs(Q), sets.rho) * (1 + (n + 2) * _EPS))
            Q, rho = np.broadcast_to(np.eye(n), Q.shape).copy(), box
        return LohnerSets(c=sets.c * d, A=sets.A * d[None, :, None], Q=Q, rho=rho,
                          B=None if sets.B is None else sets.B * d[None, :, None, None])

    def integrate(self, sets: LohnerSets, targets: list, *, on_step=None) -> FlowOutcome:
        """Integrate each set until it lies in one of ``targets`` or is given up
        (:class:`FlowSettings`).  A set whose linear part grows past ``split_growth`` times its
        start is cut in two across its longest side, each half integrated on from there (a cell
        near the ROA's boundary is stretched along it, and one linearisation cannot follow it
        whole); the set is in a target when every piece is.  ``on_step(n_active)`` is called after
        every step.  The steps run with a roomier heap (:func:`casroa.heap.roomy_heap`): their
        temporaries are large, and made anew at every step."""
        with roomy_heap():
            return self._integrate(sets, targets, on_step)

    def _integrate(self, sets: LohnerSets, targets: list, on_step) -> FlowOutcome:
        s = self.settings
        m = sets.c.shape[0]
        pieces = self._scaled(sets.take(np.arange(m)), down=True)  # a copy: the caller's sets stay as they were
        if self.second_order:
            pieces = pieces.with_curvature()
        owner = np.arange(m)
        lin0, rem0 = pieces.radii(self.P)
        size0 = (lin0 + rem0).copy()
        t, h = np.zeros(m), np.full(m, float(s.step))
        steps = np.zeros(m, dtype=np.int64)
        live = np.ones(m, dtype=bool)  # per piece
        # per set
        entered = np.full(m, -1, dtype=np.int64)
        why = np.full(m, "", dtype=object)
        when = np.zeros(m)
        n_pieces = np.ones(m, dtype=np.int64)
        open_pieces = np.ones(m, dtype=np.int64)
        set_steps = np.zeros(m, dtype=np.int64)
        attempts = np.zeros(m, dtype=np.int64)  # steps tried by all of a set's pieces, the work budget

        def arrive(idx):
            here = self._scaled(pieces.take(idx), down=False).flat()  # a first-order set holding each
            hit_target = np.full(idx.size, -1)
            for k in range(len(targets) - 1, -1, -1):  # the first target that holds a piece names it
                hit_target[targets[k].holds(here)] = k
            done = idx[hit_target >= 0]
            live[done] = False
            for p_, k in zip(done, hit_target[hit_target >= 0]):
                o = owner[p_]
                open_pieces[o] -= 1
                when[o] = max(when[o], t[p_])
                if open_pieces[o] == 0 and not why[o]:
                    entered[o], why[o] = k, "target"

        def give_up(idx, reason):
            for o in np.unique(owner[idx]):
                if not why[o]:
                    why[o] = reason
                    when[o] = max(when[o], float(t[idx][owner[idx] == o].max()))
            live[np.isin(owner, owner[idx])] = False

        arrive(np.arange(m))
        while live.any():
            check_interrupt()
            idx = np.flatnonzero(live)
            hs = np.minimum(h[idx], s.horizon - t[idx])
            new, ok = self.step(pieces.take(idx), hs)
            pieces.put(idx, new)
            good = idx[ok]
            t[good] += hs[ok]
            steps[good] += 1
            np.add.at(set_steps, owner[good], 1)
            h[good] = np.minimum(h[good] * 1.25, s.step)
            h[idx[~ok]] *= 0.5
            arrive(good)
            good = good[live[good]]
            lin, rem = pieces.take(good).radii(self.P)
            for reason, stop in (("horizon", t[good] >= s.horizon), ("growth", lin + rem > s.max_growth * size0[owner[good]]),
                                 ("remainder", rem > s.max_remainder * s.split_growth * lin0[owner[good]])):
                if stop.any():
                    give_up(good[stop], reason)
            failed = idx[~ok][h[idx[~ok]] < s.min_step]
            if failed.size:
                give_up(failed, "enclosure")
            np.add.at(attempts, owner[idx], 1)
            spent = idx[live[idx] & (attempts[owner[idx]] > s.max_steps)]
            if spent.size:
                give_up(spent, "steps")
            if pieces.B is not None:  # sets shrunk well below their start: the flow is nearly linear over them
                pieces.uncurve(good[live[good] & pieces.curved[good] & (lin < s.flatten_below * lin0[owner[good]])])
            wide = good[live[good] & (lin > s.split_growth * lin0[owner[good]])]
            if wide.size:
                more = np.bincount(owner[wide], minlength=m)
                full = wide[n_pieces[owner[wide]] + more[owner[wide]] > s.max_pieces]
                if full.size:
                    give_up(full, "pieces")
                wide = wide[live[wide]]
                if wide.size:
                    a, b = pieces.take(wide).halves(self.P)
                    pieces.put(wide, a)
                    pieces = pieces.concat(b)
                    owner = np.concatenate([owner, owner[wide]])
                    t, h = np.concatenate([t, t[wide]]), np.concatenate([h, h[wide]])
                    steps = np.concatenate([steps, steps[wide]])
                    live = np.concatenate([live, np.ones(wide.size, dtype=bool)])
                    np.add.at(n_pieces, owner[wide], 1)
                    np.add.at(open_pieces, owner[wide], 1)
            if on_step is not None:
                on_step(int(live.sum()))
        return FlowOutcome(entered=entered, time=when, why=why.astype(str), steps=set_steps, pieces=n_pieces)
