"""Integrators, batch rollouts and trajectory outcomes."""

from casroa.simulate.batch import BatchResult as BatchResult
from casroa.simulate.batch import BatchSimulator as BatchSimulator
from casroa.simulate.batch import CasadiBatchSimulator as CasadiBatchSimulator
from casroa.simulate.cvodes import CvodesBatchSimulator as CvodesBatchSimulator
from casroa.simulate.settings import Outcome as Outcome
from casroa.simulate.settings import SimulationSettings as SimulationSettings
from casroa.simulate.stopping import StoppingSet as StoppingSet
from casroa.simulate.stopping import UnionOfSets as UnionOfSets
from casroa.simulate.trajectory import classify_trajectory as classify_trajectory
from casroa.simulate.trajectory import simulate_cvodes as simulate_cvodes
from casroa.simulate.trajectory import simulate_trajectory as simulate_trajectory

__all__ = ["BatchResult", "BatchSimulator", "CasadiBatchSimulator", "CvodesBatchSimulator", "Outcome", "SimulationSettings",
           "StoppingSet", "UnionOfSets", "classify_trajectory", "simulate_cvodes", "simulate_trajectory"]
