"""A chain of ``m`` coupled pendula with unknown damping per link: a plant of any size.

``q̈_i = −(g/l) sin q_i − θ_i q̇_i + c (q_{i−1} − 2 q_i + q_{i+1}) + u_i`` with free ends
(``q_0 = q_1``, ``q_{m+1} = q_m``): nx = 2m, nu = m, ntheta = m. Affine in θ, nonlinear
through the sines, and the springs couple every link with its neighbours, so the
condensed Jacobians are dense while the stage structure stays banded — the scale test
of the online solvers (``benchmarks/bench_scale.py``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import Plant
from ..sets import Box


def pendulum_chain(m: int, Ts: float = 0.05, *, coupling: float = 2.0,
                   theta_nominal: float = 0.35, theta_true: float = 0.5,
                   theta_box: tuple[float, float] = (0.1, 0.6), angle_limit: float = 1.0,
                   rate_limit: float = 3.0, input_limit: float = 10.0,
                   g_over_l: float = 9.81) -> Plant:
    """The chain of ``m`` pendula, Euler-discretized with ``Ts``.

    States ``(q_1, …, q_m, q̇_1, …, q̇_m)`` [rad, rad/s], inputs ``u_i`` [rad/s²],
    parameters the dampings ``θ_i`` [1/s].

    Parameters
    ----------
    m : int
        Number of links (>= 1).
    Ts : float
        Sampling period [s].
    coupling : float
        Spring constant per inertia between neighbours ``c`` [1/s²].
    theta_nominal, theta_true : float
        Nominal and true damping of every link [1/s].
    theta_box : (float, float)
        Interval of each θ_i.
    angle_limit, rate_limit, input_limit : float
        ``|q_i| <= angle_limit`` [rad], ``|q̇_i| <= rate_limit`` [rad/s],
        ``|u_i| <= input_limit`` [rad/s²].
    g_over_l : float
        ``g / l`` [1/s²].

    Returns
    -------
    Plant

    Raises
    ------
    ValueError
        If ``m`` is not an integer >= 1.
    """
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise ValueError(f"m must be an integer >= 1, got {m!r}")
    m = int(m)

    def rhs(x, u, th):
        q, dq = x[:m], x[m:]
        acc = []
        for i in range(m):
            left = q[i - 1] if i > 0 else q[i]
            right = q[i + 1] if i < m - 1 else q[i]
            acc.append(-g_over_l * ca.sin(q[i]) - th[i] * dq[i]
                       + coupling * (left - 2 * q[i] + right) + u[i])
        return ca.vertcat(dq, *acc)

    ones = np.ones(m)
    lim = np.concatenate([angle_limit * ones, rate_limit * ones])
    return Plant.from_continuous(
        rhs, nx=2 * m, nu=m, Ts=Ts, ntheta=m, theta_nominal=theta_nominal * ones,
        theta_true=theta_true * ones,
        theta_box=Box(theta_box[0] * ones, theta_box[1] * ones),
        X=Box(-lim, lim), U=Box(-input_limit * ones, input_limit * ones),
        name=f"pendulum_chain_{m}",
        state_names=tuple(f"q{i + 1}" for i in range(m)) + tuple(
            f"q{i + 1}_dot" for i in range(m)),
        input_names=tuple(f"u{i + 1}" for i in range(m)),
        theta_names=tuple(f"damping{i + 1}" for i in range(m)),
        state_units=("rad",) * m + ("rad/s",) * m, input_units=("rad/s²",) * m,
        theta_units=("1/s",) * m)
