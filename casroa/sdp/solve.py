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

    if solver == "CLARABEL":
        # One thread: Clarabel's faer solver otherwise starts a rayon pool, whose threads a forked
        # worker does not have (its next large solve then waits for them forever: measured, an
        # 80 x 80 SDP after a fork), and whose split of the work made the last digits depend on
        # the machine's core count.
        options.setdefault("max_threads", 1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=solver, **options)
    except cp.error.SolverError as exc:
        return f"solver error: {exc}"
    return problem.status
