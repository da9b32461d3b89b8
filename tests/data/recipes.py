"""Custom controller recipes for the tests: a recipe takes casroa's DesignModels."""

import numpy as np

from casroa.control import BUILTIN_RECIPES, LinearStateFeedback, design_controller


def half_gain(models):
    """The nominal design with every gain halved."""
    d = design_controller(models, BUILTIN_RECIPES["nominal"])
    return LinearStateFeedback(K=0.5 * d.lqr.K, u_eq=d.u_eq, x_des=models.x_des)


def positive_feedback(models):
    """A destabilising design: its equilibrium is unstable."""
    d = design_controller(models, BUILTIN_RECIPES["nominal"])
    return LinearStateFeedback(K=-d.lqr.K, u_eq=d.u_eq, x_des=np.zeros(6))
