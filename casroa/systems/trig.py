"""The trigonometry option shared by every part of one model.

``exact`` uses sin/cos; ``taylor3`` uses the paper's truncations
``sin(t) ~ t - t^3/6`` and ``cos(t) ~ 1 - t^2/2`` (polynomial, so the SOS
analysis can use the model as it is).
"""

from __future__ import annotations

from typing import Callable, Literal

import casadi as ca

from casroa.errors import ModelError

__all__ = ["Trig", "TRIG_MODES", "tan_sec", "trig_pair"]

Trig = Literal["exact", "taylor3"]
TRIG_MODES = ("exact", "taylor3")


def trig_pair(trig: str) -> tuple[Callable, Callable]:
    """Return ``(sin, cos)`` for the option ``trig``."""
    if trig == "exact":
        return ca.sin, ca.cos
    if trig == "taylor3":
        return (lambda t: t - t**3 / 6), (lambda t: 1 - t**2 / 2)
    raise ModelError(f"trig must be one of {list(TRIG_MODES)}, got {trig!r}")


def tan_sec(trig: str) -> tuple[Callable, Callable]:
    """Return ``(tan, sec)`` for the option ``trig``: the Euler-angle kinematics need them.

    ``exact`` builds them from ``sin`` and ``cos`` (which a rotation of the same angle needs anyway:
    the closed loop's merged subexpressions then call no tan of their own); ``taylor3`` truncates
    each at the same order as its sin/cos: ``tan(t) ~ t + t^3/3`` and ``sec(t) ~ 1 + t^2/2`` (so a
    ``taylor3`` model stays polynomial).
    """
    if trig == "exact":
        return (lambda t: ca.sin(t) / ca.cos(t)), (lambda t: 1 / ca.cos(t))
    if trig == "taylor3":
        return (lambda t: t + t**3 / 3), (lambda t: 1 + t**2 / 2)
    raise ModelError(f"trig must be one of {list(TRIG_MODES)}, got {trig!r}")
