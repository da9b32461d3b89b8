"""Problem files: loading, validation and building."""

from casroa.problems.build import Problem as Problem
from casroa.problems.build import build_problem as build_problem
from casroa.problems.loader import load_problem as load_problem
from casroa.problems.spec import ProblemSpec as ProblemSpec

__all__ = ["Problem", "ProblemSpec", "build_problem", "load_problem"]
