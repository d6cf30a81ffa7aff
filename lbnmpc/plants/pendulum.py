"""A damped pendulum with unknown damping, for large angles: where the remainder counts.

``q̈ = −(g/l) sin q − θ q̇ + u``: affine in θ, and its Jacobian ``∂q̈/∂q = −(g/l) cos q``
changes sign over ``|q| <= 2.5`` (1 at the origin, −0.8 at 2.5 rad), so the linearization
remainder of the error dynamics is first order in the error there and can dominate the
model error — the test case of the sound tube.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import Plant
from ..sets import Box


def pendulum(Ts: float = 0.05, theta_nominal: float = 0.35, *, theta_true: float | None = 0.5,
             theta_box: tuple[float, float] = (0.1, 0.6), angle_limit: float = 2.5,
             rate_limit: float = 3.0, input_limit: float = 10.0, g_over_l: float = 9.81
             ) -> Plant:
    """The pendulum, Euler-discretized with ``Ts``.

    States ``(q, q_dot)`` [rad, rad/s], input ``u`` [rad/s²], parameter ``damping``
    [1/s].

    Parameters
    ----------
    Ts : float
        Sampling period [s].
    theta_nominal, theta_true : float
        Nominal and true damping θ [1/s].
    theta_box : (float, float)
        Interval of θ.
    angle_limit, rate_limit : float
        ``|q| <= angle_limit`` [rad], ``|q̇| <= rate_limit`` [rad/s].
    input_limit : float
        ``|u| <= input_limit`` [rad/s²] (torque per inertia).
    g_over_l : float
        ``g / l`` [1/s²].

    Returns
    -------
    Plant
    """
    def rhs(x, u, th):
        return ca.vertcat(x[1], -g_over_l * ca.sin(x[0]) - th[0] * x[1] + u[0])

    return Plant.from_continuous(
        rhs, nx=2, nu=1, Ts=Ts, ntheta=1, theta_nominal=np.array([theta_nominal], float),
        theta_true=None if theta_true is None else np.array([theta_true], float),
        theta_box=Box(np.array([theta_box[0]]), np.array([theta_box[1]])),
        X=Box(np.array([-angle_limit, -rate_limit]), np.array([angle_limit, rate_limit])),
        U=Box(np.array([-input_limit]), np.array([input_limit])),
        name="pendulum", state_names=("q", "q_dot"), input_names=("u",),
        theta_names=("damping",), state_units=("rad", "rad/s"), input_units=("rad/s²",),
        theta_units=("1/s",))


def boundary_reference(plant: Plant, n_steps: int, horizon: int = 0, *, amplitude: float = 1.6,
                       omega: float = 2.0, ramp: float = 1.0):
    """A swing whose peaks lie beyond the constraints: ``q_r = a(t) sin ωt`` with
    ``a(t) = amplitude · min(1, t / ramp)`` (velocity its derivative).

    With ``|q| <= 1.5``, ``|q̇| <= 3`` and the defaults, both the angle (1.6) and the rate
    (3.2) of the reference exceed X, so the optimizer keeps the plan on the tightened
    bounds at every swing: the scenario in which the tube, not slack, keeps the state in
    X. Starts at rest at the origin.

    Parameters
    ----------
    plant : Plant
        The pendulum (or a plant with its two states).
    n_steps : int
        Samples of the closed loop.
    horizon : int, optional
        Extra samples past ``n_steps``.
    amplitude, omega, ramp : float, optional
        Peak angle, frequency [rad/s] and ramp-up time [s].

    Returns
    -------
    Reference
        Samples ``k = 0..n_steps + horizon``.
    """
    from ..reference import reference_from_function

    def xr(t: float) -> np.ndarray:
        a = amplitude * min(1.0, t / ramp)
        da = amplitude / ramp if t < ramp else 0.0
        return np.array([a * np.sin(omega * t), da * np.sin(omega * t)
                         + a * omega * np.cos(omega * t)])

    return reference_from_function(plant, xr, n_steps, horizon)
