"""A 12-state quadrotor near hover, with unknown linear drag (LBMPC's first application).

Aswani et al. (2013) first showed LBMPC on a quadrotor. States: position ``(x, y, z)``
[m], ZYX Euler angles ``(roll, pitch, yaw)`` [rad], velocity ``(vx, vy, vz)`` [m/s] and
body rates ``(p, q, r)`` [rad/s]. Inputs: the collective thrust per mass ``a_T`` [m/s²]
and the three body torques per inertia [rad/s²] (inertia and mass absorbed into the
inputs, as a rate controller would expose them). Translational drag ``−c v`` with c
unknown keeps the model affine in θ = (c,). The nonlinearity is the rotation of the
thrust, ``R(η) e3 a_T``, and the Euler-rate kinematics ``η̇ = T(η) ω``; the gyroscopic
term is neglected (a symmetric frame). Hover is ``a_T = g`` with every other component 0.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import Plant
from ..sets import Box

G = 9.81


def quadrotor(Ts: float = 0.02, theta_nominal: float = 0.1, *, theta_true: float | None = 0.15,
              theta_box: tuple[float, float] = (0.0, 0.3), position_limit: float = 2.0,
              tilt_limit: float = 0.5, yaw_limit: float = 1.0, speed_limit: float = 2.0,
              rate_limit: float = 3.0, thrust_margin: float = 5.0, torque_limit: float = 10.0
              ) -> Plant:
    """The quadrotor, Euler-discretized with ``Ts``; θ = (c,) the drag coefficient [1/s].

    Parameters
    ----------
    Ts : float
        Sampling period [s]: 50 Hz, a usual outer-loop rate.
    theta_nominal, theta_true : float
        Nominal and true drag c [1/s]: 0.1–0.15 for a small frame.
    theta_box : (float, float)
        Where c may lie: no drag to three times the guess.
    position_limit : float
        |x|, |y|, |z| <= this [m] around the hover point: a flight cage.
    tilt_limit : float
        |roll|, |pitch| <= this [rad] (29°), where tan and 1/cos of the kinematics stay
        mild.
    yaw_limit : float
        |yaw| <= this [rad].
    speed_limit, rate_limit : float
        |v| [m/s] and |ω| [rad/s] per axis.
    thrust_margin : float
        a_T in [g − this, g + this] [m/s²]: the motors' authority around hover.
    torque_limit : float
        |torque per inertia| <= this [rad/s²].

    Returns
    -------
    Plant
    """
    def rhs(x, u, th):
        phi, tht, psi = x[3], x[4], x[5]
        v, w = x[6:9], x[9:12]
        cph, sph, cth, sth = ca.cos(phi), ca.sin(phi), ca.cos(tht), ca.sin(tht)
        cps, sps = ca.cos(psi), ca.sin(psi)
        thrust = ca.vertcat(cph * sth * cps + sph * sps, cph * sth * sps - sph * cps,
                            cph * cth) * u[0]
        vdot = thrust - ca.vertcat(0, 0, G) - th[0] * v
        etadot = ca.vertcat(w[0] + sph * sth / cth * w[1] + cph * sth / cth * w[2],
                            cph * w[1] - sph * w[2],
                            sph / cth * w[1] + cph / cth * w[2])
        return ca.vertcat(v, etadot, vdot, u[1:4])

    lim = np.array([position_limit] * 3 + [tilt_limit, tilt_limit, yaw_limit]
                   + [speed_limit] * 3 + [rate_limit] * 3, float)
    ulo = np.array([G - thrust_margin, -torque_limit, -torque_limit, -torque_limit])
    uhi = np.array([G + thrust_margin, torque_limit, torque_limit, torque_limit])
    return Plant.from_continuous(
        rhs, nx=12, nu=4, Ts=Ts, ntheta=1, theta_nominal=np.array([theta_nominal], float),
        theta_true=None if theta_true is None else np.array([theta_true], float),
        theta_box=Box(np.array([theta_box[0]], float), np.array([theta_box[1]], float)),
        X=Box(-lim, lim), U=Box(ulo, uhi), u_e=np.array([G, 0.0, 0.0, 0.0]),
        name="quadrotor",
        state_names=("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "p", "q", "r"),
        input_names=("a_T", "tau_roll", "tau_pitch", "tau_yaw"), theta_names=("drag",),
        state_units=("m",) * 3 + ("rad",) * 3 + ("m/s",) * 3 + ("rad/s",) * 3,
        input_units=("m/s²",) + ("rad/s²",) * 3, theta_units=("1/s",))
