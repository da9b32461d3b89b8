"""Exact rational numbers for the proofs: GMP's (gmpy2's ``mpq``).

The exact checks (Taylor models, SOS identities, Gram pivots) spend their time in rational
arithmetic.  ``fractions.Fraction`` is pure Python (a gcd in Python per operation); ``mpq``
does the same exact arithmetic in GMP, about 30x faster here (a*b + a on 60-bit dyadics:
0.24 us against 7 us).  Exact arithmetic has one answer, so the proofs and their numbers are
the same whichever type computes them.

Two differences from ``Fraction`` matter to callers: ``mpq`` does not take numpy scalars
(:func:`rational` converts them), and ``mpq * float`` is a GMP float (``mpfr``), not a
``float``: convert with ``float()`` before mixing with floats.
"""

from __future__ import annotations

import fractions
import numbers

from gmpy2 import mpq

__all__ = ["Rational", "is_rational", "rational"]

Rational = mpq


def rational(x, den=None) -> mpq:
    """``x`` (or ``x / den``) exactly: an int, a float (numpy's too), a ``Fraction`` or an ``mpq``.
    A float is taken to the bit; NaN and infinities raise ``ValueError``/``OverflowError``."""
    if den is not None:
        return mpq(int(x), int(den)) if isinstance(x, numbers.Integral) else mpq(x) / mpq(den)
    try:
        return mpq(x)
    except TypeError:  # numpy scalars
        if isinstance(x, numbers.Integral):
            return mpq(int(x))
        return mpq(float(x))


def is_rational(x) -> bool:
    """An exact rational (``mpq`` or ``Fraction``), not a float or an int."""
    return isinstance(x, (mpq, fractions.Fraction))
