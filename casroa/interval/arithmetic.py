"""Interval arithmetic on numpy arrays, rounded outward.

An :class:`Interval` holds arrays ``lo <= hi`` (any common shape: one entry per
box of a branch and bound).  Every operation returns an enclosure of the exact
range of the real operation over the operands:

- ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE double, so moving each
  bound one ulp outward (``nextafter``) makes them rigorous;
- ``exp log sin cos tan tanh atan ...`` come from numpy's libm, which is not
  correctly rounded but accurate to a few ulp: their bounds are moved
  ``ELEMENTARY_ULPS`` ulps outward, and ranges of bounded functions are clipped to
  their true range afterwards.

A NaN bound means "no enclosure" (a domain error such as ``log`` of a negative
number); it propagates, and every test made on it (``hi < 0``) is false, so a
proof never rests on it.  ``0 * inf`` is taken as 0, the interval convention.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ELEMENTARY_ULPS", "Interval", "round_down", "round_up"]

ELEMENTARY_ULPS = 4


_MINUS_INF, _PLUS_INF = np.array(-np.inf), np.array(np.inf)  # as arrays: nextafter skips a conversion per call


# Below this many entries numpy's nextafter is as fast as the integer step.
_SMALL = 256


def _step(x, up: bool):
    """``nextafter(x, +-inf)`` bit for bit, by stepping the IEEE bits as integers (about 6x faster
    than ``np.nextafter`` on large arrays, where the interval replay spends its time): finite
    nonzero ``x`` moves one unit in the last place away from or towards zero by its sign; where the
    integer step is wrong or not a number (a zero stepped across, infinities, NaNs) ``np.nextafter``
    decides."""
    x = np.asarray(x, dtype=float)
    if x.size < _SMALL:
        return np.nextafter(x, _PLUS_INF if up else _MINUS_INF)
    i = np.ascontiguousarray(x).view(np.int64)
    sign = i >> 63  # -1 for a negative float (sign bit set), 0 otherwise
    r = (i + ((sign | 1) if up else (~sign | 1))).view(np.float64).reshape(x.shape)
    # A step that left the finite floats (from a zero towards the other sign, from an infinity, a
    # NaN, or onto an infinity) or came from a NaN (whose bits may step onto a number).
    special = ~np.isfinite(r) | np.isnan(x)
    if special.any():
        r[special] = np.nextafter(x[special], _PLUS_INF if up else _MINUS_INF)
    return r


def round_down(x):
    return _step(x, False)


def round_up(x):
    return _step(x, True)


def _widen(lo, hi, ulps: int):
    return lo - ulps * np.abs(np.spacing(lo)), hi + ulps * np.abs(np.spacing(hi))


def _products(a_lo, a_hi, b_lo, b_hi):
    with np.errstate(all="ignore"):
        p = np.stack(np.broadcast_arrays(a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi))
    # 0 * inf: the product of a zero bound with anything in the other interval is 0.
    zero = np.stack(np.broadcast_arrays((a_lo == 0) | (b_lo == 0), (a_lo == 0) | (b_hi == 0),
                                        (a_hi == 0) | (b_lo == 0), (a_hi == 0) | (b_hi == 0)))
    p = np.where(np.isnan(p) & zero, 0.0, p)
    return p


class Interval:
    """``[lo, hi]`` elementwise; see the module docstring for the rounding rules."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi=None):
        lo = np.asarray(lo, dtype=float)
        self.lo = lo
        self.hi = lo if hi is None else np.asarray(hi, dtype=float)

    @classmethod
    def point(cls, x) -> Interval:
        return cls(x, x)

    def __repr__(self) -> str:
        return f"Interval({self.lo!r}, {self.hi!r})"

    @property
    def width(self):
        return self.hi - self.lo

    def contains_zero(self):
        return (self.lo <= 0) & (self.hi >= 0)

    # -- arithmetic ---------------------------------------------------------------------------
    def __add__(self, other: Interval) -> Interval:
        return Interval(round_down(self.lo + other.lo), round_up(self.hi + other.hi))

    def __sub__(self, other: Interval) -> Interval:
        return Interval(round_down(self.lo - other.hi), round_up(self.hi - other.lo))

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __mul__(self, other: Interval) -> Interval:
        # The hull of the four products, taken pairwise in the order ``min(axis=0)`` of their stack
        # would take (so every bit, NaN and signed zero included, is that of the stacked form).
        a_lo, a_hi, b_lo, b_hi = self.lo, self.hi, other.lo, other.hi
        with np.errstate(all="ignore"):
            p0, p1, p2, p3 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi
            lo = np.minimum(np.minimum(np.minimum(p0, p1), p2), p3)
            total = np.add.reduce(lo, axis=None)
        if total != total:  # some product is NaN (0 * inf, a NaN bound) or inf - inf: the careful form
            p = _products(a_lo, a_hi, b_lo, b_hi)
            return Interval(round_down(p.min(axis=0)), round_up(p.max(axis=0)))
        hi = np.maximum(np.maximum(np.maximum(p0, p1), p2), p3)
        return Interval(round_down(lo), round_up(hi))

    def scaled(self, c: float) -> Interval:
        """``self * [c, c]`` for a finite non-zero float ``c`` (or a column of them, one per row of a
        2-D ``self``), bit for bit: the four products are
        two, and no zero bound times an infinite one can arise (a NaN bound stays NaN either way)."""
        with np.errstate(all="ignore"):
            p0, p1 = c * self.lo, c * self.hi
        return Interval(round_down(np.minimum(p0, p1)), round_up(np.maximum(p0, p1)))

    def __truediv__(self, other: Interval) -> Interval:
        zero = other.contains_zero()
        with np.errstate(all="ignore"):
            q = np.stack(np.broadcast_arrays(self.lo / other.lo, self.lo / other.hi,
                                             self.hi / other.lo, self.hi / other.hi))
        lo, hi = round_down(q.min(axis=0)), round_up(q.max(axis=0))
        return Interval(np.where(zero, -np.inf, lo), np.where(zero, np.inf, hi))

    def twice(self) -> Interval:
        # Exact, unless it overflows: a finite bound's double is then beyond the largest float, not infinite.
        with np.errstate(over="ignore"):
            lo, hi = 2 * self.lo, 2 * self.hi
        big = np.finfo(float).max
        return Interval(np.where((lo == np.inf) & np.isfinite(self.lo), big, lo),
                        np.where((hi == -np.inf) & np.isfinite(self.hi), -big, hi))

    def sq(self) -> Interval:
        a, b = self.lo * self.lo, self.hi * self.hi
        lo = np.where(self.contains_zero(), 0.0, round_down(np.minimum(a, b)))
        return Interval(lo, round_up(np.maximum(a, b)))

    def inv(self) -> Interval:
        return Interval.point(np.ones_like(self.lo)) / self

    def power(self, n: int) -> Interval:
        """``x**n`` for an integer ``n >= 0`` (by squaring, each step rounded outward)."""
        if n == 0:
            return Interval.point(np.ones(np.broadcast(self.lo, self.hi).shape))
        if n == 1:
            return self
        half = self.power(n // 2).sq()
        return half * self if n % 2 else half

    def abs(self) -> Interval:
        a, b = np.abs(self.lo), np.abs(self.hi)
        lo = np.where(self.contains_zero(), 0.0, np.minimum(a, b))
        return Interval(lo, np.maximum(a, b))

    def sign(self) -> Interval:
        return Interval(np.sign(self.lo), np.sign(self.hi))

    def sqrt(self) -> Interval:
        with np.errstate(invalid="ignore"):
            lo = np.where(self.lo <= 0, 0.0, round_down(np.sqrt(np.maximum(self.lo, 0.0))))
            hi = round_up(np.sqrt(self.hi))  # NaN when hi < 0: no enclosure
        return Interval(np.where(self.hi < 0, np.nan, lo), hi)

    def fmin(self, other: Interval) -> Interval:
        return Interval(np.minimum(self.lo, other.lo), np.minimum(self.hi, other.hi))

    def fmax(self, other: Interval) -> Interval:
        return Interval(np.maximum(self.lo, other.lo), np.maximum(self.hi, other.hi))

    def hull(self, other: Interval) -> Interval:
        return Interval(np.minimum(self.lo, other.lo), np.maximum(self.hi, other.hi))

    def intersect(self, other: Interval) -> Interval:
        """Both enclose the same quantity, so their intersection does too."""
        return Interval(np.maximum(self.lo, other.lo), np.minimum(self.hi, other.hi))

    # -- elementary functions ---------------------------------------------------------------
    def monotone(self, fn, *, clip=None) -> Interval:
        """An increasing function of one argument, widened by ``ELEMENTARY_ULPS``."""
        with np.errstate(all="ignore"):
            lo, hi = _widen(fn(self.lo), fn(self.hi), ELEMENTARY_ULPS)
        if clip is not None:
            lo, hi = np.clip(lo, *clip), np.clip(hi, *clip)
        return Interval(lo, hi)

    def exp(self) -> Interval:
        r = self.monotone(np.exp)
        return Interval(np.maximum(r.lo, 0.0), r.hi)

    def log(self) -> Interval:
        r = self.monotone(np.log)
        return Interval(np.where(self.lo <= 0, np.where(self.hi <= 0, np.nan, -np.inf), r.lo), r.hi)

    def tanh(self) -> Interval:
        return self.monotone(np.tanh, clip=(-1.0, 1.0))

    def atan(self) -> Interval:
        return self.monotone(np.arctan, clip=(-np.pi / 2 - 1e-15, np.pi / 2 + 1e-15))

    def atan2_cut(self, x: Interval):
        """Where the box ``self x x`` (``self`` is ``y``) meets the cut ``{x <= 0, y = 0}`` of
        ``atan2(y, x)``: across it atan2 jumps by 2 pi, and at the origin it is undefined."""
        return (x.lo <= 0) & self.contains_zero()

    def atan2(self, x: Interval) -> Interval:
        """``atan2(self, x)``: on a box off the cut the angle is continuous and its extremes lie at
        corners (a convex set away from the origin subtends a cone bounded by rays through
        vertices), widened by ``ELEMENTARY_ULPS``; a box meeting the cut gets the whole range."""
        with np.errstate(all="ignore"):
            corners = np.stack(np.broadcast_arrays(np.arctan2(self.lo, x.lo), np.arctan2(self.lo, x.hi),
                                                   np.arctan2(self.hi, x.lo), np.arctan2(self.hi, x.hi)))
        lo, hi = _widen(corners.min(axis=0), corners.max(axis=0), ELEMENTARY_ULPS)
        top = np.pi + 1e-15  # above pi, which the float np.pi is not
        cut = self.atan2_cut(x)
        return Interval(np.where(cut, -top, np.maximum(lo, -top)), np.where(cut, top, np.minimum(hi, top)))

    def _periodic(self, fn, peak_offset: float) -> Interval:
        """sin or cos: the endpoint values, widened, and +1 (-1) wherever the interval may hold a
        maximum ``peak_offset + 2 k pi`` (a minimum ``peak_offset + (2k+1) pi``).  The test is made
        on ``(x - peak_offset) / pi`` with a margin, so a doubtful case counts as inside."""
        with np.errstate(invalid="ignore"):
            a, b = fn(self.lo), fn(self.hi)
        lo, hi = _widen(np.minimum(a, b), np.maximum(a, b), ELEMENTARY_ULPS)
        with np.errstate(invalid="ignore"):
            k0 = np.ceil((self.lo - peak_offset) / np.pi - 1e-9)
            k1 = np.floor((self.hi - peak_offset) / np.pi + 1e-9)
        has = k1 >= k0
        max_in = has & ((np.mod(k0, 2) == 0) | (k1 > k0))
        min_in = has & ((np.mod(k0, 2) == 1) | (k1 > k0))
        # Wide or huge arguments: the whole range (the k test would lose its margin past ~1e6).
        wide = ~((self.hi - self.lo < 2 * np.pi) & (np.abs(self.lo) < 1e6) & (np.abs(self.hi) < 1e6))
        hi = np.where(max_in | wide, 1.0, np.minimum(hi, 1.0))
        lo = np.where(min_in | wide, -1.0, np.maximum(lo, -1.0))
        nan = np.isnan(self.lo) | np.isnan(self.hi)
        return Interval(np.where(nan, np.nan, lo), np.where(nan, np.nan, hi))

    def sin(self) -> Interval:
        return self._periodic(np.sin, np.pi / 2)

    def cos(self) -> Interval:
        return self._periodic(np.cos, 0.0)

    def tan(self) -> Interval:
        # Monotone between asymptotes at pi/2 + k pi; an interval holding one has no bound.
        k0 = np.ceil((self.lo - np.pi / 2) / np.pi - 1e-9)
        k1 = np.floor((self.hi - np.pi / 2) / np.pi + 1e-9)
        r = self.monotone(np.tan)
        # Huge arguments: the k test would lose its margin, so they count as holding a pole.
        pole = (k1 >= k0) | ~((np.abs(self.lo) < 1e6) & (np.abs(self.hi) < 1e6))
        return Interval(np.where(pole, -np.inf, r.lo), np.where(pole, np.inf, r.hi))

    # -- comparisons: 0/1 valued, [0, 1] where undecided ------------------------------------
    @staticmethod
    def _truth(true, false) -> Interval:
        return Interval(np.where(true, 1.0, 0.0), np.where(false, 0.0, 1.0))

    def lt(self, other: Interval) -> Interval:
        return self._truth(self.hi < other.lo, self.lo >= other.hi)

    def le(self, other: Interval) -> Interval:
        return self._truth(self.hi <= other.lo, self.lo > other.hi)

    def eq(self, other: Interval) -> Interval:
        point = (self.lo == self.hi) & (other.lo == other.hi) & (self.lo == other.lo)
        return self._truth(point, (self.hi < other.lo) | (self.lo > other.hi))

    def excludes_zero(self):
        """Wholly positive or wholly negative; never where a bound is NaN (no enclosure)."""
        return ((self.lo > 0) & (self.hi > 0)) | ((self.lo < 0) & (self.hi < 0))

    def logical_not(self) -> Interval:
        return self._truth((self.lo == 0) & (self.hi == 0), self.excludes_zero())

    def if_else_zero(self, value: Interval) -> Interval:
        """CasADi's ``if_else_zero(self, value)``: 0 where the condition is 0, else ``value``."""
        false = (self.lo == 0) & (self.hi == 0)
        true = self.excludes_zero()
        lo = np.where(false, 0.0, np.where(true, value.lo, np.minimum(value.lo, 0.0)))
        hi = np.where(false, 0.0, np.where(true, value.hi, np.maximum(value.hi, 0.0)))
        return Interval(lo, hi)
