"""casroa: regions of attraction of controlled systems, measured by simulation
and certified by Lyapunov/SOS analysis, for models with learned parts."""

from casroa._version import __version__
from casroa.control import (
    BUILTIN_RECIPES, ClosedLoop, DesignModels, LinearStateFeedback, close_loop, design_controller, design_lqr,
    find_equilibrium, linearize, trim_input,
)
from casroa.nn import MLP, mlp_expression, mlp_from_torch, train_mlp
from casroa.problems import build_problem, load_problem
from casroa.sos import (
    LyapunovSettings, RobustSosSettings, SosSettings, certify_lyapunov, certify_roa, certify_robust, prove_robust_level,
)
from casroa.systems.learned import LearnedDisturbance
from casroa.errors import CasroaError, ModelError, ProblemFileError, SolverError
from casroa.roa import (
    GridSettings, RaySettings, SamplingSettings, Slice2D, estimate_grid, estimate_rays, estimate_sampling,
)
from casroa.simulate import CasadiBatchSimulator, Outcome, SimulationSettings, local_target
from casroa.backends import DaskBackend, InProcess, ThreadPool, make_backend
from casroa.compiled import CompiledBatchSimulator, export_problem
from casroa.engines import make_simulator
from casroa.systems import (
    AdditiveTerm, ControlSystem, PayloadDragDisturbance, cubic_strip, planar_quadrotor, van_der_pol_reversed,
)

__all__ = [
    "BUILTIN_RECIPES", "DesignModels", "LearnedDisturbance", "MLP", "RobustSosSettings", "SosSettings", "build_problem",
    "LyapunovSettings", "certify_lyapunov", "certify_roa", "certify_robust", "prove_robust_level",
    "design_controller", "load_problem", "mlp_expression", "mlp_from_torch", "train_mlp",
    "CompiledBatchSimulator", "DaskBackend", "InProcess", "ThreadPool", "export_problem", "make_backend",
    "make_simulator",
    "AdditiveTerm", "CasadiBatchSimulator", "CasroaError", "ClosedLoop", "ControlSystem", "GridSettings",
    "LinearStateFeedback", "ModelError", "Outcome", "PayloadDragDisturbance", "ProblemFileError", "RaySettings",
    "SamplingSettings", "SimulationSettings", "Slice2D", "SolverError", "__version__", "close_loop", "cubic_strip",
    "design_lqr", "estimate_grid", "estimate_rays", "estimate_sampling", "find_equilibrium", "linearize",
    "local_target", "planar_quadrotor", "trim_input", "van_der_pol_reversed",
]
