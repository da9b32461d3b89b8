"""Solving a cvxpy problem, with a status string in place of an exception."""

from __future__ import annotations

import warnings

__all__ = ["SOLVED", "solve"]

SOLVED = ("optimal", "optimal_inaccurate")  # cvxpy's statuses of a problem solved


def solve(problem, solver: str = "CLARABEL", **options) -> str:
    """``problem.solve(solver=solver, **options)``; returns cvxpy's status, or ``"solver error: ..."``
    when the solver fails.  cvxpy's "may be inaccurate" warning is not shown: every certificate casroa
    keeps is checked afterwards, exactly or with a stated floating-point rule, so the verdict never
    rests on the solver's own accuracy claim."""
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, **options)
    except cp.error.SolverError as exc:
        return f"solver error: {exc}"
    return problem.status
