"""Built-in models and terms a problem file can name, and loading user modules.

A user model is a Python function named in the problem file (``module`` +
``factory``); it is imported, never ``eval``-ed, and called with the file's
``parameters`` as keyword arguments.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import re
import sys
from pathlib import Path
from typing import Callable

from casroa.errors import InvalidSetting, ModelDefinitionError, ModelError, ProblemFileError
from casroa.nn.io import network_files
from casroa.problems.spec import ComponentSpec
from casroa.systems import (
    PayloadDragDisturbance, PayloadDragDisturbance3D, cubic_strip, network_disturbance, planar_quadrotor, quadrotor3d,
    van_der_pol_reversed,
)
from casroa.systems.base import ControlSystem
from casroa.systems.equations import EquationError, system_from_equations

__all__ = ["BUILTIN_SYSTEMS", "BUILTIN_TERMS", "build_component", "build_equations", "resolve_factory"]

BUILTIN_SYSTEMS: dict[str, Callable] = {
    "planar_quadrotor": planar_quadrotor,
    "quadrotor3d": quadrotor3d,
    "van_der_pol_reversed": van_der_pol_reversed,
    "cubic_strip": cubic_strip,
}
BUILTIN_TERMS: dict[str, Callable] = {
    "payload_drag": PayloadDragDisturbance,
    "payload_drag_3d": PayloadDragDisturbance3D,
    "network": network_disturbance,
}
# The built-ins' parameters that name files: relative to the problem file (as a user module is), so a
# problem and the network it uses move together; checked before the factory sees them.  Per parameter:
# what it names, and the files that must exist for it (network_files: a .json and a .npz).
FILE_PARAMETERS: dict[Callable, dict[str, tuple[str, Callable]]] = {
    network_disturbance: {"file": ("a saved network (its .json and .npz)", network_files)},
}


# An importable module must be named with at least one dot ("mypackage.models"): a bare name such as
# "os" would hand the file's parameters to any function of the standard library.
_DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+")


def _non_finite(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return not math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return any(_non_finite(v) for v in value)
    return False


def _import(problem_path: Path, module: str, key: str):
    if module.endswith(".py"):
        file = (problem_path.parent / module).resolve()
        if not file.is_file():
            raise ProblemFileError(problem_path, f"{key}.module", "an existing .py file (relative to the problem file)",
                                   module, detail=f"no file at {file.name}")
        mod_name = f"casroa_user_{file.stem}_{abs(hash(str(file)))}"
        if mod_name in sys.modules:
            return sys.modules[mod_name]
        spec = importlib.util.spec_from_file_location(mod_name, file)
        mod = importlib.util.module_from_spec(spec)
        # In sys.modules before it runs, as the import system does: dataclasses (with postponed
        # annotations) look their module up there while the class is being made.
        sys.modules[mod_name] = mod
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:
            del sys.modules[mod_name]
            raise ProblemFileError(problem_path, f"{key}.module", "a Python file that imports cleanly", module,
                                   detail=f"{type(exc).__name__}: {exc}") from None
        return mod
    if not _DOTTED.fullmatch(module):
        raise ProblemFileError(problem_path, f"{key}.module", "a .py file (relative to the problem file) or a dotted "
                               "importable module name such as 'mypackage.models'", module)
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
    # Defined there, not imported into it: `from os import system` must not make `system` a factory
    # (nor may an alias: os.path is posixpath).
    expected = mod.__name__ if comp.module.endswith(".py") else comp.module
    if not callable(fn) or getattr(fn, "__module__", None) != expected:
        raise ProblemFileError(problem_path, f"{comp.key}.factory", f"a function defined in '{comp.module}'",
                               comp.factory)
    return fn


def build_component(problem_path: Path, comp: ComponentSpec, builtins: dict[str, Callable], builtin_key: str,
                    expected_type: type):
    """Call the component's factory with its parameters and check what it returns."""
    if comp.equations is not None:
        return build_equations(problem_path, comp)
    fn = resolve_factory(problem_path, comp, builtins, builtin_key)
    for name, value in comp.parameters.items():
        if _non_finite(value):
            raise ProblemFileError(problem_path, f"{comp.key}.parameters.{name}", "finite numbers", value)
    parameters = _with_files(problem_path, comp, FILE_PARAMETERS.get(fn, {}))
    try:
        sig = inspect.signature(fn)
        sig.bind(**parameters)
    except TypeError as exc:
        accepted = [p for p in inspect.signature(fn).parameters]
        raise ProblemFileError(problem_path, f"{comp.key}.parameters", f"parameters among {accepted}",
                               sorted(comp.parameters), detail=str(exc)) from None
    where = f"{comp.key}.{builtin_key}" if comp.name is not None else f"{comp.key}.factory"
    try:
        obj = fn(**parameters)
    except ModelDefinitionError as exc:
        # The factory ran but built an inconsistent model (shapes, stray symbols): the code is at fault.
        raise ProblemFileError(problem_path, where, f"a factory that builds a consistent {expected_type.__name__}",
                               comp.name or f"{comp.module}:{comp.factory}", detail=str(exc)) from None
    except (ValueError, TypeError) as exc:
        raise ProblemFileError(problem_path, f"{comp.key}.parameters", "valid parameters", dict(comp.parameters),
                               detail=str(exc)) from None
    except Exception as exc:  # user code: any failure is reported, never a traceback
        raise ProblemFileError(problem_path, where, f"a factory that runs with {dict(comp.parameters)}",
                               comp.name or f"{comp.module}:{comp.factory}",
                               detail=f"{type(exc).__name__}: {exc}") from None
    if not isinstance(obj, expected_type):
        raise ProblemFileError(problem_path, f"{comp.key}.factory", f"a function returning a {expected_type.__name__}",
                               f"{type(obj).__name__}")
    return obj


def _with_files(problem_path: Path, comp: ComponentSpec, files: dict[str, tuple[str, Callable]]) -> dict:
    """``comp``'s parameters with those in ``files`` made paths relative to the problem file (an
    absolute one is taken as it is), checked to name files that exist."""
    out = dict(comp.parameters)
    for name, (what, paths_of) in files.items():
        if name not in out:
            continue
        given = out[name]
        key = f"{comp.key}.parameters.{name}"
        if not isinstance(given, str) or not given:
            raise ProblemFileError(problem_path, key, f"a path relative to the problem file: {what}", given)
        paths = paths_of(Path(problem_path).parent / Path(given).expanduser())
        missing = [p.name for p in paths if not p.is_file()]
        if missing:
            raise ProblemFileError(problem_path, key, f"{what}, relative to the problem file", given,
                                   detail=f"no {', '.join(missing)} in {paths[0].parent}")
        out[name] = str(paths[0].with_suffix(""))
    return out


def _shown(text: str, limit: int = 120) -> str:
    """An equation as the message shows it: a very long one cut, so the error stays one line."""
    return text if len(text) <= limit else f"{text[:limit - 20]}... ({len(text)} characters)"


def build_equations(problem_path: Path, comp: ComponentSpec) -> ControlSystem:
    """The model of a ``[model]`` table written as equations; an error names the equation and column,
    or the list (``states``, ``inputs``, ``parameters``) holding a name that cannot be used."""
    try:
        return system_from_equations(name=comp.title or "equations", states=comp.states, inputs=comp.inputs,
                                     equations=comp.equations, parameters=comp.parameters, state_units=comp.units)
    except EquationError as exc:
        i = exc.index
        raise ProblemFileError(problem_path, f"{comp.key}.equations[{i}]",
                               f"an expression for d{comp.states[i]}/dt", _shown(comp.equations[i]),
                               detail=str(exc)) from None
    except InvalidSetting as exc:
        raise ProblemFileError(problem_path, f"{comp.key}.{exc.field}", exc.expected, exc.given,
                               detail=getattr(exc, "detail", "")) from None
    except ModelError as exc:
        raise ProblemFileError(problem_path, f"{comp.key}.equations", "equations consistent with states, inputs "
                               "and parameters", list(comp.equations), detail=str(exc)) from None
