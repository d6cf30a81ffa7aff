"""Jacobian linearization of the nominal model at the equilibrium (paper eq. (7)), and
the python-control interop of the terminal functions (``control.StateSpace`` in, out)."""

from __future__ import annotations

from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..plant.model import Time


def check_time(time: str) -> str:
    """Validate the ``time`` argument shared by the terminal-design functions."""
    if time not in ("discrete", "continuous"):
        raise ValueError(f"time must be 'discrete' or 'continuous', got {time!r}")
    return time


def statespace_time(sys: control.StateSpace) -> str | None:
    """The time base of a ``control.StateSpace``: ``"continuous"`` for ``dt = 0``,
    ``"discrete"`` for ``dt > 0`` or ``dt = True``, None for an unspecified ``dt``."""
    dt = sys.dt
    if dt is None:
        return None
    if dt is True:
        return "discrete"
    return "continuous" if float(dt) == 0 else "discrete"


def unpack_system(A: Any, B: Any, rest: tuple[Any, ...], time: str | None,
                  names: tuple[str, ...] = ()) -> tuple[Any, Any, tuple[Any, ...], str]:
    """``(A, B, rest, time)`` of a terminal function called with arrays or a StateSpace.

    With arrays, ``time`` defaults to ``"discrete"``. With a ``control.StateSpace`` in
    place of ``A`` (and no ``B``), its ``A``, ``B`` are used and its ``dt`` sets the time
    base; the caller's positional arguments after it moved one slot to the left (as in
    ``control.lqr(sys, Q, R)``), so they are shifted back here.

    Parameters
    ----------
    A, B
        The first two arguments as the caller passed them.
    rest : tuple
        The following positional-or-keyword arguments (e.g. ``(Q, R)``), in order.
    time : {"discrete", "continuous"} or None
        The caller's ``time``; None: from the StateSpace, else discrete.
    names : tuple of str
        Names of ``rest`` (for the error message).

    Raises
    ------
    ValueError
        ``time`` contradicts the StateSpace's ``dt`` (e.g. ``time="discrete"`` with
        ``dt = 0``).
    TypeError
        More positional arguments after a StateSpace than the function takes.
    """
    if not isinstance(A, control.StateSpace):
        return A, B, rest, check_time("discrete" if time is None else time)
    sys = A
    if B is not None:
        if rest and rest[-1] is not None:
            raise TypeError(f"with a control.StateSpace in place of A, B, pass "
                            f"{', '.join(names)} positionally after it, or all by keyword; "
                            f"one positional argument too many was given")
        rest = (B, *rest[:-1]) if rest else ()
    sys_time = statespace_time(sys)
    if time is not None:
        check_time(time)
        if sys_time is not None and time != sys_time:
            raise ValueError(f"time={time!r} contradicts the StateSpace's dt = {sys.dt!r} "
                             f"(dt = 0 is continuous, dt > 0 discrete); drop time= or pass "
                             f"the matching system")
    return (np.asarray(sys.A, float), np.asarray(sys.B, float), rest,
            time or sys_time or "discrete")


def require(values: tuple[Any, ...], names: tuple[str, ...]) -> None:
    """Raise a TypeError naming the first of ``names`` whose value is None."""
    for v, n in zip(values, names, strict=True):
        if v is None:
            raise TypeError(f"missing argument {n}")


def linearize(plant, x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
              theta: ArrayLike | None = None, time: Time = "discrete", *,
              as_statespace: bool = False
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | control.StateSpace:
    """Jacobians ``A = ∂f/∂x``, ``B = ∂f/∂u`` at ``(x_e, u_e)``, eq. (7).

    Computed by CasADi algorithmic differentiation (exact to rounding), never by finite
    differences.

    Parameters
    ----------
    plant : Plant
        The model to linearize.
    x_e, u_e : array_like, optional
        Linearization point; defaults to the plant's equilibrium.
    theta : array_like, optional
        Parameters; defaults to the nominal guess θ0 (the model that carries the
        guarantees). Pass ``plant.theta_true`` to reproduce the paper's printed A, B.
    time : {"discrete", "continuous"}
        ``"discrete"``: Jacobians of the sampled model ``x+ = f(x, u)``.
        ``"continuous"``: Jacobians of ``dx/dt = rhs(x, u, θ)`` (plants built with
        ``Plant.from_continuous`` only).
    as_statespace : bool
        Return a ``control.StateSpace`` ``(A, B, I, 0)`` of the deviation
        ``(x − x_e, u − u_e)`` instead, with ``dt = plant.Ts`` in discrete time
        (``True`` when the plant has no Ts) and ``dt = 0`` in continuous time, and the
        plant's state and input names as labels. Every terminal function taking
        ``A, B`` accepts it in their place.

    Returns
    -------
    A : ndarray, shape (nx, nx)
    B : ndarray, shape (nx, nu)
        or, with ``as_statespace=True``, one ``control.StateSpace``.

    Examples
    --------
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.terminal import linearize
    >>> A, B = linearize(pendulum())               # by CasADi AD at (x_e, u_e), eq. (7)
    >>> A.shape, B.shape
    ((2, 2), (2, 1))
    """
    A, B = plant.jacobians(x_e, u_e, theta, time=time)
    if not as_statespace:
        return A, B
    nx, nu = B.shape
    dt: float | bool = (0 if time == "continuous"
                        else (True if plant.Ts is None else float(plant.Ts)))
    labels: dict[str, Any] = {}
    sn, un = tuple(plant.state_names), tuple(plant.input_names)
    # python-control wants unique labels; keep its defaults when the plant's are not.
    if len(sn) == nx and len(set(sn)) == nx:
        labels["states"] = labels["outputs"] = list(sn)
    if len(un) == nu and len(set(un)) == nu:
        labels["inputs"] = list(un)
    return control.ss(A, B, np.eye(nx), np.zeros((nx, nu)), dt=dt, name=plant.name,
                      **labels)
