"""Models: the system base class, concrete systems and additive terms."""

from casroa.systems.base import AdditiveTerm as AdditiveTerm
from casroa.systems.base import ControlSystem as ControlSystem
from casroa.systems.disturbances import PayloadDragDisturbance as PayloadDragDisturbance
from casroa.systems.disturbances import PayloadDragDisturbance3D as PayloadDragDisturbance3D
from casroa.systems.examples import cubic_strip as cubic_strip
from casroa.systems.examples import van_der_pol_reversed as van_der_pol_reversed
from casroa.systems.learned import network_disturbance as network_disturbance
from casroa.systems.planar_quadrotor import planar_quadrotor as planar_quadrotor
from casroa.systems.quadrotor3d import quadrotor3d as quadrotor3d

__all__ = ["AdditiveTerm", "ControlSystem", "PayloadDragDisturbance", "PayloadDragDisturbance3D", "cubic_strip",
           "network_disturbance", "planar_quadrotor", "quadrotor3d", "van_der_pol_reversed"]
