"""A model written as equations: ``xdot_i = <expression>`` strings parsed into CasADi SX.

The parser walks Python's ``ast`` of each expression and accepts only numbers, names (the
states, inputs, parameters and ``pi``), ``+ - * / **``, unary minus and plus, and calls to
the functions of :data:`FUNCTIONS`.  Nothing is ``eval``-ed: a file of equations is data.
"""

from __future__ import annotations

import ast
import math
from typing import Callable, Mapping, Sequence

import casadi as ca

from casroa.errors import ModelError
from casroa.systems.base import ControlSystem

__all__ = ["EquationError", "FUNCTIONS", "parse_expression", "system_from_equations"]

# name -> (number of arguments, the CasADi operation)
FUNCTIONS: dict[str, tuple[int, Callable]] = {
    "sin": (1, ca.sin), "cos": (1, ca.cos), "tan": (1, ca.tan), "exp": (1, ca.exp), "log": (1, ca.log),
    "sqrt": (1, ca.sqrt), "tanh": (1, ca.tanh), "abs": (1, ca.fabs), "sign": (1, ca.sign),
    "atan2": (2, ca.atan2), "fmin": (2, ca.fmin), "fmax": (2, ca.fmax),
}
CONSTANTS = {"pi": math.pi}

_BINARY = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
           ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a ** b}
_UNARY = {ast.USub: lambda a: -a, ast.UAdd: lambda a: a}
_HINTS = {ast.BitXor: "use ** for powers", ast.FloorDiv: "use / (// is not a smooth operation)",
          ast.Mod: "% is not allowed"}


class EquationError(ModelError):
    """An equation that is not in the accepted grammar; ``column`` is 1-based."""

    def __init__(self, message: str, column: int):
        self.column = column
        self.index: int | None = None  # which equation of a system, once known
        super().__init__(f"column {column}: {message}")


def parse_expression(text: str, symbols: Mapping[str, ca.SX]) -> ca.SX:
    """``text`` as an SX expression in ``symbols`` (name -> SX scalar or number)."""
    if not isinstance(text, str) or not text.strip():
        raise EquationError("an expression is required, got an empty string", 1)
    offset = len(text) - len(text.lstrip())
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise EquationError(f"not an expression ({exc.msg})", offset + (exc.offset or 1)) from None
    return ca.SX(_node(tree.body, symbols, offset, text.strip()))


def _finite(v, col: int) -> float:
    if isinstance(v, complex) or not math.isfinite(float(v)):
        raise EquationError(f"the constant {v!r} is not a finite real number", col)
    return float(v)


def _operator_column(node: ast.BinOp, source: str) -> int:
    """0-based position of a binary operator: the first character after the left operand
    that is neither a space nor a closing parenthesis."""
    i = node.left.end_col_offset
    while i < node.right.col_offset and source[i] in " )":
        i += 1
    return i


def _node(node: ast.AST, symbols, offset: int, source: str):
    col = offset + getattr(node, "col_offset", 0) + 1
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise EquationError(f"only numbers are allowed as constants, got {node.value!r}", col)
        return _finite(node.value, col)
    if isinstance(node, ast.Name):
        if node.id in symbols:
            return symbols[node.id]
        if node.id in CONSTANTS:
            return CONSTANTS[node.id]
        if node.id in FUNCTIONS:
            raise EquationError(f"'{node.id}' is a function: call it, e.g. {node.id}(x1)", col)
        raise EquationError(f"unknown name '{node.id}' (known: {sorted(symbols) + sorted(CONSTANTS)})", col)
    if isinstance(node, ast.BinOp):
        op = _BINARY.get(type(node.op))
        if op is None:
            col = offset + _operator_column(node, source) + 1
            hint = _HINTS.get(type(node.op), "")
            raise EquationError(f"operator {type(node.op).__name__} is not allowed"
                                + (f" ({hint})" if hint else "") + "; allowed: + - * / **", col)
        a, b = _node(node.left, symbols, offset, source), _node(node.right, symbols, offset, source)
        col = offset + _operator_column(node, source) + 1
        if isinstance(node.op, ast.Div) and isinstance(b, float) and b == 0:
            raise EquationError("division by zero (a constant or parameter that is 0)", col)
        if isinstance(a, float) and isinstance(b, float):  # folded here, so it must be a real number
            try:
                return _finite(op(a, b), col)
            except (ArithmeticError, TypeError) as exc:
                raise EquationError(f"the constant part cannot be computed ({exc})", col) from None
        return op(a, b)
    if isinstance(node, ast.UnaryOp):
        op = _UNARY.get(type(node.op))
        if op is None:
            raise EquationError(f"operator {type(node.op).__name__} is not allowed; allowed: unary - and +", col)
        return op(_node(node.operand, symbols, offset, source))
    if isinstance(node, ast.Call):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name not in FUNCTIONS:
            shown = name or ast.unparse(node.func)
            raise EquationError(f"unknown function '{shown}' (allowed: {', '.join(sorted(FUNCTIONS))})", col)
        n_args, fn = FUNCTIONS[name]
        if node.keywords or len(node.args) != n_args:
            raise EquationError(f"{name} takes {n_args} positional argument{'s' if n_args > 1 else ''}, "
                                f"got {len(node.args)}" + (" and keywords" if node.keywords else ""), col)
        out = fn(*(ca.SX(_node(a, symbols, offset, source)) for a in node.args))
        if out.is_constant() and not math.isfinite(float(out)):
            raise EquationError(f"{name} of these constants is not a finite real number ({float(out)})", col)
        return out
    raise EquationError(f"{type(node).__name__} is not allowed in an equation "
                        "(numbers, names, + - * / **, unary minus and the listed functions only)", col)


def system_from_equations(*, name: str, states: Sequence[str], inputs: Sequence[str], equations: Sequence[str],
                          parameters: Mapping[str, float] | None = None,
                          state_units: Sequence[str] = ()) -> ControlSystem:
    """``xdot_i = equations[i]`` in the named states, inputs and numeric parameters.

    Raises :class:`EquationError` (with ``index``, the equation's position) for an equation
    outside the grammar and :class:`ModelError` for inconsistent names or counts.
    """
    parameters = dict(parameters or {})
    states, inputs = list(states), list(inputs)
    if len(equations) != len(states):
        raise ModelError(f"one equation per state: {len(states)} states {states}, {len(equations)} equations")
    names = states + inputs + list(parameters)
    for n in names:
        if not n.isidentifier() or n in FUNCTIONS or n in CONSTANTS:
            raise ModelError(f"'{n}' cannot name a state, input or parameter (an identifier other than "
                             f"{sorted(FUNCTIONS) + sorted(CONSTANTS)} is needed)")
    clash = sorted({n for n in names if names.count(n) > 1})
    if clash:
        raise ModelError(f"names used twice among states, inputs and parameters: {clash}")
    for k, v in parameters.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ModelError(f"parameter '{k}' must be a finite number, got {v!r}")
    x = ca.SX.sym("x", len(states))
    u = ca.SX.sym("u", len(inputs)) if inputs else ca.SX(0, 1)
    symbols = {n: x[i] for i, n in enumerate(states)}
    symbols.update({n: u[i] for i, n in enumerate(inputs)})
    symbols.update({k: float(v) for k, v in parameters.items()})
    rows = []
    for i, text in enumerate(equations):
        try:
            rows.append(parse_expression(text, symbols))
        except EquationError as exc:
            exc.index = i
            raise
    return ControlSystem(name=name, state_names=tuple(states), input_names=tuple(inputs), x=x, u=u,
                         rhs=ca.vertcat(*rows), parameters=parameters, state_units=tuple(state_units))
