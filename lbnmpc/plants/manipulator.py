"""The two-link manipulator of the paper's Section 4, eqs. (48)–(49)."""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from ..plant import Plant
from ..sets import Box

#: Physical parameters p1..p7 of eq. (48).
MANIPULATOR_PARAMETERS: tuple[float, ...] = (3.473, 0.196, 0.242, 5.3, 1.1, 8.45, 2.35)


def manipulator_rhs(x, u, theta, p: Sequence[float] = MANIPULATOR_PARAMETERS):
    """``dx/dt`` of eq. (48) with ``theta = (p5, p7)`` and the other p fixed.

    ``x = (q1, q2, q̇1, q̇2)``. The mass matrix does not depend on p5, p7, so the
    dynamics are affine in theta: ``M q̈ = u − (V + F) q̇ − C``.
    """
    p1, p2, p3, p4, _, p6, _ = p
    p5, p7 = theta[0], theta[1]
    q2, q3, q4 = x[1], x[2], x[3]
    c2, s2 = ca.cos(q2), ca.sin(q2)
    m11, m12, m22 = p1 + 2 * p3 * c2, p2 + p3 * c2, p2
    det = m11 * m22 - m12 * m12  # > 0 for all q2 with the paper's p: M is an inertia matrix
    # V(q, q̇) q̇ + F q̇ + C, written out row by row.
    r1 = -p3 * s2 * q4 * q3 - p3 * s2 * (q3 + q4) * q4 + p4 * q3 + p6 * ca.tanh(q3)
    r2 = p3 * s2 * q3 * q3 + p5 * q4 + p7 * ca.tanh(q4)
    b1, b2 = u[0] - r1, u[1] - r2
    qdd1 = (m22 * b1 - m12 * b2) / det
    qdd2 = (-m12 * b1 + m11 * b2) / det
    return ca.vertcat(q3, q4, qdd1, qdd2)


def two_link_manipulator(Ts: float = 0.01, theta_nominal: Sequence[float] = (0.6, 1.8), *,
                         theta_true: Sequence[float] | None = (1.1, 2.35),
                         theta_box: Box | tuple | None = ((0.3, 1.5), (1.2, 2.6)),
                         position_limit: float = np.pi / 2, velocity_limit: float = 1.0,
                         torque_limit: float = 5.0) -> Plant:
    """The paper's manipulator, Euler-discretized as eq. (49), θ = (p5, p7) unknown.

    States ``(q1, q2, q1_dot, q2_dot)`` [rad, rad, rad/s, rad/s] (the paper's q3, q4 are
    the joint velocities q̇1, q̇2), inputs the joint torques ``(tau1, tau2)`` [N·m],
    parameters ``p5`` [N·m·s/rad] (viscous friction of joint 2) and ``p7`` [N·m] (its
    Coulomb-like ``tanh`` friction).

    Parameters
    ----------
    Ts : float
        Sampling period [s]. The paper gives none. Default 0.01 s: the fastest open-loop
        pole of the linearization is −24.6 rad/s, so Ts·|λ| ≈ 0.25 keeps the Euler model
        (49) stable and within a few percent of the continuous dynamics, while 100 Hz is an
        ordinary torque-loop rate for a manipulator.
    theta_nominal : sequence of 2 floats
        The designer's guess of (p5, p7); the paper's is (0.6, 1.8).
    theta_true : sequence of 2 floats or None
        The true (p5, p7) used in simulation; the paper's values (1.1, 2.35).
    theta_box : Box or ((lo5, lo7), (hi5, hi7))
        Where the true (p5, p7) may lie: ±(50–100) % around the guess, covering the truth.
    position_limit : float
        |q1|, |q2| ≤ this [rad]. The paper gives no X; ±π/2 is a typical joint range and
        three times the reference amplitude of 0.5 rad.
    velocity_limit : float
        |q̇1|, |q̇2| ≤ this [rad/s]: four times the reference speed 0.25 rad/s. The model
        error z(x)(θ − θ0) grows with |q̇2|, so this choice scales W directly.
    torque_limit : float
        |τ1|, |τ2| ≤ this [N·m]; the paper's U = [−5, 5]².

    Returns
    -------
    Plant
    """
    if theta_box is not None and not isinstance(theta_box, Box):
        theta_box = Box(np.asarray(theta_box[0], float), np.asarray(theta_box[1], float))
    qv = np.array([position_limit, position_limit, velocity_limit, velocity_limit], float)
    return Plant.from_continuous(
        manipulator_rhs, nx=4, nu=2, Ts=Ts, ntheta=2,
        theta_nominal=np.asarray(theta_nominal, float),
        theta_true=None if theta_true is None else np.asarray(theta_true, float),
        theta_box=theta_box,
        X=Box(-qv, qv),
        U=Box(-torque_limit * np.ones(2), torque_limit * np.ones(2)),
        name="two_link_manipulator",
        state_names=("q1", "q2", "q1_dot", "q2_dot"),
        input_names=("tau1", "tau2"),
        theta_names=("p5", "p7"),
        state_units=("rad", "rad", "rad/s", "rad/s"),
        input_units=("N·m", "N·m"),
        # p5 multiplies q̇2 in the friction (N·m per rad/s), p7 multiplies tanh q̇2.
        theta_units=("N·m·s/rad", "N·m"),
    )
