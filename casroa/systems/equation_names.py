"""Which names a model written as equations may give its states, inputs and parameters.

A name must be one an equation can write and mean: a Python identifier (non-ASCII letters
included, ``θ``), no keyword, no function or constant of the equations, and in Unicode normal
form NFKC, because Python's parser normalises every identifier to NFKC (``ｘ1`` is read as
``x1``), so a name outside it could never be referenced.  States, inputs and parameters share
one namespace.
"""

from __future__ import annotations

import keyword
import unicodedata
from typing import Iterable, Sequence

from casroa.errors import InvalidSetting

__all__ = ["EquationNameError", "check_names"]

_ONE = {"states": "a state", "inputs": "an input", "parameters": "a parameter"}


class EquationNameError(InvalidSetting):
    """A name refused; ``field`` is the list it is in (``states``, ``inputs``, ``parameters``) and
    ``detail`` says which name and why."""

    def __init__(self, field: str, expected: str, given: object, detail: str):
        super().__init__(field, expected, given)
        self.detail = detail
        self.args = (f"{self.args[0]} ({detail})",)


def _why_not(name, reserved: Iterable[str]) -> tuple[str, str] | None:
    """``(expected, detail)`` when ``name`` cannot name a symbol of the equations, else None."""
    if not isinstance(name, str) or not name.isidentifier():
        return ("identifiers (a letter or _, then letters, digits or _)", f"{name!r} is not one")
    if keyword.iskeyword(name):
        return ("identifiers that are not Python keywords", f"{name!r} is a keyword")
    normal = unicodedata.normalize("NFKC", name)
    if normal != name:
        return ("names in Unicode normal form NFKC",
                f"Python reads {name!r} as {normal!r} in an equation, so no equation could name it: "
                f"write {normal!r}")
    if name in reserved:
        return (f"names other than the functions and constants of the equations ({', '.join(sorted(reserved))})",
                f"{name!r} is one of them")
    return None


def check_names(states: Sequence[str], inputs: Sequence[str], parameters: Sequence[str],
                reserved: Iterable[str]) -> None:
    """Raise :class:`EquationNameError` for the first name that cannot be used, or that is used
    twice; a name used twice is reported in the first list that holds it (states, then inputs)."""
    reserved = frozenset(reserved)
    lists = {"states": list(states), "inputs": list(inputs), "parameters": list(parameters)}
    for field, names in lists.items():
        for n in names:
            why = _why_not(n, reserved)
            if why is not None:
                raise EquationNameError(field, why[0], names, why[1])
    owner: dict[str, str] = {}
    for field, names in lists.items():
        for n in names:
            if n in owner:
                first = owner[n]
                detail = f"{n!r} appears twice" if first == field else f"{n!r} is also {_ONE[field]}"
                raise EquationNameError(first, "distinct names (states, inputs and parameters share one namespace)",
                                        lists[first], detail)
            owner[n] = field
