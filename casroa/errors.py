"""Exceptions raised by casroa.

Each error also inherits the builtin it refines, so callers that catch
``ValueError`` or ``FileNotFoundError`` keep working.
"""

from __future__ import annotations

__all__ = [
    "CasroaError",
    "InvalidSetting",
    "ModelDefinitionError",
    "ModelError",
    "NonPolynomialError",
    "NotLinearisable",
    "ProblemFileError",
    "SolverError",
]


class CasroaError(Exception):
    """Base class of every error casroa raises on purpose."""


class ModelError(CasroaError, ValueError):
    """A model, controller or setting is inconsistent (wrong shape, unknown name)."""


class InvalidSetting(ModelError):
    """A setting outside what it may be.  ``field`` is the settings field (the problem file's key
    of the same name), so a reader can name the key without parsing the message."""

    def __init__(self, field: str, expected: str, given: object):
        self.field = field
        self.expected = expected
        self.given = given
        super().__init__(f"{field} must be {expected}, got {given!r}")


class ModelDefinitionError(ModelError):
    """A model's own definition is inconsistent (shapes, names, stray symbols): its code is at fault."""


class NotLinearisable(ModelError):
    """The model's right-hand side or its Jacobian is not finite at the point where it is
    linearised (``x2/x1`` or ``sqrt(abs(x1))`` at 0): the model itself is at fault, not a setting."""


class SolverError(CasroaError, RuntimeError):
    """A numerical step (root-finder, Riccati equation) did not succeed."""


class NonPolynomialError(CasroaError, ValueError):
    """An expression that must be polynomial contains another operation."""


class ProblemFileError(CasroaError, ValueError):
    """A problem file is unreadable or invalid.

    The message always names the file and the key, what was expected and what
    was given, so the user can fix the file without reading a traceback.
    """

    def __init__(self, path, key: str, expected: str, given: object | None = None, *, detail: str = ""):
        self.path = str(path)
        self.key = key
        self.expected = expected
        self.given = given
        where = f"{self.path}: key '{key}'" if key else self.path
        msg = f"{where}: expected {expected}"
        if given is not None:
            msg += f", but got {given!r}"
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)
