"""Integrators, batch rollouts and trajectory outcomes."""

from casroa.simulate.batch import BatchResult as BatchResult
from casroa.simulate.batch import BatchSimulator as BatchSimulator
from casroa.simulate.batch import CasadiBatchSimulator as CasadiBatchSimulator
from casroa.simulate.settings import Outcome as Outcome
from casroa.simulate.settings import SimulationSettings as SimulationSettings
from casroa.simulate.target import TargetSet as TargetSet
from casroa.simulate.target import local_target as local_target

__all__ = ["BatchResult", "BatchSimulator", "CasadiBatchSimulator", "Outcome", "SimulationSettings",
           "TargetSet", "local_target"]
