"""casroa: regions of attraction of controlled systems, measured by simulation and certified by
Lyapunov/SOS analysis, for models with learned parts.

The whole job is one call, :func:`run_problem`; its pieces (models, controllers, simulators,
estimators, certificates) are importable from here too.  Every name is imported on first use, so
``import casroa.errors`` (or ``casroa --version``) does not load CasADi, cvxpy or torch.
"""

from __future__ import annotations

import importlib

from casroa._version import __version__

# name -> the module that defines it (imported when the name is first asked for)
_EXPORTS = {
    "BUILTIN_RECIPES": "casroa.control",
    "ClosedLoop": "casroa.control",
    "DesignModels": "casroa.control",
    "LinearStateFeedback": "casroa.control",
    "close_loop": "casroa.control",
    "design_controller": "casroa.control",
    "design_lqr": "casroa.control",
    "find_equilibrium": "casroa.control",
    "linearize": "casroa.control",
    "trim_input": "casroa.control",
    "MLP": "casroa.nn",
    "mlp_expression": "casroa.nn",
    "mlp_from_torch": "casroa.nn",
    "train_mlp": "casroa.nn",
    "build_problem": "casroa.problems",
    "load_problem": "casroa.problems",
    "Certificate": "casroa.certificates",
    "CertificateStatus": "casroa.certificates",
    "Certifies": "casroa.certificates",
    "ConvergedSetSettings": "casroa.certificates",
    "IntervalCertificateSettings": "casroa.certificates",
    "LyapunovSettings": "casroa.certificates",
    "RobustSosSettings": "casroa.certificates",
    "SosSettings": "casroa.certificates",
    "certify_lyapunov": "casroa.certificates",
    "certify_roa": "casroa.certificates",
    "certify_robust": "casroa.certificates",
    "prove_certificate": "casroa.certificates",
    "prove_converged_set": "casroa.certificates",
    "prove_robust_level": "casroa.certificates",
    "LearnedDisturbance": "casroa.systems.learned",
    "CasroaError": "casroa.errors",
    "ModelError": "casroa.errors",
    "ProblemFileError": "casroa.errors",
    "SolverError": "casroa.errors",
    "GridSettings": "casroa.roa",
    "RaySettings": "casroa.roa",
    "SamplingSettings": "casroa.roa",
    "Slice2D": "casroa.roa",
    "estimate_grid": "casroa.roa",
    "estimate_rays": "casroa.roa",
    "estimate_sampling": "casroa.roa",
    "VolumeSettings": "casroa.roa.volume",
    "estimate_volume": "casroa.roa.volume",
    "CasadiBatchSimulator": "casroa.simulate",
    "Outcome": "casroa.simulate",
    "SimulationSettings": "casroa.simulate",
    "DaskBackend": "casroa.backends",
    "InProcess": "casroa.backends",
    "ThreadPool": "casroa.backends",
    "make_backend": "casroa.backends",
    "CompiledBatchSimulator": "casroa.compiled",
    "export_problem": "casroa.compiled",
    "make_simulator": "casroa.engines",
    "AdditiveTerm": "casroa.systems",
    "ControlSystem": "casroa.systems",
    "PayloadDragDisturbance": "casroa.systems",
    "cubic_strip": "casroa.systems",
    "planar_quadrotor": "casroa.systems",
    "van_der_pol_reversed": "casroa.systems",
    "ESTIMATORS": "casroa.estimators",
    "RunInterrupted": "casroa.run",
    "RunReport": "casroa.run",
    "rewrite_table": "casroa.run",
    "run_benchmarks": "casroa.run",
    "run_problem": "casroa.run",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'casroa' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(__all__)
