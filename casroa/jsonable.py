"""Plain JSON types from numpy arrays, numpy scalars, enums and complex numbers (a leaf)."""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["jsonable"]


def jsonable(obj):
    """``obj`` with numpy arrays and scalars as lists and numbers, string enums as their values,
    and complex numbers as ``{"re": ..., "im": ...}``."""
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
