"""Which closed loop and which quadratic ``V`` the certificate estimators work on."""

from __future__ import annotations

import numpy as np

from casroa.control import close_loop, find_equilibrium

__all__ = ["certificate_matrix", "model_loop"]


def certificate_matrix(problem, variant) -> tuple[np.ndarray, str]:
    """The ``P`` of ``V = (x-x*)^T P (x-x*)`` the certificates use: the file's ``[certificate] P``;
    else the converged set's ``P``: the LQR's ``S`` where it is a Lyapunov matrix at x*, and
    ``J^T P + P J = -I`` at x* without a controller (what Drake's RegionOfAttraction and LyZNet use)."""
    P = problem.spec.certificate_P
    if P is not None:
        return np.array(P, dtype=float), "the problem file ([certificate] P)"
    # The converged set's P is the LQR's S wherever S is a Lyapunov matrix at x*, and otherwise the
    # shifted Lyapunov equation's solution (a re-designed loop on the plant): both certificates follow it.
    return variant.converged_set.V.P, variant.converged_set.details.P_source


def model_loop(problem, variant, model: str):
    """The variant's controller around ``model`` ("plant": its own closed loop; "nominal": the model
    without the disturbance; "learned": the learned model), with that loop's equilibrium."""
    if model == "plant":
        return variant.closed_loop, variant.equilibrium
    system = problem.model if model == "nominal" else problem.learned_model
    loop = close_loop(system, variant.closed_loop.controller)
    return loop, find_equilibrium(loop, variant.equilibrium.x_des)
