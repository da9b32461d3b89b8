"""Typed reading of TOML tables, with errors that name the file and the key."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Mapping

from casroa.errors import InvalidSetting, ProblemFileError

__all__ = ["TableReader", "settings_from_table"]


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class TableReader:
    """Reads one TOML table; every key must be consumed or declared, else it is unknown."""

    def __init__(self, path: Path, prefix: str, table: Any, allowed: set[str] | None = None):
        self.path = path
        self.prefix = prefix
        if not isinstance(table, Mapping):
            raise ProblemFileError(path, prefix, "a table", table)
        self.table = dict(table)
        self.allowed = allowed
        self._seen: set[str] = set()
        self._known: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def declare(self, names) -> None:
        """Keys this table knows even if the file leaves them out (listed when a key is unknown)."""
        self._known.update(names)

    def accept_all(self) -> dict:
        """Take every key as read (a table passed on whole, e.g. a factory's parameters)."""
        self._seen.update(self.table)
        return dict(self.table)

    def has(self, name: str) -> bool:
        return name in self.table

    def raw(self, name: str, default=None):
        self._seen.add(name)
        return self.table.get(name, default)

    def fail(self, name: str, expected: str, given=None, detail: str = "") -> ProblemFileError:
        return ProblemFileError(self.path, self.key(name), expected, given, detail=detail)

    def string(self, name: str, default: str | None = None, *, choices: tuple[str, ...] | None = None,
               required: bool = False) -> str | None:
        if required and name not in self.table:
            raise self.fail(name, "a string" + (f" (one of {list(choices)})" if choices else ""),
                            detail="the key is missing")
        v = self.raw(name, default)
        if v is None:
            return None
        if not isinstance(v, str):
            raise self.fail(name, "a string", v)
        if choices is not None and v not in choices:
            raise self.fail(name, f"one of {list(choices)}", v)
        return v

    def number(self, name: str, default: float | None = None, *, integer: bool = False) -> float | int | None:
        v = self.raw(name, default)
        if v is None:
            return None
        if integer:
            if not isinstance(v, int) or isinstance(v, bool):
                raise self.fail(name, "an integer", v)
            return v
        if not _is_number(v):
            raise self.fail(name, "a finite number", v)
        return float(v)

    def numbers(self, name: str, default=None, *, length: int | None = None) -> list[float] | None:
        v = self.raw(name, default)
        if v is None:
            return None
        if not isinstance(v, list) or not all(_is_number(e) for e in v):
            raise self.fail(name, "a list of numbers", v)
        if length is not None and len(v) != length:
            raise self.fail(name, f"a list of {length} numbers", v)
        return [float(e) for e in v]

    def strings(self, name: str, default=None, *, length: int | None = None) -> list[str] | None:
        v = self.raw(name, default)
        if v is None:
            return None
        if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
            raise self.fail(name, "a list of strings", v)
        if length is not None and len(v) != length:
            raise self.fail(name, f"a list of {length} strings", v)
        return list(v)

    def subtable(self, name: str, allowed: set[str] | None = None, *, required: bool = False) -> "TableReader | None":
        if name not in self.table:
            if required:
                raise self.fail(name, "a table", detail="the table is missing")
            return None
        return TableReader(self.path, self.key(name), self.raw(name), allowed)

    def finish(self) -> None:
        """Reject keys nobody read (typos are the commonest problem-file error)."""
        unknown = sorted(set(self.table) - self._seen - (self.allowed or set()))
        if unknown:
            known = sorted(self._seen | self._known | (self.allowed or set()))
            raise ProblemFileError(self.path, self.key(unknown[0]), f"one of the known keys {known}",
                                   detail="unknown key")


def settings_from_table(cls, reader: TableReader, *, fixed: Mapping[str, Any] | None = None, finish: bool = True):
    """Build the frozen settings dataclass ``cls`` from a table, key by key.

    Types come from the dataclass annotations (float, int, bool, str, tuple, optional); a field
    whose type is itself a settings dataclass is read from the same table, its fields beside
    ``cls``'s own (``[target]`` holds the converged set's method and its interval proof's keys).
    ``fixed``: values not read from the file (a seed), given to whichever class has the field.
    A value the dataclass refuses (:class:`~casroa.errors.InvalidSetting`) is re-raised naming the
    key of its field.
    """
    fixed = dict(fixed or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {k: v for k, v in fixed.items() if k in names}
    reader.declare(n for n in names if n not in kwargs)
    for f in dataclasses.fields(cls):
        if f.name in kwargs:
            continue
        hint = hints[f.name]
        base = typing.get_origin(hint) or hint
        if base in (typing.Union, types.UnionType):
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
            base = typing.get_origin(hint) or hint
        if dataclasses.is_dataclass(base):
            kwargs[f.name] = settings_from_table(base, reader, fixed=fixed, finish=False)
            continue
        if not reader.has(f.name):
            continue
        if base is bool:
            v = reader.raw(f.name)
            if not isinstance(v, bool):
                raise reader.fail(f.name, "true or false", v)
            kwargs[f.name] = v
        elif base is float:
            kwargs[f.name] = reader.number(f.name)
        elif base is int:
            kwargs[f.name] = reader.number(f.name, integer=True)
        elif base is str:
            kwargs[f.name] = reader.string(f.name)
        elif base is tuple:
            v = reader.raw(f.name)
            if not isinstance(v, list):
                raise reader.fail(f.name, "a list", v)
            kwargs[f.name] = tuple(tuple(e) if isinstance(e, list) else e for e in v)
        else:  # pragma: no cover - a settings class with a field type we do not read
            raise TypeError(f"cannot read field {f.name} of type {hint}")
    if finish:
        reader.finish()
    try:
        return cls(**kwargs)
    except InvalidSetting as exc:
        raise ProblemFileError(reader.path, reader.key(exc.field), exc.expected, exc.given) from None
    except (TypeError, ValueError) as exc:
        raise ProblemFileError(reader.path, reader.prefix, "valid settings", detail=str(exc)) from None
