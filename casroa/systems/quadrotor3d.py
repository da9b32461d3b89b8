"""The 3-D quadrotor: the paper's future work (issue 14), parameters and their sources in docs/quadrotor3d.md.

Twelve states ``[x, y, z, vx, vy, vz, phi, theta, psi, p, q, r]``: position and velocity
in the world frame (z up), ZYX Euler angles (roll, pitch, yaw) and body rates.  Four
rotor thrusts in the "+" layout: rotor 1 on the body +x arm, 2 on +y, 3 on -x, 4 on -y,
each at distance ``arm`` from the centre; rotors 1 and 3 turn one way, 2 and 4 the other,
so the yaw torque is ``kappa (u1 - u2 + u3 - u4)``.

Euler angles rather than quaternions or a rotation matrix: twelve states and no
constraint (the SOS programs need a minimal state), roll and pitch are the slice's
coordinates themselves, and hover is far from the singularity at pitch +-90 deg.
In the x-z plane (phi = psi = 0, y = 0) with rotors 2 and 4 off, the rows of x, z,
theta and q are the planar model's with ``theta_planar = -theta`` and
``(u1, u2)_planar = (u1, u3)`` (a test checks it).
"""

from __future__ import annotations

import casadi as ca

from casroa.errors import ModelError
from casroa.systems.base import ControlSystem
from casroa.systems.rotation import euler_rates_matrix, rotation_zyx

__all__ = ["QUADROTOR3D_STATES", "quadrotor3d"]

QUADROTOR3D_STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
INPUTS = ("u1", "u2", "u3", "u4")


def quadrotor3d(*, m: float = 0.486, arm: float = 0.25, Ixx: float = 0.00383, Iyy: float = 0.00383,
                Izz: float = 0.00766, kappa: float = 0.0383, g: float = 9.81, trig: str = "taylor3") -> ControlSystem:
    """Rigid-body quadrotor (module doc).

    ``m pos'' = R e3 T - m g e3``, ``[phi', theta', psi'] = W [p, q, r]``,
    ``J w' = tau - w x J w`` with ``J = diag(Ixx, Iyy, Izz)`` and
    ``tau = (arm (u2 - u4), arm (u3 - u1), kappa (u1 - u2 + u3 - u4))``.
    """
    for key, value in (("m", m), ("arm", arm), ("Ixx", Ixx), ("Iyy", Iyy), ("Izz", Izz), ("kappa", kappa)):
        if not value > 0:
            raise ModelError(f"quadrotor3d: {key} must be > 0, got {value!r}")
    x = ca.SX.sym("x", len(QUADROTOR3D_STATES))
    u = ca.SX.sym("u", len(INPUTS))
    phi, theta, psi = x[6], x[7], x[8]
    w = x[9:12]
    rot = rotation_zyx(phi, theta, psi, trig)
    acc = rot[:, 2] * ca.sum1(u) / m - ca.vertcat(0, 0, g)
    euler_dot = euler_rates_matrix(phi, theta, trig) @ w
    J = ca.DM([Ixx, Iyy, Izz])
    tau = ca.vertcat(arm * (u[1] - u[3]), arm * (u[2] - u[0]), kappa * (u[0] - u[1] + u[2] - u[3]))
    w_dot = (tau - ca.cross(w, J * w)) / J
    rhs = ca.vertcat(x[3:6], acc, euler_dot, w_dot)
    return ControlSystem(
        name="quadrotor3d",
        state_names=QUADROTOR3D_STATES,
        input_names=INPUTS,
        x=x,
        u=u,
        rhs=rhs,
        parameters={"m": m, "arm": arm, "Ixx": Ixx, "Iyy": Iyy, "Izz": Izz, "kappa": kappa, "g": g, "trig": trig,
                    "layout": "+"},
        state_units=("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s"),
    )
