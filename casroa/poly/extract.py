"""CasADi SX expression -> exact polynomial coefficients, by interpreting its algorithm.

Every instruction of the expression's SX Function is replayed on
:class:`Polynomial` values.  Only polynomial operations are accepted (+, -, *,
squaring, integer powers, division by a constant); anything else (sin, |v|,
if_else, ...) raises :class:`~casroa.errors.NonPolynomialError` naming it.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from casroa.errors import CasroaError, NonPolynomialError
from casroa.poly.polynomial import Polynomial

__all__ = ["check_polynomials", "loop_polynomials", "taylor_polynomials", "to_polynomials"]

_OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}


def _const_int(p: Polynomial, what: str) -> int:
    if not p.is_constant():
        raise NonPolynomialError(f"{what} with a non-constant exponent is not polynomial")
    v = p.constant_value()
    if v < 0 or v != int(v):
        raise NonPolynomialError(f"{what} with exponent {v} is not polynomial (needs a non-negative integer)")
    return int(v)


def to_polynomials(expr: ca.SX, variables: ca.SX, *, exact: bool = False) -> list[Polynomial]:
    """One :class:`Polynomial` per entry of ``expr`` (column), in the symbols of ``variables``.

    ``exact``: coefficients are :class:`~casroa.exact.Rational`: the graph's constants exactly as the
    floats they are, and every operation on them exact (the polynomial the graph *is*, not a
    rounded one)."""
    from casroa.exact import rational

    def constant(v) -> Polynomial:
        if not exact:
            return Polynomial.constant(n, v)
        return Polynomial(n, {(0,) * n: rational(float(v))} if v != 0 else {})

    expr = ca.SX(expr)
    n = variables.numel()
    f = ca.Function("poly_extract", [variables], [ca.densify(expr)])
    work: dict[int, Polynomial] = {}
    out: list[Polynomial | None] = [None] * expr.numel()
    zero = Polynomial(n, {})
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i = f.instruction_input(k)
        o = f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[o[0]] = Polynomial.variable(n, i[1])
        elif op == ca.OP_OUTPUT:
            out[o[1]] = work[i[0]]
        elif op == ca.OP_CONST:
            work[o[0]] = constant(f.instruction_constant(k))
        elif op == ca.OP_ADD:
            work[o[0]] = work[i[0]] + work[i[1]]
        elif op == ca.OP_SUB:
            work[o[0]] = work[i[0]] - work[i[1]]
        elif op == ca.OP_MUL:
            work[o[0]] = work[i[0]] * work[i[1]]
        elif op == ca.OP_NEG:
            work[o[0]] = -work[i[0]]
        elif op == ca.OP_TWICE:
            work[o[0]] = work[i[0]].scale(2)
        elif op == ca.OP_SQ:
            work[o[0]] = work[i[0]] * work[i[0]]
        elif op == ca.OP_ASSIGN:
            work[o[0]] = work[i[0]]
        elif op == ca.OP_DIV:
            den = work[i[1]]
            if not den.is_constant() or den.constant_value() == 0:
                raise NonPolynomialError("division by a non-constant expression is not polynomial")
            c = den.terms[(0,) * n]
            work[o[0]] = work[i[0]].scale(rational(1) / c if exact else 1.0 / c)
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            work[o[0]] = work[i[0]] ** _const_int(work[i[1]], "power")
        else:
            raise NonPolynomialError(f"operation '{_OP_NAMES.get(op, op)}' is not polynomial, so the closed loop is "
                                     "not a polynomial in the states; [estimators.sos] taylor_degree = k certifies its "
                                     "Taylor truncation instead (an approximation), and the 'interval' estimator "
                                     "proves a level for the model itself")
    return [zero if p is None else p for p in out]


def check_polynomials(polys: list[Polynomial], expr: ca.SX, variables: ca.SX, *, n_points: int = 200,
                      scale: float = 1.0, seed: int = 0) -> float:
    """Largest relative difference between the polynomials and CasADi's evaluation at random points."""
    f = ca.Function("poly_check", [variables], [ca.densify(ca.SX(expr))])
    X = np.random.default_rng(seed).normal(scale=scale, size=(n_points, variables.numel()))
    ref = np.asarray(f.map(n_points)(X.T)).T.reshape(n_points, -1)
    mine = np.column_stack([p(X) for p in polys])
    return float(np.max(np.abs(mine - ref) / np.maximum(1.0, np.abs(ref))))


def taylor_polynomials(expr: ca.SX, variables: ca.SX, point, degree: int) -> list[Polynomial]:
    """Taylor truncation of ``expr`` at ``point`` to total degree ``degree``, in the shifted
    variables ``variables - point``.  An explicit approximation: the result is *not* the model."""
    from itertools import combinations_with_replacement
    from math import factorial

    n = variables.numel()
    point = np.asarray(point, dtype=float).ravel()
    expr = ca.SX(expr)
    polys = []
    for r in range(expr.numel()):
        terms: dict = {}
        derivs = {(): expr[r]}
        for d in range(degree + 1):
            for combo in combinations_with_replacement(range(n), d):
                if combo not in derivs:
                    derivs[combo] = ca.gradient(derivs[combo[:-1]], variables)[combo[-1]]
                e = [0] * n
                for c in combo:
                    e[c] += 1
                val = float(ca.Function("taylor_coef", [variables], [derivs[combo]])(point))
                if val != 0:
                    terms[tuple(e)] = val / np.prod([factorial(k) for k in e])
        polys.append(Polynomial(n, terms))
    return polys


def loop_polynomials(closed_loop, x_star: np.ndarray, taylor_degree: int | None, scale=None, *,
                     exact: bool = False):
    """A closed loop (``rhs`` of its states ``x``) in ``w = D^-1 (x - x*)`` (``D = diag(scale)``, identity if None) as
    polynomials, its extraction error, what was approximated, and ``|f(x*)|``.  ``exact``:
    :class:`Rational` coefficients (see :func:`to_polynomials`)."""
    nx = closed_loop.nx
    D = np.ones(nx) if scale is None else np.asarray(scale, dtype=float)
    w = ca.SX.sym("w", nx)
    rhs = ca.substitute(closed_loop.rhs, closed_loop.x, ca.DM(x_star) + ca.DM(D) * w) / ca.DM(D)
    try:
        polys = to_polynomials(rhs, w, exact=exact)
        approx = "none: the closed loop is polynomial"
    except CasroaError:
        if taylor_degree is None:
            raise
        polys = taylor_polynomials(rhs, w, np.zeros(nx), taylor_degree)
        approx = f"Taylor truncation of degree {taylor_degree} at x* (an approximation of the model)"
    err = check_polynomials(polys, rhs, w, scale=1.0) if approx.startswith("none") and not exact else float("nan")
    # f(x*) is zero up to the root-finder's rounding; the certificate is about the equilibrium itself.
    residual = max((abs(float(p.terms.get((0,) * nx, 0))) for p in polys), default=0.0)
    if not exact:  # the exact check drops (and reports) the constant itself, exactly
        polys = [Polynomial(p.nvars, {e: c for e, c in p.terms.items() if sum(e) > 0}) for p in polys]
    return polys, err, approx, residual
