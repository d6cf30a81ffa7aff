"""The constructors of :class:`~lbnmpc.plant.model.Plant` from the user's dynamics:
continuous time (Euler) and discrete time, optionally at the equilibrium
:func:`lbnmpc.trim` finds (bound as classmethods of ``Plant``)."""

from __future__ import annotations

import contextvars
from collections.abc import Callable
from typing import Any, Literal

import casadi as ca

from .._validate import positive
from .affine import call_user, check_sizes, split_affine

#: Set while a plant is built only to be trimmed (``trim=`` of the constructors): its
#: x_e/u_e are a guess, replaced by the trim before the plant is returned.
TRIMMING: contextvars.ContextVar[bool] = contextvars.ContextVar("TRIMMING", default=False)


def from_continuous(cls: Any, rhs: Callable[..., Any], nx: int, nu: int, Ts: float,
                    ntheta: int = 0, *, method: Literal["euler"] = "euler",
                    trim: dict[str, Any] | None = None, **kwargs: Any) -> Any:
    """Build a plant from continuous-time dynamics ``dx/dt = rhs(x, u[, theta])``.

    The model is the explicit Euler step ``x + Ts rhs(x, u, θ)`` (the paper's eq. 49),
    which keeps the θ-affine form; simulate the true plant more accurately with
    :meth:`Plant.simulate_step <lbnmpc.plant.model.Plant.simulate_step>` (``integrator="rk4"``),
    the difference then being model error.

    Parameters
    ----------
    rhs : callable
        ``rhs(x, u)`` or ``rhs(x, u, theta)`` on CasADi SX symbols, returning the
        time derivative (an expression or a list of them), affine in ``theta``.
    nx, nu, ntheta : int
        Dimensions.
    Ts : float
        Sampling period, > 0.
    method : {"euler"}
        Discretization of the model. Only Euler preserves affinity in θ.
    trim : dict, optional
        Keyword arguments of :func:`lbnmpc.trim` (``x={"T": 350.0}``, ``u=...``,
        ``x_guess=...``): the plant's equilibrium is found by trim instead of given, so
        a plant whose equilibrium is not known in closed form can be built at all.
    **kwargs
        The remaining :class:`~lbnmpc.plant.model.Plant` attributes (``theta_nominal``,
        ``X``, ``U``, ``constraints``, ...).

    Returns
    -------
    Plant

    Raises
    ------
    ValueError
        A non-positive Ts, bad sizes, a method other than Euler, ``rhs`` returning the
        wrong shape, a model not affine in θ, an equilibrium that is not one (or a path
        constraint not strictly met there), a failed trim.
    TypeError
        ``rhs`` returning something that is not CasADi expressions.

    Examples
    --------
    >>> from lbnmpc import Plant
    >>> p = Plant.from_continuous(lambda x, u: [x[1], u[0]], nx=2, nu=1, Ts=0.1)
    >>> p.step([0.0, 1.0], [2.0]).tolist()
    [0.1, 1.2]
    """
    Ts = positive(Ts, "Ts")
    check_sizes(nx, nu, ntheta)
    if method != "euler":
        raise ValueError(f"method must be 'euler' (the only θ-affine scheme), got {method!r}")
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    th = ca.SX.sym("theta", ntheta)
    xdot = call_user(rhs, x, u, th, ntheta, "rhs")
    if xdot.shape != (nx, 1):
        raise ValueError(f"rhs must return {nx} derivatives, got shape {xdot.shape}")
    rhs_fn = ca.Function("rhs", [x, u, th], [xdot], ["x", "u", "theta"], ["xdot"])
    f0, z = split_affine(x + Ts * xdot, x, u, th, "rhs")
    return _build(cls, trim, nx=nx, nu=nu, ntheta=ntheta, Ts=Ts, f0=f0, z=z, rhs=rhs_fn,
                  discretization="euler", **kwargs)

def from_discrete(cls: Any, step: Callable[..., Any], nx: int, nu: int, ntheta: int = 0, *,
                  Ts: float | None = None, trim: dict[str, Any] | None = None,
                  **kwargs: Any) -> Any:
    """Build a plant from a discrete-time step ``x+ = step(x, u[, theta])``.

    Parameters
    ----------
    step : callable
        ``step(x, u[, theta])`` on CasADi symbols: the next state, affine in ``theta``.
    nx, nu, ntheta : int
        Dimensions.
    Ts, trim, **kwargs
        As in :func:`from_continuous` (``Ts`` optional here).

    Returns
    -------
    Plant

    Raises
    ------
    ValueError
        Bad sizes, ``step`` returning the wrong shape, a model not affine in θ, an
        equilibrium that is not one, a failed trim.
    TypeError
        ``step`` returning something that is not CasADi expressions.

    Examples
    --------
    >>> from lbnmpc import Plant
    >>> p = Plant.from_discrete(lambda x, u, th: [x[0] + th[0] * u[0]], nx=1, nu=1,
    ...                         ntheta=1, theta_nominal=[0.5])
    >>> p.step([1.0], [2.0]).tolist()
    [2.0]
    """
    check_sizes(nx, nu, ntheta)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    th = ca.SX.sym("theta", ntheta)
    nxt = call_user(step, x, u, th, ntheta, "step")
    if nxt.shape != (nx, 1):
        raise ValueError(f"step must return {nx} next states, got shape {nxt.shape}")
    f0, z = split_affine(nxt, x, u, th, "step")
    return _build(cls, trim, nx=nx, nu=nu, ntheta=ntheta, Ts=Ts, f0=f0, z=z,
                  discretization="exact", **kwargs)


def _build(cls: Any, trim: dict[str, Any] | None, **kwargs: Any) -> Any:
    """``cls(**kwargs)``, or, with ``trim``, the plant at the equilibrium trim finds."""
    if trim is None:
        return cls(**kwargs)
    from .equilibrium import trim as _trim

    token = TRIMMING.set(True)
    try:
        rough = cls(**kwargs)
    finally:
        TRIMMING.reset(token)
    t = _trim(rough, **trim)
    return rough.replace(x_e=t.x, u_e=t.u)


__all__ = ["TRIMMING", "from_continuous", "from_discrete"]
