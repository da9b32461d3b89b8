"""Solving the SOS program with cvxpy (Clarabel first, SCS as fallback)."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from casroa.certificates.quadratic_sos.program import SosProgram
from casroa.errors import SolverError
from casroa.sdp.solve import SOLVED, solve

__all__ = ["SosSolution", "solve_program"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True, eq=False)
class SosSolution:
    """``rho_opt`` is the SDP optimum; ``rho`` the level kept for the certificate (backed
    off by ``backoff`` so the Gram matrices have a positive margin), with ``lam`` and
    ``grams`` solving the program at that level."""

    rho_opt: float
    rho: float
    lam: np.ndarray
    grams: list[np.ndarray]
    solver: str
    status: str
    solve_time: float
    margin: float


def _programme(prog: SosProgram, rho_fixed: float | None, max_level: float = math.inf):
    import cvxpy as cp

    grams = [cp.Variable((len(b), len(b)), symmetric=True) for b in prog.blocks]
    lam = cp.Variable(len(prog.lambda_basis))
    t = cp.Variable()
    rho = cp.Variable() if rho_fixed is None else rho_fixed
    lhs = sum(A @ cp.vec(G, order="F") for A, G in zip(prog.gram_maps, grams))
    rhs = prog.coef0 + prog.coef_rho * rho + (prog.coef_lam @ lam if prog.lambda_basis else 0)
    cons = [lhs == rhs]
    if rho_fixed is None:
        cons += [G >> 0 for G in grams] + ([rho <= max_level] if math.isfinite(max_level) else [])
        objective = cp.Maximize(rho)
    else:
        cons += [G - t * np.eye(G.shape[0]) >> 0 for G in grams] + [t <= 1.0]
        objective = cp.Maximize(t)
    return cp.Problem(objective, cons), rho, lam, grams, t


def solve_program(prog: SosProgram, *, solver: str = "CLARABEL", backoff: float = 5e-4,
                  verbose: bool = False, max_level: float = math.inf) -> SosSolution:
    """Maximise rho (at most ``max_level`` where it is otherwise unbounded); then, at
    ``(1 - backoff) rho``, maximise the smallest Gram eigenvalue."""

    opts = {"verbose": verbose}
    if solver == "CLARABEL":
        opts["direct_solve_method"] = "faer"  # measured ~4x faster than qdldl on the quadrotor program
    t0 = time.perf_counter()
    problem, rho, lam, grams, _ = _programme(prog, None)
    status = solve(problem, solver, **opts)
    if status in ("unbounded", "unbounded_inaccurate") and math.isfinite(max_level):
        # The cap only where it is needed: a needless bound on rho changes the solver's path, and
        # on Drake's star it cost the float check at every multiplier degree (measured).
        problem, rho, lam, grams, _ = _programme(prog, None, max_level)
        status = solve(problem, solver, **opts)
    used = solver
    if status not in SOLVED and solver != "SCS":
        log.warning("solver %s returned '%s'; trying SCS", solver, status)
        status = solve(problem, "SCS", verbose=verbose, eps=1e-9, max_iters=200000)
        used = "SCS"
    if status in ("unbounded", "unbounded_inaccurate") and not math.isfinite(max_level):
        raise SolverError(f"the SOS program is unbounded (status '{status}'): V decreases on every level the "
                          "program can see; set [estimators.sos] max_level to the largest level wanted")
    if status not in SOLVED:
        raise SolverError(f"the SOS program was not solved (status '{status}'). Try another solver, or solve "
                          "with verbose=True")
    rho_opt = float(rho.value)
    rho_kept, lam_v, grams_v, margin = rho_opt, lam.value, [G.value for G in grams], 0.0
    if backoff > 0 and rho_opt > 0:
        p2, _, lam2, grams2, t2 = _programme(prog, (1 - backoff) * rho_opt)
        st2 = solve(p2, used, **(opts if used == solver else {"verbose": verbose}))
        if st2 in SOLVED:
            rho_kept, lam_v, grams_v, margin = (1 - backoff) * rho_opt, lam2.value, [G.value for G in grams2], \
                float(t2.value)
        else:
            log.warning("back-off solve returned '%s'; keeping the optimum's Gram matrices", st2)
    lam_v = np.zeros(0) if lam_v is None else np.asarray(lam_v, dtype=float)
    return SosSolution(rho_opt=rho_opt, rho=rho_kept, lam=lam_v, grams=[np.asarray(G) for G in grams_v],
                       solver=used, status=str(status), solve_time=time.perf_counter() - t0, margin=margin)
