"""Interval arithmetic on CasADi expressions, and the proofs built on it."""

from casroa.interval.arithmetic import Interval as Interval
from casroa.interval.evaluate import IntervalFunction as IntervalFunction
from casroa.interval.evaluate import UnsupportedIntervalOperation as UnsupportedIntervalOperation
from casroa.interval.level import LevelProof as LevelProof
from casroa.interval.level import LevelProofSettings as LevelProofSettings
from casroa.interval.level import NoProvenLevel as NoProvenLevel
from casroa.interval.level import prove_level as prove_level

__all__ = ["Interval", "IntervalFunction", "LevelProof", "LevelProofSettings", "NoProvenLevel",
           "UnsupportedIntervalOperation", "prove_level"]
