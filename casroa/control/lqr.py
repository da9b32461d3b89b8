"""Continuous-time LQR from the algebraic Riccati equation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from casroa.errors import ModelError, SolverError

__all__ = ["LQRDesign", "design_lqr"]


@dataclass(frozen=True, kw_only=True, eq=False)
class LQRDesign:
    """Gain ``K = R^-1 B^T S``, Riccati solution ``S`` and closed-loop poles of ``A - B K``."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray


def _square(M, n: int, name: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.ndim == 1:
        M = np.diag(M)
    if M.shape != (n, n):
        raise ModelError(f"{name}: expected ({n}, {n}) or {n} diagonal entries, got shape {M.shape}")
    if not np.allclose(M, M.T):
        raise ModelError(f"{name} must be symmetric")
    return M


def design_lqr(A, B, Q, R) -> LQRDesign:
    """Solve ``A^T S + S A - S B R^-1 B^T S + Q = 0`` and return the LQR design.

    ``Q`` and ``R`` may be given as full matrices or as their diagonals.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    nx, nu = B.shape
    if A.shape != (nx, nx):
        raise ModelError(f"A: expected ({nx}, {nx}) to match B {B.shape}, got {A.shape}")
    if nu == 0:
        raise ModelError("design_lqr: the system has no inputs")
    Q = _square(Q, nx, "Q")
    R = _square(R, nu, "R")
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ModelError("R must be positive definite")
    if np.linalg.eigvalsh(Q).min() < -1e-12:
        raise ModelError("Q must be positive semidefinite")
    try:
        S = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"Riccati equation has no stabilising solution ({exc}); is (A, B) stabilisable?") from exc
    K = np.linalg.solve(R, B.T @ S)
    poles = np.linalg.eigvals(A - B @ K)
    if poles.real.max() >= 0:
        raise SolverError(f"LQR closed loop is not stable: poles {poles}")
    order = np.argsort(-poles.real)
    return LQRDesign(A=A, B=B, Q=Q, R=R, K=K, S=S, poles=poles[order])
