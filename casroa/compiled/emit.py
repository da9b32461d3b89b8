"""CasADi SX function -> straight-line C (or numpy) statements, by replaying its algorithm.

CasADi's own code generator writes one function per call that works on one
point through pointer arguments and a work vector, which gcc cannot vectorise
across trajectories.  Emitting the instructions as statements on local scalars
lets the caller paste them into the body of a loop over trajectories, where
gcc vectorises them like hand-written structure-of-arrays code.

Integer constant powers become multiplications (``pow`` is a library call that
only fast-math would simplify).  Operations outside the table raise
:class:`UnsupportedExpression` naming them, and callers fall back to CasADi.
"""

from __future__ import annotations

import casadi as ca

from casroa.errors import CasroaError

__all__ = ["C_HELPERS", "UnsupportedExpression", "emit_statements", "math_functions"]

# fmin/fmax as selects (C99 semantics: a NaN argument loses).  gcc calls libm's fmin/fmax
# one lane at a time unless -ffinite-math-only, and that call also kept the other libm
# calls of a vectorised loop (pow) from being vectorised: dopri5 ran 15x slower per step.
C_HELPERS = """\
static inline double casroa_fmin(double a, double b) { return (a < b || b != b) ? a : b; }
static inline double casroa_fmax(double a, double b) { return (a > b || b != b) ? a : b; }
"""

_OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}


class UnsupportedExpression(CasroaError):
    """The expression uses an operation the C emitter does not translate."""


# op -> (C template, numpy template); {0}, {1} are the operands.
_BINARY = {
    ca.OP_ADD: ("{0} + {1}", "{0} + {1}"),
    ca.OP_SUB: ("{0} - {1}", "{0} - {1}"),
    ca.OP_MUL: ("{0} * {1}", "{0} * {1}"),
    ca.OP_DIV: ("{0} / {1}", "{0} / {1}"),
    ca.OP_POW: ("pow({0}, {1})", "np.power({0}, {1})"),
    ca.OP_ATAN2: ("atan2({0}, {1})", "np.arctan2({0}, {1})"),
    ca.OP_FMIN: ("casroa_fmin({0}, {1})", "np.fmin({0}, {1})"),
    ca.OP_FMAX: ("casroa_fmax({0}, {1})", "np.fmax({0}, {1})"),
    ca.OP_FMOD: ("fmod({0}, {1})", "np.fmod({0}, {1})"),
    ca.OP_HYPOT: ("hypot({0}, {1})", "np.hypot({0}, {1})"),
    ca.OP_COPYSIGN: ("copysign({0}, {1})", "np.copysign({0}, {1})"),
    ca.OP_LT: ("(double)({0} < {1})", "1.0 * ({0} < {1})"),
    ca.OP_LE: ("(double)({0} <= {1})", "1.0 * ({0} <= {1})"),
    ca.OP_EQ: ("(double)({0} == {1})", "1.0 * ({0} == {1})"),
    ca.OP_NE: ("(double)({0} != {1})", "1.0 * ({0} != {1})"),
    ca.OP_AND: ("(double)({0} != 0 && {1} != 0)", "1.0 * (({0} != 0) & ({1} != 0))"),
    ca.OP_OR: ("(double)({0} != 0 || {1} != 0)", "1.0 * (({0} != 0) | ({1} != 0))"),
    # CasADi: if_else_zero(c, x) is 0 when c == 0 (even for x = NaN), else x.
    ca.OP_IF_ELSE_ZERO: ("({0} != 0 ? {1} : 0.0)", "np.where({0} != 0, {1}, 0.0)"),
}
_UNARY = {
    ca.OP_ASSIGN: ("{0}", "{0}"),
    ca.OP_NEG: ("-{0}", "-{0}"),
    ca.OP_TWICE: ("2.0 * {0}", "2.0 * {0}"),
    ca.OP_SQ: ("{0} * {0}", "{0} * {0}"),
    ca.OP_INV: ("1.0 / {0}", "1.0 / {0}"),
    ca.OP_SQRT: ("sqrt({0})", "np.sqrt({0})"),
    ca.OP_FABS: ("fabs({0})", "np.abs({0})"),
    ca.OP_NOT: ("(double)({0} == 0)", "1.0 * ({0} == 0)"),
    ca.OP_SIGN: ("(double)(({0} > 0) - ({0} < 0))", "np.sign({0})"),
    ca.OP_FLOOR: ("floor({0})", "np.floor({0})"),
    ca.OP_CEIL: ("ceil({0})", "np.ceil({0})"),
    ca.OP_EXP: ("exp({0})", "np.exp({0})"),
    ca.OP_LOG: ("log({0})", "np.log({0})"),
    ca.OP_EXPM1: ("expm1({0})", "np.expm1({0})"),
    ca.OP_LOG1P: ("log1p({0})", "np.log1p({0})"),
    ca.OP_SIN: ("sin({0})", "np.sin({0})"),
    ca.OP_COS: ("cos({0})", "np.cos({0})"),
    ca.OP_TAN: ("tan({0})", "np.tan({0})"),
    ca.OP_ASIN: ("asin({0})", "np.arcsin({0})"),
    ca.OP_ACOS: ("acos({0})", "np.arccos({0})"),
    ca.OP_ATAN: ("atan({0})", "np.arctan({0})"),
    ca.OP_SINH: ("sinh({0})", "np.sinh({0})"),
    ca.OP_COSH: ("cosh({0})", "np.cosh({0})"),
    ca.OP_TANH: ("tanh({0})", "np.tanh({0})"),
    ca.OP_ASINH: ("asinh({0})", "np.arcsinh({0})"),
    ca.OP_ACOSH: ("acosh({0})", "np.arccosh({0})"),
    ca.OP_ATANH: ("atanh({0})", "np.arctanh({0})"),
    ca.OP_ERF: ("erf({0})", "scipy.special.erf({0})"),
}
_LIBM = {"pow", "atan2", "fmin", "fmax", "fmod", "hypot", "copysign", "sqrt", "fabs", "floor", "ceil", "exp",
         "log", "expm1", "log1p", "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "asinh",
         "acosh", "atanh", "erf"}


def _power(base: str, n: int) -> str:
    """``base**n`` for a small non-negative integer ``n`` by repeated squaring, as one C/numpy expression."""
    if n == 0:
        return "1.0"
    if n == 1:
        return base
    half = _power(base, n // 2)
    sq = f"({half} * {half})" if n // 2 > 1 else f"({base} * {base})"
    return f"({sq} * {base})" if n % 2 else sq


def emit_statements(f: ca.Function, inputs: list[list[str]], outputs: list[list[str]], *,
                    language: str = "c", prefix: str = "w") -> tuple[list[str], list[str]]:
    """Statements computing ``f`` and the names of the work variables they use.

    ``inputs[i][j]`` is the expression holding nonzero ``j`` of input ``i``;
    ``outputs[i][j]`` the variable that receives nonzero ``j`` of output ``i``
    (assigned where CasADi computes it, so it must not alias an input's storage).
    """
    if not f.is_a("SXFunction"):
        raise UnsupportedExpression(f"'{f.name()}' is not an SX function")
    c = language == "c"
    lines: list[str] = []
    consts: dict[int, float] = {}  # work index -> value, for constant exponents
    work: set[int] = set()
    results: list[tuple[str, str]] = []
    end = ";" if c else ""

    def w(k: int) -> str:
        return f"{prefix}{k}"

    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i = f.instruction_input(k)
        o = f.instruction_output(k)
        if op == ca.OP_INPUT:
            work.add(o[0])
            consts.pop(o[0], None)
            lines.append(f"{w(o[0])} = {inputs[i[0]][i[1]]}{end}")
            continue
        if op == ca.OP_OUTPUT:  # now: CasADi reuses the work variable afterwards
            results.append((outputs[o[0]][o[1]], w(i[0])))
            lines.append(f"{outputs[o[0]][o[1]]} = {w(i[0])}{end}")
            continue
        if op == ca.OP_CONST:
            v = float(f.instruction_constant(k))
            work.add(o[0])
            consts[o[0]] = v
            lines.append(f"{w(o[0])} = {v!r}{end}".replace("inf", "INFINITY" if c else "np.inf")
                         .replace("nan", "NAN" if c else "np.nan"))
            continue
        if op == ca.OP_CONSTPOW or (op == ca.OP_POW and i[1] in consts):
            e = consts.get(i[1])
            if e is not None and e == int(e) and 0 <= e <= 16:
                expr = _power(w(i[0]), int(e))
            elif e == 0.5:
                expr = f"sqrt({w(i[0])})" if c else f"np.sqrt({w(i[0])})"
            else:
                expr = (f"pow({w(i[0])}, {w(i[1])})" if c else f"np.power({w(i[0])}, {w(i[1])})")
        elif op in _BINARY:
            expr = _BINARY[op][0 if c else 1].format(w(i[0]), w(i[1]))
        elif op in _UNARY:
            expr = _UNARY[op][0 if c else 1].format(w(i[0]))
        else:
            raise UnsupportedExpression(f"'{f.name()}' uses the operation '{_OP_NAMES.get(op, op)}', which the C "
                                        "emitter does not translate")
        work.add(o[0])
        consts.pop(o[0], None)
        lines.append(f"{w(o[0])} = {expr}{end}")
    assigned = {dst for dst, _ in results}
    # Structurally zero outputs are not in the algorithm: set them explicitly.
    lines += [f"{dst} = 0.0{end}" for out in outputs for dst in out if dst not in assigned]
    return lines, [w(k) for k in sorted(work)]


def math_functions(f: ca.Function) -> set[str]:
    """The libm functions the emitted C of ``f`` calls."""
    found = set()
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        table = _BINARY.get(op) or _UNARY.get(op)
        if table:
            name = table[0].split("(")[0]
            if name in _LIBM:
                found.add(name)
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            found.add("pow")
    return found
