"""Linearisation, LQR design, control laws and equilibria."""

from casroa.control.controllers import ClosedLoop as ClosedLoop
from casroa.control.controllers import Controller as Controller
from casroa.control.controllers import LinearStateFeedback as LinearStateFeedback
from casroa.control.controllers import NoInput as NoInput
from casroa.control.controllers import close_loop as close_loop
from casroa.control.equilibrium import Equilibrium as Equilibrium
from casroa.control.equilibrium import find_equilibrium as find_equilibrium
from casroa.control.equilibrium import trim_input as trim_input
from casroa.control.linearize import linearize as linearize
from casroa.control.lqr import LQRDesign as LQRDesign
from casroa.control.lqr import design_lqr as design_lqr
from casroa.control.recipes import BUILTIN_RECIPES as BUILTIN_RECIPES
from casroa.control.recipes import DesignModels as DesignModels
from casroa.control.recipes import Recipe as Recipe
from casroa.control.recipes import design_controller as design_controller

__all__ = ["BUILTIN_RECIPES", "ClosedLoop", "Controller", "DesignModels", "Equilibrium", "Recipe", "design_controller", "LQRDesign", "LinearStateFeedback", "NoInput",
           "close_loop", "design_lqr", "find_equilibrium", "linearize", "trim_input"]
