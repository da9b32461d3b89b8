"""casroa's JSON (a leaf): numpy arrays, numpy scalars, enums and complex numbers as plain JSON types,
and strict JSON files.

Every file casroa writes is strict JSON (RFC 8259), which ``jq``, JavaScript and strict parsers
read: a number that is not finite is written as one of the strings ``"NaN"``, ``"Infinity"`` and
``"-Infinity"`` (``Number(s)`` turns each back into the number in JavaScript), never as a bare
``NaN``; :func:`loads` reads such a file back with those strings as the floats they stand for.
"""

from __future__ import annotations

import enum
import json
import math

import numpy as np

__all__ = ["NON_FINITE", "dumps", "jsonable", "loads"]

# How a number that is not finite is written, and read back.
NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def jsonable(obj):
    """``obj`` with numpy arrays and scalars as lists and numbers, string enums as their values,
    and complex numbers as ``{"re": ..., "im": ...}`` (floats that are not finite stay floats)."""
    if isinstance(obj, dict):
        return {str(k.value if isinstance(k, enum.Enum) else k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, enum.Enum):
        return jsonable(obj.value)
    if isinstance(obj, complex) or isinstance(obj, np.complexfloating):
        return {"re": float(obj.real), "im": float(obj.imag)}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _strict(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return "NaN" if math.isnan(obj) else ("Infinity" if obj > 0 else "-Infinity")
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_strict(v) for v in obj]
    return obj


def _numbers(obj):
    if isinstance(obj, str):
        return NON_FINITE.get(obj, obj)
    if isinstance(obj, dict):
        return {k: _numbers(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_numbers(v) for v in obj]
    return obj


def dumps(obj, **kwargs) -> str:
    """``obj`` (through :func:`jsonable`) as strict JSON text, non-finite numbers as strings."""
    return json.dumps(_strict(jsonable(obj)), allow_nan=False, **kwargs)


def loads(text: str):
    """JSON text written by :func:`dumps` (or an older file with bare ``NaN``), the strings that stand
    for non-finite numbers read back as floats."""
    return _numbers(json.loads(text))
