"""Built-in models and terms a problem file can name, and loading user modules.

A user model is a Python function named in the problem file (``module`` +
``factory``); it is imported, never ``eval``-ed, and called with the file's
``parameters`` as keyword arguments.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from pathlib import Path
from typing import Callable

from casroa.errors import ProblemFileError
from casroa.problems.spec import ComponentSpec
from casroa.systems import PayloadDragDisturbance, cubic_strip, planar_quadrotor, van_der_pol_reversed

__all__ = ["BUILTIN_SYSTEMS", "BUILTIN_TERMS", "resolve_factory", "build_component"]

BUILTIN_SYSTEMS: dict[str, Callable] = {
    "planar_quadrotor": planar_quadrotor,
    "van_der_pol_reversed": van_der_pol_reversed,
    "cubic_strip": cubic_strip,
}
BUILTIN_TERMS: dict[str, Callable] = {
    "payload_drag": PayloadDragDisturbance,
}


def _import(problem_path: Path, module: str, key: str):
    if module.endswith(".py"):
        file = (problem_path.parent / module).resolve()
        if not file.is_file():
            raise ProblemFileError(problem_path, f"{key}.module", "an existing .py file (relative to the problem file)",
                                   module, detail=f"no file at {file.name}")
        mod_name = f"casroa_user_{file.stem}_{abs(hash(str(file)))}"
        spec = importlib.util.spec_from_file_location(mod_name, file)
        mod = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:
            raise ProblemFileError(problem_path, f"{key}.module", "a Python file that imports cleanly", module,
                                   detail=f"{type(exc).__name__}: {exc}") from None
        sys.modules.setdefault(mod_name, mod)
        return mod
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ProblemFileError(problem_path, f"{key}.module", "an importable Python module or a .py file", module,
                               detail=str(exc)) from None


def resolve_factory(problem_path: Path, comp: ComponentSpec, builtins: dict[str, Callable], builtin_key: str) -> Callable:
    if comp.name is not None:
        if comp.name not in builtins:
            raise ProblemFileError(problem_path, f"{comp.key}.{builtin_key}", f"one of {sorted(builtins)}", comp.name)
        return builtins[comp.name]
    mod = _import(problem_path, comp.module, comp.key)
    fn = getattr(mod, comp.factory, None)
    if not callable(fn):
        raise ProblemFileError(problem_path, f"{comp.key}.factory", f"a function defined in '{comp.module}'",
                               comp.factory)
    return fn


def build_component(problem_path: Path, comp: ComponentSpec, builtins: dict[str, Callable], builtin_key: str,
                    expected_type: type):
    """Call the component's factory with its parameters and check what it returns."""
    fn = resolve_factory(problem_path, comp, builtins, builtin_key)
    try:
        sig = inspect.signature(fn)
        sig.bind(**comp.parameters)
    except TypeError as exc:
        accepted = [p for p in inspect.signature(fn).parameters]
        raise ProblemFileError(problem_path, f"{comp.key}.parameters", f"parameters among {accepted}",
                               sorted(comp.parameters), detail=str(exc)) from None
    try:
        obj = fn(**comp.parameters)
    except (ValueError, TypeError) as exc:
        raise ProblemFileError(problem_path, f"{comp.key}.parameters", "valid parameters", dict(comp.parameters),
                               detail=str(exc)) from None
    if not isinstance(obj, expected_type):
        raise ProblemFileError(problem_path, f"{comp.key}.factory", f"a function returning a {expected_type.__name__}",
                               f"{type(obj).__name__}")
    return obj
