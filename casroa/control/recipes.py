"""How a controller is designed from the models at hand: which model gives the
LQR gains and which gives the trim (hover) input.

The paper supports two readings of its learned controller (SPEC.md):
*compensated* keeps the nominal K and takes ``u_eq`` from the learned model;
*re-designed* also re-designs K on the learned model's exact linearisation
(eq. 16).  The *oracle* variants use the true disturbance model instead of the
network: the best any learned model could do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from casroa.control.controllers import LinearStateFeedback
from casroa.control.equilibrium import trim_input
from casroa.control.linearize import linearize
from casroa.control.lqr import LQRDesign, design_lqr
from casroa.errors import ModelError
from casroa.systems.base import ControlSystem

__all__ = ["BUILTIN_RECIPES", "ControllerDesign", "DesignModels", "Recipe", "design_controller"]


@dataclass(frozen=True, kw_only=True)
class Recipe:
    """Gains from the model ``gains``, linearised at (x_des, u_eq of ``gains``); trim from ``trim``."""

    gains: str
    trim: str


BUILTIN_RECIPES: dict[str, Recipe] = {
    "nominal": Recipe(gains="nominal", trim="nominal"),
    "compensated": Recipe(gains="nominal", trim="learned"),
    "redesigned": Recipe(gains="learned", trim="learned"),
    "oracle_compensated": Recipe(gains="nominal", trim="plant"),
    "oracle_redesigned": Recipe(gains="plant", trim="plant"),
}


@dataclass(frozen=True, kw_only=True, eq=False)
class DesignModels:
    """Everything a controller design may use; ``learned`` is None without a network."""

    nominal: ControlSystem
    plant: ControlSystem
    learned: ControlSystem | None
    x_des: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    trim_rows: tuple[str, ...] | None
    trim_guess: np.ndarray | None = None
    u_eq: np.ndarray | None = None  # fixed trim input instead of trimming
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None

    def model(self, source: str) -> ControlSystem:
        m = {"nominal": self.nominal, "plant": self.plant, "learned": self.learned}.get(source, "unknown")
        if m == "unknown":
            raise ModelError(f"model source must be 'nominal', 'learned' or 'plant', got {source!r}")
        if m is None:
            raise ModelError(f"the '{source}' model is not available: this problem has no [learning] table")
        return m

    def trim(self, source: str) -> np.ndarray:
        if self.u_eq is not None:
            return np.asarray(self.u_eq, dtype=float)
        if self.trim_rows is None:
            raise ModelError("no trim rows given (set controller.trim_rows or controller.u_eq)")
        nominal = trim_input(self.nominal, self.x_des, self.trim_rows, guess=self.trim_guess)
        if source == "nominal":
            return nominal
        # Other models are trimmed from the nominal hover input: the root nearest it is the one meant.
        return trim_input(self.model(source), self.x_des, self.trim_rows, guess=nominal)


@dataclass(frozen=True, kw_only=True, eq=False)
class ControllerDesign:
    controller: LinearStateFeedback
    lqr: LQRDesign
    u_eq: np.ndarray
    recipe: Recipe


def design_controller(models: DesignModels, recipe: Recipe) -> ControllerDesign:
    """LQR on ``recipe.gains``'s linearisation; hover input from ``recipe.trim``."""
    gain_model = models.model(recipe.gains)
    u_gain = models.trim(recipe.gains)
    A, B = linearize(gain_model, models.x_des, u_gain)
    lqr = design_lqr(A, B, models.Q, models.R)
    u_eq = u_gain if recipe.trim == recipe.gains else models.trim(recipe.trim)
    ctrl = LinearStateFeedback(K=lqr.K, u_eq=u_eq, x_des=models.x_des, u_min=models.u_min, u_max=models.u_max)
    return ControllerDesign(controller=ctrl, lqr=lqr, u_eq=u_eq, recipe=recipe)
