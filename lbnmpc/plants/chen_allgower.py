"""The benchmark of Chen & Allgöwer (1998), with its parameter μ uncertain.

``ẋ1 = x2 + u (μ + (1 − μ) x1)``, ``ẋ2 = x1 + u (μ − 4 (1 − μ) x2)``: unstable at the
origin, bilinear in (x, u), and affine in μ. The quasi-infinite-horizon paper uses
μ = 0.5, |u| ≤ 2, Q = 0.5 I, R = 1 and finds κ = 0.95, α ≈ 0.7 — a known answer for
the continuous-time terminal design.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import Plant
from ..sets import Box


def chen_allgower_rhs(x, u, theta):
    """``dx/dt`` with ``theta = (μ,)``."""
    mu = theta[0]
    return ca.vertcat(x[1] + u[0] * (mu + (1 - mu) * x[0]),
                      x[0] + u[0] * (mu - 4 * (1 - mu) * x[1]))


def chen_allgower(Ts: float = 0.1, theta_nominal: float = 0.5, *,
                  theta_true: float | None = 0.55, theta_box: tuple[float, float] = (0.4, 0.6),
                  state_limit: float = 2.0, input_limit: float = 2.0) -> Plant:
    """The Chen–Allgöwer plant, Euler-discretized with ``Ts`` (their δ = 0.1 s).

    Parameters
    ----------
    Ts : float
        Sampling period [s].
    theta_nominal, theta_true : float
        Nominal and true μ.
    theta_box : (float, float)
        Interval of μ.
    state_limit, input_limit : float
        Box limits |x_i| ≤ state_limit and |u| ≤ input_limit (theirs: |u| ≤ 2).

    Returns
    -------
    Plant
    """
    return Plant.from_continuous(
        chen_allgower_rhs, nx=2, nu=1, Ts=Ts, ntheta=1,
        theta_nominal=np.array([theta_nominal], float),
        theta_true=None if theta_true is None else np.array([theta_true], float),
        theta_box=Box(np.array([theta_box[0]]), np.array([theta_box[1]])),
        X=Box(-state_limit * np.ones(2), state_limit * np.ones(2)),
        U=Box(np.array([-input_limit]), np.array([input_limit])),
        name="chen_allgower",
        # A unitless benchmark: no state_units / input_units / theta_units.
        state_names=("x1", "x2"), input_names=("u1",), theta_names=("mu",),
    )
