"""Models: the system base class, concrete systems and additive terms."""

from casroa.systems.base import AdditiveTerm as AdditiveTerm
from casroa.systems.base import ControlSystem as ControlSystem
from casroa.systems.disturbances import PayloadDragDisturbance as PayloadDragDisturbance
from casroa.systems.examples import cubic_strip as cubic_strip
from casroa.systems.examples import van_der_pol_reversed as van_der_pol_reversed
from casroa.systems.planar_quadrotor import planar_quadrotor as planar_quadrotor

__all__ = ["AdditiveTerm", "ControlSystem", "PayloadDragDisturbance", "cubic_strip",
           "planar_quadrotor", "van_der_pol_reversed"]
