"""The problem-file reference (``docs/problem-files.md``), generated from the settings dataclasses.

Every table read field by field documents itself: its keys are the settings class's fields (a
nested settings class's fields sit in the same table), their types and defaults come from the
dataclass, their descriptions from the numpydoc ``Parameters`` section of the class docstring (or of
the class that declares the field).  The few tables the loader reads by hand (``[model]``,
``[slice]``, ...) are described in :data:`HAND_READ`, next to the loader that reads them.
``python -m casroa.problems.reference`` prints the page; a test checks the committed one is it.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import types
import typing
from dataclasses import MISSING

from casroa.certificates.converged_set import ConvergedSetSettings
from casroa.control.recipes import BUILTIN_RECIPES
from casroa.estimators import ESTIMATORS
from casroa.learning.dataset import DatasetSettings
from casroa.nn.train import TrainingSettings
from casroa.problems.registry import BUILTIN_SYSTEMS, BUILTIN_TERMS
from casroa.problems.spec import ControllerSpec, PeerNumber, PlotTable, ProblemTable
from casroa.simulate.settings import SimulationSettings
from casroa.systems.equations import FUNCTIONS, MAX_EXPONENT, MAX_NESTING

__all__ = ["HAND_READ", "TABLES", "documented_keys", "field_docs", "problem_file_reference", "table_keys"]

# Fields a table never holds: the loader gives them (the problem's seed, sampling's seeds from n_seeds).
FIXED = frozenset({"seed", "seeds"})


def field_docs(cls) -> dict[str, str]:
    """Field name -> description, from the numpydoc ``Parameters`` sections of ``cls`` and its bases."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        doc = inspect.getdoc(klass) if klass.__doc__ else ""
        m = re.search(r"^Parameters\n-+\n(.*?)(?:\n\n[A-Z][a-z]+\n-+\n|\Z)", doc or "", re.S | re.M)
        if not m:
            continue
        for item in re.finditer(r"^(\w+(?:, \w+)*) : ([^\n]*)\n((?:    [^\n]*\n?|\n)*)", m.group(1), re.M):
            text = " ".join(line.strip() for line in item.group(3).splitlines() if line.strip())
            for name in item.group(1).split(", "):
                out[name] = text
    return out


def _type_name(hint) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return _type_name(inner[0]) + " (optional)"
    if origin is tuple:
        return "list"
    return getattr(hint, "__name__", str(hint))


def _default(f) -> str:
    if f.default is not MISSING:
        v = f.default
    elif f.default_factory is not MISSING:
        v = f.default_factory()
    else:
        return "required"
    if v is None or v == ():
        return "-"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(list(v)) if isinstance(v, tuple) else repr(v)


def table_keys(cls, fixed=()) -> list[tuple[str, str, str, str]]:
    """``(key, type, default, description)`` of every key of a table read into ``cls``: its fields,
    a nested settings class's fields in its place, without the ``fixed`` ones."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if f.name in fixed:
            continue
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            rows += table_keys(hint, fixed)
            continue
        rows.append((f.name, _type_name(hint), _default(f), docs.get(f.name, "")))
    return rows


# The tables the loader reads key by key, not into one settings class: (table, key, type, description).
HAND_READ: dict[str, list[tuple[str, str, str]]] = {
    "model": [
        ("system", "str", f"A built-in model: {', '.join(f'`{n}`' for n in BUILTIN_SYSTEMS)} (exactly one of `system`, "
                          "`module` + `factory`, `equations`)."),
        ("module", "str", "A `.py` file relative to the problem file, or an importable dotted name, that defines "
                          "`factory` (the module is run: read it as you would a script)."),
        ("factory", "str", "The function of `module` that builds the model, called with `[model.parameters]`."),
        ("parameters", "table", "Keyword arguments of the built-in or the factory (`trig`, `m`, ...); for equations, "
                                "the numeric parameters the equations name."),
        ("states", "list", "With `equations`: the state names, one per equation: identifiers (`θ` too) in Unicode "
                           "form NFKC (Python reads `ｘ1` as `x1`), no keyword or function name, distinct from the "
                           "inputs and parameters."),
        ("inputs", "list", "With `equations`: the input names (the same rules)."),
        ("equations", "list", "`xdot_i = equations[i]`, in the states, inputs, parameters and `pi`: numbers, "
                              "`+ - * / **`, unary `-` `+` and the functions "
                              f"{', '.join(f'`{n}`' for n in sorted(FUNCTIONS))} (`sign` is refused: the converged-set "
                              "proofs need a Lipschitz right-hand side; across the cut of `atan2(y, x)`, y = 0 and "
                              "x <= 0, nothing is proven). At most "
                              f"{MAX_NESTING} levels of nesting (a long sum is flat); a constant exponent of a state "
                              f"within [-{MAX_EXPONENT}, {MAX_EXPONENT}]; constants finite as floats."),
        ("units", "list", "With `equations`: one unit per state (axes and areas are labelled with them)."),
    ],
    "disturbance": [
        ("term", "str", f"A built-in additive term: {', '.join(f'`{n}`' for n in BUILTIN_TERMS)}."),
        ("module", "str", "As for `[model]`: a module defining `factory`."),
        ("factory", "str", "The function of `module` that builds the term."),
        ("parameters", "table", "Keyword arguments of the term (`dm`, `Dr`, `Df`, ...). `term = \"network\"` takes "
                                "`file`: a network casroa saved (the stem of a `.json` / `.npz` pair, such as a run "
                                "writes into `results/<name>/network.*`), relative to the problem file; the plant is "
                                "the model plus its prediction on the velocity rows (a model with a learned part, "
                                "`problems/planar_quadrotor_learned_model.toml`)."),
    ],
    "slice": [
        ("states", "list", "The two states of the plane the slice estimators measure, through x* (required)."),
        ("also", "array of tables", "`[[slice.also]]`: more slices, each with `states` and optional `rays`, `sampling`, "
                                    "`grid` tables overriding the estimators' keys there; the simulation estimators run "
                                    "on each into `slices/<a>-<b>/`, the certificates are cut by each."),
    ],
    "estimators": [
        ("run", "list", "The estimators to run, from the table below (default: every one but `robust` and "
                        "`lyapunov`, and `volume` only where a domain is given)."),
    ],
    "compare": [
        ("controllers", "list", "Controller designs compared on the same plant: `main` (the `[controller]` table's "
                                f"own), the built-in recipes ({', '.join(f'`{n}`' for n in BUILTIN_RECIPES)}) or "
                                "custom ones."),
        ("custom", "array of tables", "`[[compare.custom]]`: `name`, and `module` + `factory` of a recipe (a function "
                                      "of the design models returning a controller), with `[parameters]`."),
    ],
    "certificate": [
        ("P", "list of rows", "The symmetric positive definite `P` of `V = (x - x*)^T P (x - x*)` of the certificates "
                              "(default: the LQR's `S` where it is a Lyapunov matrix at x*, else a Lyapunov equation's)."),
    ],
    "benchmark": [
        ("system", "str", "The system's name in the benchmark table (default: the problem's name)."),
        ("peers", "array of tables", "`[[benchmark.peers]]`: another tool's published number, with the keys below."),
    ],
}

# Every table, in the order of a problem file: (table, what it holds, its settings class or None).
TABLES: list[tuple[str, str, object]] = [
    ("problem", "The problem's name, description and seed.", ProblemTable),
    ("model", "The model: a built-in, a factory in a module, or equations.", None),
    ("disturbance", "Optional: an additive term; the plant is the model plus it.", None),
    ("controller", "The controller (LQR on a design model, or none).", ControllerSpec),
    ("simulation", "How every trajectory is integrated and classified.", SimulationSettings),
    ("target", "How the converged set's level is proven (its interval proof's keys sit here too).",
     ConvergedSetSettings),
    ("slice", "The plane through x* the slice estimators measure.", None),
    ("estimators", "Which estimators run; one table per estimator below.", None),
    *[(f"estimators.{name}", inspect.getdoc(inspect.getmodule(e.run)).split("\n\n")[0].replace("\n", " "),
       e.settings) for name, e in ESTIMATORS.items()],
    ("learning.data", "Training data of the learned disturbance (a `[learning]` table turns learning on).",
     DatasetSettings),
    ("learning.training", "The network and its training.", TrainingSettings),
    ("compare", "Several controller designs on the same plant.", None),
    ("certificate", "The quadratic V of the certificates.", None),
    ("benchmark", "What `casroa bench` shows beside our numbers.", None),
    ("benchmark.peers", "One published number of another tool (`[[benchmark.peers]]`).", PeerNumber),
    ("plot", "The figure.", PlotTable),
]

# Keys a table holds besides its settings class's fields (read by an estimator's own reader).
EXTRA_KEYS: dict[str, list[tuple[str, str, str, str]]] = {
    "estimators.sampling": [("n_seeds", "int", "5", "Seeds drawn: the problem's seed, seed + 1, ...; the table "
                                                    "shows the mean and spread over them (at most 1000).")],
}


def _rows(table: str, cls) -> list[tuple[str, str, str, str]]:
    if cls is None:
        return [(k, t, "", d) for k, t, d in HAND_READ[table]]
    fixed = FIXED if table.startswith(("estimators.", "learning.")) else ()
    return table_keys(cls, fixed) + EXTRA_KEYS.get(table, [])


def documented_keys() -> dict[str, set[str]]:
    """Table -> the keys the reference documents."""
    return {table: {row[0] for row in _rows(table, cls)} for table, _, cls in TABLES}


def problem_file_reference() -> str:
    """The Markdown page: every table and key, its type, default and meaning."""
    lines = ["# Problem files: every table and key", "",
             "Generated from the settings dataclasses by `python -m casroa.problems.reference` (a test checks that "
             "this page is what the code says). A problem file is TOML, read once and validated: an unknown key, a "
             "wrong type or a value out of range is an error that names the file and the key (exit status 2 from "
             "the CLI). `problems/planar_quadrotor_payload.toml` comments each setting; "
             "`problems/benchmarks/power_system.toml` writes a model as equations.", ""]
    for table, what, cls in TABLES:
        lines += [f"## `[{table}]`", "", what, "", "| key | type | default | meaning |", "|---|---|---|---|"]
        for key, typ, default, doc in _rows(table, cls):
            lines.append(f"| `{key}` | {typ} | {default.replace('|', chr(92) + '|') or '-'} | "
                         f"{doc.replace('|', chr(92) + '|')} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    print(problem_file_reference(), end="")
