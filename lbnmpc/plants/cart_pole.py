"""An underactuated cart-pole balanced upright, with unknown cart friction.

Cart of mass M on a rail, a point mass m on a massless rod of length l, the angle φ
measured from upright, force F on the cart, viscous rail friction b (unknown). Lagrange's
equations give ``(M + m sin²φ) p̈ = F − b ṗ + m l φ̇² sin φ − m g sin φ cos φ`` and
``l φ̈ = g sin φ − p̈ cos φ``: one input for two degrees of freedom, and the upright
equilibrium is open-loop unstable (pole ``sqrt(g (M + m) / (M l))`` = 6.8 rad/s with the
defaults). Both accelerations are affine in b, as the toolkit needs. The cart position
is a family of equilibria (any p with the pole up): the equilibrium is fixed at p = 0.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import PathConstraints, Plant
from ..sets import Box


def cart_pole(Ts: float = 0.02, theta_nominal: float = 0.1, *, theta_true: float | None = 0.2,
              theta_box: tuple[float, float] = (0.0, 0.3), cart_mass: float = 0.5,
              pole_mass: float = 0.2, pole_length: float = 0.3,
              position_limit: float = 1.0, angle_limit: float = 0.3,
              speed_limit: float = 1.5, rate_limit: float = 2.0, force_limit: float = 5.0,
              load_limit: float | None = None) -> Plant:
    """The cart-pole, Euler-discretized with ``Ts``; θ = (b,) the rail friction.

    States ``(p, phi, p_dot, phi_dot)`` [m, rad, m/s, rad/s], input the force ``F`` [N],
    parameter ``b`` [N·s/m].

    Parameters
    ----------
    Ts : float
        Sampling period [s]; 0.02 s puts Ts times the unstable pole at 0.14, so the Euler
        model stays close to the continuous dynamics (50 Hz is ordinary for this rig).
    theta_nominal, theta_true : float
        Nominal and true friction b [N·s/m]: a lab cart's 0.1–0.2.
    theta_box : (float, float)
        Where b may lie: from frictionless to three times the guess.
    cart_mass, pole_mass, pole_length : float
        M [kg], m [kg], l [m]: a bench-top rig.
    position_limit : float
        |p| <= this [m]: the rail.
    angle_limit : float
        |phi| <= this [rad] (17°): the region where the linearization is a fair model
        and the pole can still be caught with the force limit.
    speed_limit, rate_limit : float
        |p_dot| [m/s], |phi_dot| [rad/s] bounds of the region the loop visits (W and
        the remainder grow with them).
    force_limit : float
        |F| <= this [N]: about 1.4 g of the whole rig's weight.
    load_limit : float, optional
        |p + l sin φ| <= this [m]: the load's horizontal position inside a track (or a
        wall on either side), a nonlinear path constraint (rows ``load_right``,
        ``load_left``; :class:`~lbnmpc.plant.path.PathConstraints`). Default: none.

    Returns
    -------
    Plant

    Raises
    ------
    ValueError
        A ``load_limit`` that is not positive.

    Examples
    --------
    >>> p = cart_pole(load_limit=0.5)
    >>> p.nx, p.constraints.names
    (4, ('load_right', 'load_left'))
    >>> p.constraints.evaluate([0.2, 0.1, 0.0, 0.0], [0.0]).round(4).tolist()
    [-0.27, -0.73]
    """
    M, m, ln, g = float(cart_mass), float(pole_mass), float(pole_length), 9.81

    def rhs(x, u, th):
        s, c = ca.sin(x[1]), ca.cos(x[1])
        pdd = (u[0] - th[0] * x[2] + m * ln * x[3] ** 2 * s - m * g * s * c) / (M + m * s ** 2)
        phidd = (g * s - c * pdd) / ln
        return ca.vertcat(x[2], x[3], pdd, phidd)

    constraints = None
    if load_limit is not None:
        L = float(load_limit)
        if not L > 0:
            raise ValueError(f"load_limit must be > 0 (a half-width in m), got {load_limit!r}")

        def load(x, u):
            pos = x[0] + ln * ca.sin(x[1])
            return [pos - L, -pos - L]

        constraints = PathConstraints.from_callable(load, 4, 1,
                                                    names=("load_right", "load_left"))
    lim = np.array([position_limit, angle_limit, speed_limit, rate_limit], float)
    return Plant.from_continuous(
        rhs, nx=4, nu=1, Ts=Ts, ntheta=1, theta_nominal=np.array([theta_nominal], float),
        theta_true=None if theta_true is None else np.array([theta_true], float),
        theta_box=Box(np.array([theta_box[0]], float), np.array([theta_box[1]], float)),
        X=Box(-lim, lim), U=Box(np.array([-force_limit]), np.array([force_limit])),
        name="cart_pole", state_names=("p", "phi", "p_dot", "phi_dot"),
        input_names=("F",), theta_names=("b",), state_units=("m", "rad", "m/s", "rad/s"),
        input_units=("N",), theta_units=("N·s/m",), constraints=constraints)
