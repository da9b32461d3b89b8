"""casroa: regions of attraction of controlled systems, measured by simulation
and certified by Lyapunov/SOS analysis, for models with learned parts."""

__version__ = "0.1.0"

from casroa.control import (  # noqa: E402
    BUILTIN_RECIPES, ClosedLoop, DesignModels, LinearStateFeedback, close_loop, design_controller, design_lqr,
    find_equilibrium, linearize, trim_input,
)
from casroa.nn import MLP, mlp_expression, mlp_from_torch, train_mlp  # noqa: E402
from casroa.problems import build_problem, load_problem  # noqa: E402
from casroa.sos import SosSettings, certify_roa  # noqa: E402
from casroa.systems.learned import LearnedDisturbance  # noqa: E402
from casroa.errors import CasroaError, ModelError, ProblemFileError, SolverError  # noqa: E402
from casroa.roa import (  # noqa: E402
    GridSettings, RaySettings, SamplingSettings, Slice2D, estimate_grid, estimate_rays, estimate_sampling,
)
from casroa.simulate import CasadiBatchSimulator, Outcome, SimulationSettings, local_target  # noqa: E402
from casroa.backends import DaskBackend, InProcess, ThreadPool, make_backend  # noqa: E402
from casroa.compiled import CompiledBatchSimulator, export_problem  # noqa: E402
from casroa.engines import make_simulator  # noqa: E402
from casroa.systems import (  # noqa: E402
    AdditiveTerm, ControlSystem, PayloadDragDisturbance, cubic_strip, planar_quadrotor, van_der_pol_reversed,
)

__all__ = [
    "BUILTIN_RECIPES", "DesignModels", "LearnedDisturbance", "MLP", "SosSettings", "build_problem", "certify_roa",
    "design_controller", "load_problem", "mlp_expression", "mlp_from_torch", "train_mlp",
    "CompiledBatchSimulator", "DaskBackend", "InProcess", "ThreadPool", "export_problem", "make_backend",
    "make_simulator",
    "AdditiveTerm", "CasadiBatchSimulator", "CasroaError", "ClosedLoop", "ControlSystem", "GridSettings",
    "LinearStateFeedback", "ModelError", "Outcome", "PayloadDragDisturbance", "ProblemFileError", "RaySettings",
    "SamplingSettings", "SimulationSettings", "Slice2D", "SolverError", "__version__", "close_loop", "cubic_strip",
    "design_lqr", "estimate_grid", "estimate_rays", "estimate_sampling", "find_equilibrium", "linearize",
    "local_target", "planar_quadrotor", "trim_input", "van_der_pol_reversed",
]
