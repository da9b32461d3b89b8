"""The attitude of a rigid body in ZYX Euler angles (yaw psi, pitch theta, roll phi).

``R = Rz(psi) Ry(theta) Rx(phi)`` maps body-frame vectors to the world frame (z up);
``W`` maps the body rates ``(p, q, r)`` to the Euler-angle rates.  Both are built with a
model's trigonometry option, so a ``taylor3`` model stays polynomial.
"""

from __future__ import annotations

import casadi as ca

from casroa.systems.trig import tan_sec, trig_pair

__all__ = ["euler_rates_matrix", "rotation_zyx"]


def rotation_zyx(phi, theta, psi, trig: str) -> ca.SX:
    """``Rz(psi) Ry(theta) Rx(phi)``, body to world."""
    sin, cos = trig_pair(trig)
    sf, cf, st, ct, ss, cs = sin(phi), cos(phi), sin(theta), cos(theta), sin(psi), cos(psi)
    return ca.vertcat(
        ca.horzcat(ct * cs, sf * st * cs - cf * ss, cf * st * cs + sf * ss),
        ca.horzcat(ct * ss, sf * st * ss + cf * cs, cf * st * ss - sf * cs),
        ca.horzcat(-st, sf * ct, cf * ct),
    )


def euler_rates_matrix(phi, theta, trig: str) -> ca.SX:
    """``W(phi, theta)`` with ``[phi', theta', psi'] = W [p, q, r]`` (singular at theta = +-90 deg)."""
    sin, cos = trig_pair(trig)
    tan, sec = tan_sec(trig)
    sf, cf, tt, st = sin(phi), cos(phi), tan(theta), sec(theta)
    return ca.vertcat(
        ca.horzcat(1, sf * tt, cf * tt),
        ca.horzcat(0, cf, -sf),
        ca.horzcat(0, sf * st, cf * st),
    )
