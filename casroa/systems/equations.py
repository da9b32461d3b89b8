"""A model written as equations: ``xdot_i = <expression>`` strings parsed into CasADi SX.

The parser walks Python's ``ast`` of each expression and accepts only numbers, names (the
states, inputs, parameters and ``pi``), ``+ - * / **``, unary minus and plus, and calls to
the functions of :data:`FUNCTIONS`.  Nothing is ``eval``-ed: a file of equations is data.

Limits, each refused with the column: nesting at most :data:`MAX_NESTING` deep (calls, powers,
unary signs, bracketed sub-expressions; a long sum or product is flat), a constant exponent of a
non-constant base within ``[-MAX_EXPONENT, MAX_EXPONENT]``, constants finite as floats.
``sign`` is refused (see :data:`REFUSED_FUNCTIONS`): a model with it could never be run.
"""

from __future__ import annotations

import ast
import math
import re
from typing import Callable, Mapping, Sequence

import casadi as ca

from casroa.errors import InvalidSetting, ModelError
from casroa.systems.base import ControlSystem
from casroa.systems.equation_names import EquationNameError, check_names

__all__ = ["EquationError", "EquationNameError", "FUNCTIONS", "MAX_EXPONENT", "MAX_NESTING", "REFUSED_FUNCTIONS",
           "parse_expression", "system_from_equations"]

# name -> (number of arguments, the CasADi operation)
FUNCTIONS: dict[str, tuple[int, Callable]] = {
    "sin": (1, ca.sin), "cos": (1, ca.cos), "tan": (1, ca.tan), "exp": (1, ca.exp), "log": (1, ca.log),
    "sqrt": (1, ca.sqrt), "tanh": (1, ca.tanh), "abs": (1, ca.fabs),
    "atan2": (2, ca.atan2), "fmin": (2, ca.fmin), "fmax": (2, ca.fmax),
}
# Functions a model may not use, and why: every run proves a converged set, and both proofs need
# a Lipschitz right-hand side (interval) or a polynomial one (sos), so a sign could never run.
REFUSED_FUNCTIONS = {
    "sign": "sign is discontinuous, and the converged-set proofs need a Lipschitz right-hand side; "
            "write sign(x)*abs(x)**p (p >= 1) as x*abs(x)**(p-1), or use a smooth tanh(k*x)",
}
CONSTANTS = {"pi": math.pi}
MAX_NESTING = 100  # far above any model; keeps the recursive walk well inside Python's stack
MAX_EXPONENT = 64  # x**64 overflows only for |x| > 2**16, beyond any state a simulation keeps

_BINARY = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
           ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a ** b}
# Left-associative operators of one precedence: a chain of them (a + b - c + ...) is walked
# iteratively and counts as one level of nesting, so a sum of 1000 terms is no deeper than a + b.
_CHAINS = {ast.Add: 0, ast.Sub: 0, ast.Mult: 1, ast.Div: 1}
_UNARY = {ast.USub: lambda a: -a, ast.UAdd: lambda a: a}
_HINTS = {ast.BitXor: "use ** for powers", ast.FloorDiv: "use / (// is not a smooth operation)",
          ast.Mod: "% is not allowed"}


class EquationError(ModelError):
    """An equation that is not in the accepted grammar; ``column`` is 1-based, in characters."""

    def __init__(self, message: str, column: int):
        self.column = column
        self.index: int | None = None  # which equation of a system, once known
        super().__init__(f"column {column}: {message}")


class _Source:
    """The text parsed and the character index of an ``ast`` position: ``col_offset`` counts
    UTF-8 bytes, so it differs from the character index once a name such as ``θ`` precedes it."""

    def __init__(self, text: str, offset: int):
        self.text = text
        self.offset = offset  # characters stripped from the front of the original text
        # Where each line starts, with the tokenizer's line ends (a bracket may span lines).
        self._starts = [0] + [m.end() for m in re.finditer(r"\r\n|\r|\n", text)]

    def index(self, lineno: int | None, byte_col: int | None) -> int:
        """0-based character index in ``text`` of ``(lineno, col_offset)``."""
        row = min(max((lineno or 1) - 1, 0), len(self._starts) - 1)
        end = self._starts[row + 1] if row + 1 < len(self._starts) else len(self.text)
        head = self.text[self._starts[row]:end].encode("utf-8")[:byte_col or 0]
        return self._starts[row] + len(head.decode("utf-8", errors="ignore"))

    def column(self, node: ast.AST) -> int:
        """1-based column of ``node`` in the original text."""
        return self.offset + self.index(getattr(node, "lineno", 1), getattr(node, "col_offset", 0)) + 1

    def operator_column(self, node: ast.BinOp) -> int:
        """1-based column of a binary operator: the first character after the left operand that
        is neither a space nor a closing parenthesis."""
        i = self.index(node.left.end_lineno, node.left.end_col_offset)
        end = min(self.index(node.right.lineno, node.right.col_offset), len(self.text))
        while i < end and self.text[i] in " )\r\n":
            i += 1
        return self.offset + i + 1


def _chain(node: ast.AST) -> int | None:
    return _CHAINS.get(type(node.op)) if isinstance(node, ast.BinOp) else None


def _check_nesting(tree: ast.AST, source: _Source) -> None:
    """Refuse an expression nested deeper than :data:`MAX_NESTING` (walked without recursion)."""
    stack = [(tree, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_NESTING:
            raise EquationError(f"the expression is nested more than {MAX_NESTING} levels deep (each function call, "
                                "power, unary sign and bracketed sub-expression adds one; a long sum or product "
                                "does not)", source.column(node))
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.expr):
                flat = child is getattr(node, "left", None) and _chain(node) is not None \
                    and _chain(child) == _chain(node)  # the next link of a chain a + b - c ...
                stack.append((child, depth if flat else depth + 1))


def parse_expression(text: str, symbols: Mapping[str, ca.SX]) -> ca.SX:
    """``text`` as an SX expression in ``symbols`` (name -> SX scalar or number)."""
    if not isinstance(text, str) or not text.strip():
        raise EquationError("an expression is required, got an empty string", 1)
    offset = len(text) - len(text.lstrip())
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise EquationError(f"not an expression ({exc.msg})", offset + (exc.offset or 1)) from None
    except (RecursionError, MemoryError):  # Python's own parser gives up on very deep nesting
        raise EquationError(f"the expression is too long or too deeply nested for Python's parser (at most "
                            f"{MAX_NESTING} levels of nesting are allowed)", offset + 1) from None
    source = _Source(text.strip(), offset)
    _check_nesting(tree.body, source)
    return ca.SX(_Walk(symbols, source).node(tree.body))


def _float(v) -> float:
    """``float(v)``, infinite for an integer too large for a float (rather than OverflowError)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


def _finite(v, col: int) -> float:
    if isinstance(v, int) and not isinstance(v, bool):
        try:
            v = float(v)
        except OverflowError:
            raise EquationError(f"the integer constant of {len(str(abs(v)))} digits is too large for a "
                                "floating-point number (at most about 1.8e308)", col) from None
    if isinstance(v, complex) or not math.isfinite(float(v)):
        raise EquationError(f"the constant {v!r} is not a finite real number", col)
    return float(v)


def _constant(v) -> float | None:
    """``v`` as a float when it is a constant (a folded float or a constant SX), else None."""
    if isinstance(v, float):
        return v
    return float(v) if isinstance(v, ca.SX) and v.is_constant() else None


class _Walk:
    """The SX value of each node; constants are folded to floats as they are met."""

    def __init__(self, symbols, source: _Source):
        self.symbols, self.source = symbols, source

    def node(self, node: ast.AST):
        col = self.source.column(node)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise EquationError(f"only numbers are allowed as constants, got {node.value!r}", col)
            return _finite(node.value, col)
        if isinstance(node, ast.Name):
            return self.name(node, col)
        if isinstance(node, ast.BinOp):
            return self.chain(node)
        if isinstance(node, ast.UnaryOp):
            op = _UNARY.get(type(node.op))
            if op is None:
                raise EquationError(f"operator {type(node.op).__name__} is not allowed; allowed: unary - and +", col)
            return op(self.node(node.operand))
        if isinstance(node, ast.Call):
            return self.call(node, col)
        raise EquationError(f"{type(node).__name__} is not allowed in an equation "
                            "(numbers, names, + - * / **, unary minus and the listed functions only)", col)

    def name(self, node: ast.Name, col: int):
        if node.id in self.symbols:
            return self.symbols[node.id]
        if node.id in CONSTANTS:
            return CONSTANTS[node.id]
        if node.id in FUNCTIONS:
            raise EquationError(f"'{node.id}' is a function: call it, e.g. {node.id}(x1)", col)
        raise EquationError(f"unknown name '{node.id}' (known: {sorted(self.symbols) + sorted(CONSTANTS)})", col)

    def chain(self, node: ast.BinOp):
        links = [node]  # a + b - c: the BinOps of the left spine, outermost first
        while _chain(links[-1]) is not None and _chain(links[-1].left) == _chain(links[-1]):
            links.append(links[-1].left)
        ops = [self.operator(link) for link in links]  # a refused operator first, as the reader meets it
        value = self.node(links[-1].left)
        for link, op in zip(reversed(links), reversed(ops)):
            value = self.binary(link, op, value, self.node(link.right))
        return value

    def operator(self, node: ast.BinOp):
        op = _BINARY.get(type(node.op))
        if op is None:
            hint = _HINTS.get(type(node.op), "")
            raise EquationError(f"operator {type(node.op).__name__} is not allowed"
                                + (f" ({hint})" if hint else "") + "; allowed: + - * / **",
                                self.source.operator_column(node))
        return op

    def binary(self, node: ast.BinOp, op, a, b):
        col = self.source.operator_column(node)
        if isinstance(node.op, ast.Div) and isinstance(b, float) and b == 0:
            raise EquationError("division by zero (a constant or parameter that is 0)", col)
        if isinstance(a, float) and isinstance(b, float):  # folded here, so it must be a real number
            try:
                return _finite(op(a, b), col)
            except (ArithmeticError, TypeError) as exc:
                raise EquationError(f"the constant part cannot be computed ({exc})", col) from None
        e = _constant(b)
        if isinstance(node.op, ast.Pow) and e is not None and not abs(e) <= MAX_EXPONENT:
            raise EquationError(f"the exponent {e:g} is too large: a constant power of a state or input must lie "
                                f"in [-{MAX_EXPONENT}, {MAX_EXPONENT}] (beyond, it overflows floating point)", col)
        return op(a, b)

    def call(self, node: ast.Call, col: int):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name in REFUSED_FUNCTIONS:
            raise EquationError(REFUSED_FUNCTIONS[name], col)
        if name not in FUNCTIONS:
            shown = name or ast.unparse(node.func)
            raise EquationError(f"unknown function '{shown}' (allowed: {', '.join(sorted(FUNCTIONS))})", col)
        n_args, fn = FUNCTIONS[name]
        if node.keywords or len(node.args) != n_args:
            raise EquationError(f"{name} takes {n_args} positional argument{'s' if n_args > 1 else ''}, "
                                f"got {len(node.args)}" + (" and keywords" if node.keywords else ""), col)
        out = fn(*[ca.SX(self.node(a)) for a in node.args])
        if out.is_constant() and not math.isfinite(float(out)):
            raise EquationError(f"{name} of these constants is not a finite real number ({float(out)})", col)
        return out


def system_from_equations(*, name: str, states: Sequence[str], inputs: Sequence[str], equations: Sequence[str],
                          parameters: Mapping[str, float] | None = None,
                          state_units: Sequence[str] = ()) -> ControlSystem:
    """``xdot_i = equations[i]`` in the named states, inputs and numeric parameters.

    Raises :class:`EquationError` (with ``index``, the equation's position) for an equation
    outside the grammar, :class:`~casroa.errors.InvalidSetting` (with ``field``: ``states``,
    ``inputs``, ``parameters`` or ``parameters.<name>``; an :class:`EquationNameError` for a name
    that cannot be used) and :class:`ModelError` for other inconsistencies.
    """
    parameters = dict(parameters or {})
    states, inputs = list(states), list(inputs)
    if len(equations) != len(states):
        raise ModelError(f"one equation per state: {len(states)} states {states}, {len(equations)} equations")
    check_names(states, inputs, list(parameters), set(FUNCTIONS) | set(CONSTANTS))
    for k, v in parameters.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(_float(v)):
            raise InvalidSetting(f"parameters.{k}", "a finite number", v)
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
