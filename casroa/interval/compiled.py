"""The interval replay of an SX algorithm as one compiled C loop: the same rules, without numpy's passes.

:mod:`casroa.interval.levels` runs a program level by level, each group of operations a few numpy
calls on a ``(k, N)`` array; on a learned loop's Jacobian (10,000 instructions, a network inside)
that is about 20 ns per interval operation, most of it memory traffic of the value table and the
twenty-odd passes of an outward-rounded product.  Here a fixed C interpreter (compiled once per
machine into the kernel cache, :mod:`casroa.c_library`, with IEEE flags: no fast math, no
fused multiply-add) runs CasADi's instructions over blocks of boxes, in its work slots.

Every rule is :mod:`casroa.interval.arithmetic`'s, written again elementwise:

- ``+ - * /``, ``sqrt``, ``min``, ``max``, ``|x|``, comparisons, ``floor``, integer powers are
  exact or correctly rounded, so each bound is bit for bit the numpy replay's (NaN bounds and
  ``0 * inf = 0`` included; ``tests/test_interval_compiled.py`` compares them);
- ``exp log sin cos tan tanh atan`` come from the C library the interpreter links (glibc: at most
  1-2 ulp off, by its own tables) where numpy uses its SIMD kernels: both are moved
  ``ELEMENTARY_ULPS`` ulps outward, which is sound only if the library errs by less:
  ``tests/test_interval_reference.py`` checks both against arb's proven balls, on the machine it
  runs on.  So on a loop
  with such functions a bound can differ from the numpy replay's in its last bits.

Programs with ``atan2`` (its cut mask), ``erf``, ``erfinv`` or a power whose exponent is not a
graph constant stay on the numpy replay, as does everything where no C compiler is found.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from casroa.c_library import STRICT_FLAGS, CompileError, build_library
from casroa.interval.arithmetic import ELEMENTARY_ULPS, Interval

__all__ = ["CompiledProgram", "compile_program"]

log = logging.getLogger(__name__)

# The interpreter's own operation codes (independent of CasADi's numbering).
_CODES = {
    ca.OP_ADD: 3, ca.OP_SUB: 4, ca.OP_MUL: 5, ca.OP_DIV: 6, ca.OP_NEG: 7, ca.OP_TWICE: 8, ca.OP_SQ: 9,
    ca.OP_ASSIGN: 10, ca.OP_INV: 11, ca.OP_SQRT: 12, ca.OP_FABS: 13, ca.OP_SIGN: 14, ca.OP_FMIN: 15,
    ca.OP_FMAX: 16, ca.OP_EXP: 17, ca.OP_LOG: 18, ca.OP_TANH: 19, ca.OP_ATAN: 20, ca.OP_SIN: 21,
    ca.OP_COS: 22, ca.OP_TAN: 23, ca.OP_LT: 24, ca.OP_LE: 25, ca.OP_EQ: 26, ca.OP_NE: 27, ca.OP_AND: 28,
    ca.OP_OR: 29, ca.OP_NOT: 30, ca.OP_IF_ELSE_ZERO: 31, ca.OP_FLOOR: 32, ca.OP_CEIL: 33,
}
_INPUT, _OUTPUT, _CONST, _POWI, _POWGEN = 0, 1, 2, 34, 36
_BINARY = {ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_FMIN, ca.OP_FMAX, ca.OP_LT, ca.OP_LE, ca.OP_EQ,
           ca.OP_NE, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO}

_BLOCK = 64  # boxes per pass of the program (the work slots of a block stay in cache)

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <float.h>

#define ULPS %(ulps)d
#define BLOCK %(block)d

static inline double from_bits(uint64_t i) { double x; memcpy(&x, &i, 8); return x; }
static inline uint64_t to_bits(double x) { uint64_t i; memcpy(&i, &x, 8); return i; }
/* nextafter(x, -inf) and nextafter(x, +inf), bit for bit: the IEEE bits stepped as an integer
   (a finite nonzero x moves one ulp by its sign), nextafter itself where that step is wrong (a
   zero crossed, an infinity, a NaN), as casroa.interval.arithmetic._step does */
static inline double rd(double x) {
    uint64_t u = to_bits(x);  /* unsigned: the step wraps (from -0.0) without undefined behaviour */
    double r = from_bits(u >> 63 ? u + 1 : u - 1);
    return __builtin_expect(isfinite(r) && x == x, 1) ? r : nextafter(x, -INFINITY);
}
static inline double ru(double x) {
    uint64_t u = to_bits(x);
    double r = from_bits(u >> 63 ? u - 1 : u + 1);
    return __builtin_expect(isfinite(r) && x == x, 1) ? r : nextafter(x, INFINITY);
}
/* numpy's minimum and maximum: a NaN in either gives NaN */
static inline double nmin(double a, double b) { return (a != a || b != b) ? NAN : (a < b ? a : b); }
static inline double nmax(double a, double b) { return (a != a || b != b) ? NAN : (a > b ? a : b); }
/* numpy's spacing: the step to the next float away from zero (NaN at infinities) */
static inline double spacing(double x) {
    if (x != x) return x;
    if (isinf(x)) return NAN;
    if (x == 0) return DBL_TRUE_MIN;
    return from_bits(to_bits(x) + 1u) - x;
}
static inline double widen_lo(double v) { return v - ULPS * fabs(spacing(v)); }
static inline double widen_hi(double v) { return v + ULPS * fabs(spacing(v)); }
static inline int cz(double lo, double hi) { return lo <= 0 && hi >= 0; }
static inline double pymod2(double k) { double r = fmod(k, 2.0); if (r != 0 && r < 0) r += 2.0; return r; }

static inline double min4(double a, double b, double c, double d) {
    double x = a < b ? a : b, y = c < d ? c : d;
    return x < y ? x : y;
}
static inline double max4(double a, double b, double c, double d) {
    double x = a > b ? a : b, y = c > d ? c : d;
    return x > y ? x : y;
}
static inline void mul(double alo, double ahi, double blo, double bhi, double *lo, double *hi) {
    double p0 = alo * blo, p1 = alo * bhi, p2 = ahi * blo, p3 = ahi * bhi;
    if (__builtin_expect(p0 != p0 || p1 != p1 || p2 != p2 || p3 != p3, 0)) {
        /* 0 * inf is 0; a NaN bound stays NaN */
        if (p0 != p0 && (alo == 0 || blo == 0)) p0 = 0.0;
        if (p1 != p1 && (alo == 0 || bhi == 0)) p1 = 0.0;
        if (p2 != p2 && (ahi == 0 || blo == 0)) p2 = 0.0;
        if (p3 != p3 && (ahi == 0 || bhi == 0)) p3 = 0.0;
        *lo = rd(nmin(nmin(nmin(p0, p1), p2), p3));
        *hi = ru(nmax(nmax(nmax(p0, p1), p2), p3));
        return;
    }
    /* no NaN: the hull in any order is numpy's (a zero's sign is lost in the rounding) */
    *lo = rd(min4(p0, p1, p2, p3));
    *hi = ru(max4(p0, p1, p2, p3));
}
static inline void divide(double alo, double ahi, double blo, double bhi, double *lo, double *hi) {
    double q0 = alo / blo, q1 = alo / bhi, q2 = ahi / blo, q3 = ahi / bhi;
    int z = cz(blo, bhi);
    double l = rd(nmin(nmin(nmin(q0, q1), q2), q3)), h = ru(nmax(nmax(nmax(q0, q1), q2), q3));
    *lo = z ? -INFINITY : l;
    *hi = z ? INFINITY : h;
}
static inline void square(double alo, double ahi, double *lo, double *hi) {
    double a = alo * alo, b = ahi * ahi;
    double l = rd(nmin(a, b));
    *lo = cz(alo, ahi) ? 0.0 : l;
    *hi = ru(nmax(a, b));
}
static void power(double alo, double ahi, int n, double *lo, double *hi) {
    if (n == 0) { *lo = 1.0; *hi = 1.0; return; }
    if (n == 1) { *lo = alo; *hi = ahi; return; }
    double hl, hh;
    power(alo, ahi, n / 2, &hl, &hh);
    square(hl, hh, &hl, &hh);
    if (n %% 2) mul(hl, hh, alo, ahi, lo, hi); else { *lo = hl; *hi = hh; }
}
static inline void monotone(double (*fn)(double), double alo, double ahi, double *lo, double *hi) {
    *lo = widen_lo(fn(alo));
    *hi = widen_hi(fn(ahi));
}
static inline double clip(double x, double a, double b) { return nmin(nmax(x, a), b); }
static inline void expo(double alo, double ahi, double *lo, double *hi) {
    monotone(exp, alo, ahi, lo, hi);
    *lo = nmax(*lo, 0.0);
}
static inline void logarithm(double alo, double ahi, double *lo, double *hi) {
    monotone(log, alo, ahi, lo, hi);
    if (alo <= 0) *lo = ahi <= 0 ? NAN : -INFINITY;
}
static inline void periodic(double (*fn)(double), double peak, double alo, double ahi, double *lo, double *hi) {
    double a = fn(alo), b = fn(ahi);
    double l = widen_lo(nmin(a, b)), h = widen_hi(nmax(a, b));
    double k0 = ceil((alo - peak) / M_PI - 1e-9), k1 = floor((ahi - peak) / M_PI + 1e-9);
    int has = k1 >= k0;
    int max_in = has && (pymod2(k0) == 0 || k1 > k0);
    int min_in = has && (pymod2(k0) == 1 || k1 > k0);
    int wide = !((ahi - alo < 2 * M_PI) && (fabs(alo) < 1e6) && (fabs(ahi) < 1e6));
    h = (max_in || wide) ? 1.0 : nmin(h, 1.0);
    l = (min_in || wide) ? -1.0 : nmax(l, -1.0);
    int nan = alo != alo || ahi != ahi;
    *lo = nan ? NAN : l;
    *hi = nan ? NAN : h;
}
static inline void tangent(double alo, double ahi, double *lo, double *hi) {
    double k0 = ceil((alo - M_PI / 2) / M_PI - 1e-9), k1 = floor((ahi - M_PI / 2) / M_PI + 1e-9);
    double l, h;
    monotone(tan, alo, ahi, &l, &h);
    int pole = (k1 >= k0) || !((fabs(alo) < 1e6) && (fabs(ahi) < 1e6));
    *lo = pole ? -INFINITY : l;
    *hi = pole ? INFINITY : h;
}
static inline void truth(int t, int f, double *lo, double *hi) { *lo = t ? 1.0 : 0.0; *hi = f ? 0.0 : 1.0; }
/* excludes zero: a NaN bound (no enclosure) never does */
static inline int xz(double lo, double hi) { return (lo > 0 && hi > 0) || (lo < 0 && hi < 0); }
static inline void lnot(double alo, double ahi, double *lo, double *hi) {
    truth(alo == 0 && ahi == 0, xz(alo, ahi), lo, hi);
}
static inline void equal(double alo, double ahi, double blo, double bhi, double *lo, double *hi) {
    int point = alo == ahi && blo == bhi && alo == blo;
    truth(point, ahi < blo || alo > bhi, lo, hi);
}
/* 2 x is exact unless it overflows: then a finite x's double is above the largest float, not infinite */
static inline double twice_lo(double x) { double y = 2 * x; return y == INFINITY && isfinite(x) ? DBL_MAX : y; }
static inline double sgn(double x) { return x != x ? x : (x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0)); }

/* prog: rows (op, out, a, b); INPUT: out slot, a = input row; OUTPUT: out = output row, a slot;
   CONST: a = index into consts; POWI: b = the exponent; POWGEN: b = index of the exponent.
   Inputs and outputs: rows of n boxes. */
void casroa_interval_vm(const int32_t *prog, int32_t n_ins, const double *consts, int32_t n_w,
                        const double *in_lo, const double *in_hi, double *out_lo, double *out_hi,
                        double *w_lo, double *w_hi, int64_t n) {
    for (int64_t s = 0; s < n; s += BLOCK) {
        int64_t m = n - s < BLOCK ? n - s : BLOCK;
        for (int32_t k = 0; k < n_ins; k++) {
            const int32_t *p = prog + 4 * k;
            int32_t op = p[0];
            double *ol = w_lo + (int64_t)p[1] * BLOCK, *oh = w_hi + (int64_t)p[1] * BLOCK;
            const double *al = w_lo + (int64_t)p[2] * BLOCK, *ah = w_hi + (int64_t)p[2] * BLOCK;
            const double *bl = w_lo + (int64_t)p[3] * BLOCK, *bh = w_hi + (int64_t)p[3] * BLOCK;
            int64_t e;
            switch (op) {
            case 0:
                memcpy(ol, in_lo + (int64_t)p[2] * n + s, m * 8);
                memcpy(oh, in_hi + (int64_t)p[2] * n + s, m * 8);
                break;
            case 1:
                memcpy(out_lo + (int64_t)p[1] * n + s, w_lo + (int64_t)p[2] * BLOCK, m * 8);
                memcpy(out_hi + (int64_t)p[1] * n + s, w_hi + (int64_t)p[2] * BLOCK, m * 8);
                break;
            case 2: for (e = 0; e < m; e++) { ol[e] = consts[p[2]]; oh[e] = consts[p[2]]; } break;
            /* every rule reads its arguments before it writes: an output slot may be an input's */
            case 3:
                for (e = 0; e < m; e++) { double l = rd(al[e] + bl[e]), h = ru(ah[e] + bh[e]); ol[e] = l; oh[e] = h; }
                break;
            case 4:
                for (e = 0; e < m; e++) { double l = rd(al[e] - bh[e]), h = ru(ah[e] - bl[e]); ol[e] = l; oh[e] = h; }
                break;
            case 5: for (e = 0; e < m; e++) mul(al[e], ah[e], bl[e], bh[e], ol + e, oh + e); break;
            case 6: for (e = 0; e < m; e++) divide(al[e], ah[e], bl[e], bh[e], ol + e, oh + e); break;
            case 7: for (e = 0; e < m; e++) { double l = -ah[e], h = -al[e]; ol[e] = l; oh[e] = h; } break;
            case 8: for (e = 0; e < m; e++) { ol[e] = twice_lo(al[e]); oh[e] = -twice_lo(-ah[e]); } break;
            case 9: for (e = 0; e < m; e++) square(al[e], ah[e], ol + e, oh + e); break;
            case 10: for (e = 0; e < m; e++) { ol[e] = al[e]; oh[e] = ah[e]; } break;
            case 11: for (e = 0; e < m; e++) divide(1.0, 1.0, al[e], ah[e], ol + e, oh + e); break;
            case 12:
                for (e = 0; e < m; e++) {
                    double l = al[e] <= 0 ? 0.0 : rd(sqrt(nmax(al[e], 0.0))), h = ru(sqrt(ah[e]));
                    ol[e] = ah[e] < 0 ? NAN : l; oh[e] = h;
                }
                break;
            case 13:
                for (e = 0; e < m; e++) {
                    double a = fabs(al[e]), b = fabs(ah[e]), l = cz(al[e], ah[e]) ? 0.0 : nmin(a, b);
                    oh[e] = nmax(a, b); ol[e] = l;
                }
                break;
            case 14: for (e = 0; e < m; e++) { ol[e] = sgn(al[e]); oh[e] = sgn(ah[e]); } break;
            case 15:
                for (e = 0; e < m; e++) { double l = nmin(al[e], bl[e]), h = nmin(ah[e], bh[e]); ol[e] = l; oh[e] = h; }
                break;
            case 16:
                for (e = 0; e < m; e++) { double l = nmax(al[e], bl[e]), h = nmax(ah[e], bh[e]); ol[e] = l; oh[e] = h; }
                break;
            case 17: for (e = 0; e < m; e++) expo(al[e], ah[e], ol + e, oh + e); break;
            case 18: for (e = 0; e < m; e++) logarithm(al[e], ah[e], ol + e, oh + e); break;
            case 19:
                for (e = 0; e < m; e++) {
                    double l, h; monotone(tanh, al[e], ah[e], &l, &h);
                    ol[e] = clip(l, -1.0, 1.0); oh[e] = clip(h, -1.0, 1.0);
                }
                break;
            case 20:
                for (e = 0; e < m; e++) {
                    double l, h; monotone(atan, al[e], ah[e], &l, &h);
                    ol[e] = clip(l, -M_PI / 2 - 1e-15, M_PI / 2 + 1e-15);
                    oh[e] = clip(h, -M_PI / 2 - 1e-15, M_PI / 2 + 1e-15);
                }
                break;
            case 21: for (e = 0; e < m; e++) periodic(sin, M_PI / 2, al[e], ah[e], ol + e, oh + e); break;
            case 22: for (e = 0; e < m; e++) periodic(cos, 0.0, al[e], ah[e], ol + e, oh + e); break;
            case 23: for (e = 0; e < m; e++) tangent(al[e], ah[e], ol + e, oh + e); break;
            case 24: for (e = 0; e < m; e++) truth(ah[e] < bl[e], al[e] >= bh[e], ol + e, oh + e); break;
            case 25: for (e = 0; e < m; e++) truth(ah[e] <= bl[e], al[e] > bh[e], ol + e, oh + e); break;
            case 26: for (e = 0; e < m; e++) equal(al[e], ah[e], bl[e], bh[e], ol + e, oh + e); break;
            case 27:
                for (e = 0; e < m; e++) {
                    double l, h; equal(al[e], ah[e], bl[e], bh[e], &l, &h); lnot(l, h, ol + e, oh + e);
                }
                break;
            case 28:
                for (e = 0; e < m; e++) {
                    double a0, a1, b0, b1;
                    lnot(al[e], ah[e], &a0, &a1); lnot(a0, a1, &a0, &a1);
                    lnot(bl[e], bh[e], &b0, &b1); lnot(b0, b1, &b0, &b1);
                    mul(a0, a1, b0, b1, ol + e, oh + e);
                }
                break;
            case 29:
                for (e = 0; e < m; e++) {
                    double a0, a1, b0, b1, l, h;
                    lnot(al[e], ah[e], &a0, &a1); lnot(bl[e], bh[e], &b0, &b1);
                    mul(a0, a1, b0, b1, &l, &h); lnot(l, h, ol + e, oh + e);
                }
                break;
            case 30: for (e = 0; e < m; e++) lnot(al[e], ah[e], ol + e, oh + e); break;
            case 31:
                for (e = 0; e < m; e++) {
                    int f = al[e] == 0 && ah[e] == 0, t = xz(al[e], ah[e]);
                    double l = f ? 0.0 : (t ? bl[e] : nmin(bl[e], 0.0)), h = f ? 0.0 : (t ? bh[e] : nmax(bh[e], 0.0));
                    ol[e] = l; oh[e] = h;
                }
                break;
            case 32: for (e = 0; e < m; e++) { ol[e] = floor(al[e]); oh[e] = floor(ah[e]); } break;
            case 33: for (e = 0; e < m; e++) { ol[e] = ceil(al[e]); oh[e] = ceil(ah[e]); } break;
            case 34: for (e = 0; e < m; e++) power(al[e], ah[e], p[3], ol + e, oh + e); break;
            default: for (e = 0; e < m; e++) { ol[e] = NAN; oh[e] = NAN; } break;  /* no such rule: no enclosure */
            case 36:
                for (e = 0; e < m; e++) {
                    double l, h; logarithm(al[e], ah[e], &l, &h);
                    mul(consts[p[3]], consts[p[3]], l, h, &l, &h);
                    expo(l, h, ol + e, oh + e);
                }
                break;
            }
        }
    }
}
""" % {"ulps": ELEMENTARY_ULPS, "block": _BLOCK}

_INT_P = ctypes.POINTER(ctypes.c_int32)
_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def _doubles(a: np.ndarray):
    return a.ctypes.data_as(_DOUBLE_P)


@functools.lru_cache(maxsize=1)
def _library():
    """The interpreter, loaded (compiled into the kernel cache on first use); None without a compiler."""
    try:
        lib = ctypes.CDLL(str(build_library(_SOURCE, "casroa_interval_vm", STRICT_FLAGS).path))
    except (CompileError, OSError) as exc:
        log.info("interval enclosures by the numpy replay: the compiled one is not available (%s)", exc)
        return None
    fn = lib.casroa_interval_vm
    fn.argtypes = [_INT_P, ctypes.c_int32, _DOUBLE_P, ctypes.c_int32, _DOUBLE_P, _DOUBLE_P, _DOUBLE_P, _DOUBLE_P,
                   _DOUBLE_P, _DOUBLE_P, ctypes.c_int64]
    fn.restype = None
    return fn


@dataclass(frozen=True, eq=False)
class CompiledProgram:
    """An :class:`~casroa.interval.evaluate.IntervalFunction`'s program, encoded for the interpreter:
    ``rows`` ``(code, out, a, b)``, the ``constants`` they index, the work slots, the output sizes."""

    rows: np.ndarray
    constants: np.ndarray
    n_work: int
    n_out: tuple[int, ...]

    def __call__(self, inputs, n: int) -> list[list[Interval]]:
        """``inputs[i][j]``: intervals broadcastable to ``(n,)``; the outputs, each of shape ``(n,)``."""
        flat = [iv for arg in inputs for iv in arg]
        in_lo = np.empty((max(len(flat), 1), n))
        in_hi = np.empty((max(len(flat), 1), n))
        for r, iv in enumerate(flat):
            in_lo[r], in_hi[r] = iv.lo, iv.hi
        out_lo, out_hi = self.rows_of_boxes(in_lo, in_hi)
        out, row = [], 0
        for m in self.n_out:
            out.append([Interval(out_lo[row + j], out_hi[row + j]) for j in range(m)])
            row += m
        return out

    def rows_of_boxes(self, in_lo: np.ndarray, in_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every input nonzero's bounds as a row of ``in_lo``, ``in_hi`` (``(n_inputs, n)``, one column
        per box) -> the outputs' bounds, ``(n_outputs, n)``: the interpreter's own layout, with no
        :class:`Interval` made per entry (the flow's Jacobians have hundreds)."""
        fn = _library()
        in_lo, in_hi = np.ascontiguousarray(in_lo, dtype=float), np.ascontiguousarray(in_hi, dtype=float)
        n = in_lo.shape[1]
        total = sum(self.n_out)
        out_lo, out_hi = np.zeros((max(total, 1), n)), np.zeros((max(total, 1), n))
        w_lo, w_hi = np.empty((self.n_work, _BLOCK)), np.empty((self.n_work, _BLOCK))
        fn(self.rows.ctypes.data_as(_INT_P), len(self.rows), _doubles(self.constants), self.n_work, _doubles(in_lo),
           _doubles(in_hi), _doubles(out_lo), _doubles(out_hi), _doubles(w_lo), _doubles(w_hi), n)
        return out_lo, out_hi


def compile_program(program, n_in: list[int], n_out: list[int]) -> CompiledProgram | None:
    """``program``: ``(op, inputs, outputs, constant)`` per instruction, as IntervalFunction holds it.
    None when an operation has no compiled rule (atan2, erf, erfinv, a power of a non-constant
    exponent) or no compiler is found: the caller keeps the numpy replay."""
    if _library() is None:
        return None
    in_offset = np.concatenate([[0], np.cumsum(n_in)]).astype(int)
    out_offset = np.concatenate([[0], np.cumsum(n_out)]).astype(int)
    rows, constants, slot_constant, n_work = [], [], {}, 1  # slot_constant: slots holding a graph constant
    for op, i, o, const in program:
        if op == ca.OP_OUTPUT:
            rows.append((_OUTPUT, out_offset[o[0]] + o[1], i[0], 0))
            continue
        if op == ca.OP_INPUT:
            rows.append((_INPUT, o[0], in_offset[i[0]] + i[1], 0))
        elif op == ca.OP_CONST:
            rows.append((_CONST, o[0], len(constants), 0))
            constants.append(const)
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            v = slot_constant.get(i[1])
            if v is None or not math.isfinite(v):
                return None
            if v == int(v) and 0 <= v <= 64:
                rows.append((_POWI, o[0], i[0], int(v)))
            elif v == 0.5:
                rows.append((_CODES[ca.OP_SQRT], o[0], i[0], 0))
            else:
                rows.append((_POWGEN, o[0], i[0], len(constants)))
                constants.append(v)
        elif op in _CODES:
            rows.append((_CODES[op], o[0], i[0], i[1] if op in _BINARY else 0))
        else:
            return None
        if op == ca.OP_CONST:
            slot_constant[o[0]] = const
        else:
            slot_constant.pop(o[0], None)
        n_work = max(n_work, o[0] + 1)
    return CompiledProgram(np.array(rows, dtype=np.int32).reshape(-1, 4), np.array(constants + [0.0], dtype=float),
                           n_work, tuple(n_out))
