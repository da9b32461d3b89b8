"""An upper bound ``rho*`` on the level any certificate of a quadratic ``V`` can reach: the smallest
``V`` found at a point where ``Vdot >= 0`` (multi-start IPOPT on the closed loop itself)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from casroa.interrupts import check as check_interrupt
from casroa.progress import step as report_step

__all__ = ["level_upper_bound"]


def level_upper_bound(closed_loop, x_star, S, *, guess_level: float, n_starts: int, seed: int,
                      order: int = 2, max_iter: int = 1000):
    """Smallest ``V`` found (multi-start IPOPT) with ``Vdot >= 0`` away from x*: an upper
    bound on the level any certificate for this ``V`` can reach.

    Points are written ``z = s L^-T w`` with ``|w| = 1`` (``S = L L^T``), so ``V = s^2``;
    the constraint ``Vdot / s^order >= 0`` keeps the solver away from ``z = 0``, where
    ``Vdot / s^order`` tends to a negative value (``order`` is the lowest degree of ``Vdot``:
    2, or more for a degenerate linearisation).  ``max_iter``: IPOPT's iterations per start; a
    start that has not converged by then is dropped (it only costs: most of the search's time on
    the planar quadrotor went to starts that ran to 1,000 iterations and failed).
    """
    nx = closed_loop.nx
    L = np.linalg.cholesky(S)
    M = ca.DM(np.linalg.inv(L.T))
    w = ca.SX.sym("w", nx)
    sc = ca.SX.sym("s")
    z = sc * ca.mtimes(M, w)
    f = ca.substitute(closed_loop.rhs, closed_loop.x, ca.DM(x_star) + z)
    vdot = 2 * ca.dot(ca.mtimes(ca.DM(S), z), f)
    nlp = {"x": ca.vertcat(w, sc), "f": sc**2, "g": ca.vertcat(ca.dot(w, w) - 1, vdot / sc**order)}
    solver = ca.nlpsol("roa_level_bound", "ipopt", nlp,
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": int(max_iter),
                        "ipopt.bound_relax_factor": 0.0, "show_eval_warnings": False})  # IPOPT steps back from a NaN
    rng = np.random.default_rng(seed)
    best, best_z = np.inf, None
    lbx = [-np.inf] * nx + [1e-9]
    for _ in range(n_starts):
        check_interrupt()
        report_step("rho* search: an IPOPT start")
        d = rng.normal(size=nx)
        d /= np.linalg.norm(d)
        x0 = np.concatenate([d, [np.sqrt(guess_level * rng.uniform(1.0, 4.0))]])
        sol = solver(x0=x0, lbx=lbx, ubx=[np.inf] * (nx + 1), lbg=[0.0, 0.0], ubg=[0.0, np.inf])
        xs = np.asarray(sol["x"]).ravel()
        zs = xs[-1] * np.linalg.solve(L.T, xs[:-1])
        # Accept only what re-evaluates as feasible on the model itself, to IPOPT's tolerance
        # (relative 1e-7 of V: the bound is then exact to that tolerance), and not x* itself:
        # where Vdot vanishes faster than V towards x* in some direction (x' = -x^3), IPOPT runs
        # to s's lower bound, where that tolerance holds though no point has Vdot >= 0.
        F = np.asarray(closed_loop.function()(x_star + zs)).ravel()
        V = float(zs @ S @ zs)
        if solver.stats()["success"] and 2 * zs @ S @ F >= -1e-7 * V and V > 1e-9 * guess_level and V < best:
            best, best_z = V, zs
    return best, (None if best_z is None else best_z + x_star)
