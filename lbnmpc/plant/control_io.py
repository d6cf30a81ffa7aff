"""python-control systems as the pieces of a :class:`~lbnmpc.plant.model.Plant`.

Duck-typed (``control`` is not imported here): a ``StateSpace`` needs ``A``, ``B``,
``dt`` and its labels; a ``NonlinearIOSystem`` its ``updfcn``, ``nstates``, ``ninputs``,
``dt``, ``params`` and labels. :func:`from_statespace` and :func:`from_iosys` are
:class:`~lbnmpc.plant.model.Plant`'s classmethods of the same names (``cls`` is the class).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg


def _labels(sys: Any, attr: str, n: int) -> tuple[str, ...]:
    labels = tuple(str(s) for s in (getattr(sys, attr, None) or ()))
    return labels if len(labels) == n else ()


def _dt(sys: Any) -> float:
    """0 for continuous time, the sampling period otherwise (``dt=True``: unspecified)."""
    dt = getattr(sys, "dt", 0)
    if dt is None or dt is False or dt == 0:
        return 0.0
    if dt is True:
        raise ValueError("the system is discrete with an unspecified sampling period "
                         "(dt=True): give it one (control.sample_system, or dt=Ts)")
    return float(dt)


def _carry_labels(kwargs: dict[str, Any], parts: dict[str, Any], name: str) -> None:
    """The system's labels and name as the plant's, unless the caller gave them."""
    kwargs.setdefault("state_names", parts["state_names"])
    kwargs.setdefault("input_names", parts["input_names"])
    kwargs.setdefault("name", name)


def statespace_parts(sys: Any, Ts: float | None) -> dict[str, Any]:
    """``A_d``, ``B_d``, Ts and the names of a (continuous or discrete) state-space system.

    A continuous one is discretized exactly for piecewise-constant inputs (zero-order
    hold, ``expm`` of the block matrix) with the given ``Ts``; a discrete one keeps its
    own ``dt`` (``Ts``, when given, must agree).
    """
    try:
        A = np.atleast_2d(np.asarray(sys.A, float))
        B = np.atleast_2d(np.asarray(sys.B, float))
    except AttributeError:
        raise TypeError(f"expected a state-space system with A and B (control.StateSpace), "
                        f"got {type(sys).__name__}") from None
    nx, nu = A.shape[0], B.shape[1]
    if A.shape != (nx, nx) or B.shape[0] != nx:
        raise ValueError(f"A must be square and B have as many rows, got {A.shape}, "
                         f"{B.shape}")
    dt = _dt(sys)
    if dt == 0.0:
        if Ts is None or not Ts > 0:
            raise ValueError("a continuous-time system needs Ts > 0 (the sampling period "
                             "of the discretization)")
        M = np.zeros((nx + nu, nx + nu))
        M[:nx, :nx], M[:nx, nx:] = A, B
        E = scipy.linalg.expm(M * float(Ts))
        A, B = E[:nx, :nx], E[:nx, nx:]
        dt = float(Ts)
    elif Ts is not None and not np.isclose(Ts, dt, rtol=1e-12, atol=0.0):
        raise ValueError(f"Ts = {Ts!r} disagrees with the discrete system's dt = {dt!r}")
    return {"A": A, "B": B, "Ts": dt, "nx": nx, "nu": nu,
            "state_names": _labels(sys, "state_labels", nx),
            "input_names": _labels(sys, "input_labels", nu)}


def iosys_parts(sys: Any, theta: Sequence[str] = (),
                params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The update function of a ``NonlinearIOSystem`` as ``fn(x, u, θ)``, with the named
    entries of its ``params`` made the uncertain parameters θ (their values θ0).

    Returns ``fn``, ``nx``, ``nu``, ``dt`` (0: continuous, ``fn`` is ``dx/dt``),
    ``theta_nominal`` and the names.
    """
    upd: Callable[..., Any] | None = getattr(sys, "updfcn", None)
    if upd is None or not hasattr(sys, "nstates"):
        raise TypeError(f"expected a control.NonlinearIOSystem, got {type(sys).__name__}")
    nx, nu = int(sys.nstates), int(sys.ninputs)
    base = dict(getattr(sys, "params", None) or {})
    base.update(params or {})
    theta = tuple(theta)
    missing = [t for t in theta if t not in base]
    if missing:
        raise ValueError(f"theta names {missing} are not among the system's params "
                         f"{sorted(base)}: give their nominal values in params=")
    theta0 = np.array([float(base[t]) for t in theta])

    def fn(x, u, th):
        p = dict(base)
        for i, t in enumerate(theta):
            p[t] = th[i]
        out = upd(0.0, x, u, p)
        return list(out) if isinstance(out, np.ndarray) else out

    return {"fn": fn, "nx": nx, "nu": nu, "dt": _dt(sys), "theta_nominal": theta0,
            "theta_names": theta, "state_names": _labels(sys, "state_labels", nx),
            "input_names": _labels(sys, "input_labels", nu)}


def from_statespace(cls: Any, sys: Any, *, Ts: float | None = None, **kwargs: Any) -> Any:
    """A plant from a python-control ``StateSpace`` (``x+ = A x + B u``; no θ).

    A continuous-time system is discretized exactly for piecewise-constant inputs
    (zero-order hold) with ``Ts``; a discrete one keeps its ``dt``. The state and
    input labels become ``state_names``/``input_names`` (unless given). The
    equilibrium is the origin unless ``x_e``, ``u_e`` are given. Round trip:
    ``linearize(plant, as_statespace=True)`` gives the same A and B back.

    Parameters
    ----------
    sys : control.StateSpace
    Ts : float, optional
        Sampling period (needed for a continuous-time system).
    **kwargs
        The remaining :class:`~lbnmpc.plant.model.Plant` attributes (X, U, name, ...).

    Returns
    -------
    Plant

    Raises
    ------
    TypeError, ValueError
        Not a state-space system; a continuous one without ``Ts``; a discrete one
        whose ``dt`` disagrees with ``Ts``.

    Examples
    --------
    >>> import control
    >>> from lbnmpc import Plant
    >>> sys = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], 0,
    ...                  states=["q", "q_dot"], inputs=["u"])
    >>> p = Plant.from_statespace(sys, Ts=0.1, X=([-1, -1], [1, 1]), U=([-1], [1]))
    >>> p.state_names, round(float(p.step([0.0, 1.0], [0.0])[0]), 6)
    (('q', 'q_dot'), 0.1)
    """
    parts = statespace_parts(sys, Ts)
    A, B = ca.DM(parts["A"]), ca.DM(parts["B"])
    _carry_labels(kwargs, parts, "statespace")
    kwargs.setdefault("x_e", np.zeros(parts["nx"]))
    kwargs.setdefault("u_e", np.zeros(parts["nu"]))
    return cls.from_discrete(lambda x, u: ca.mtimes(A, x) + ca.mtimes(B, u),
                             parts["nx"], parts["nu"], Ts=parts["Ts"], **kwargs)

def from_iosys(cls: Any, sys: Any, *, Ts: float | None = None, theta: tuple[str, ...] = (),
               params: dict[str, Any] | None = None, **kwargs: Any) -> Any:
    """A plant from a python-control ``NonlinearIOSystem`` (its ``updfcn``).

    Continuous time (``dt = 0``): ``updfcn`` is ``dx/dt`` and the model its Euler step
    with ``Ts`` (:meth:`~lbnmpc.plant.model.Plant.from_continuous`); discrete:
    ``updfcn`` is the step (its own ``dt``). ``updfcn`` is called once on CasADi
    symbols (numpy functions such as ``np.sin`` work on them). The entries of
    ``params`` named in ``theta`` become the uncertain parameters (nominal θ0 = their
    values; the dynamics must be affine in them); the rest stay fixed. Labels carry
    over as in :func:`from_statespace`.

    Parameters
    ----------
    sys : control.NonlinearIOSystem
    Ts : float, optional
        Sampling period (needed for a continuous-time system).
    theta : tuple of str
        Names of ``params`` entries that are uncertain.
    params : dict, optional
        Overrides of the system's ``params``.
    **kwargs
        The remaining :class:`~lbnmpc.plant.model.Plant` attributes (theta_box, X, U, x_e,
        u_e, ...).

    Returns
    -------
    Plant

    Raises
    ------
    TypeError, ValueError
        Not an I/O system; a continuous one without ``Ts``; a ``theta`` name not in
        the params; dynamics not affine in θ.

    Examples
    --------
    >>> import control, numpy as np
    >>> from lbnmpc import Plant
    >>> def upd(t, x, u, params):
    ...     return [x[1], -params["g"] * np.sin(x[0]) + u[0]]
    >>> sys = control.nlsys(upd, None, states=["q", "q_dot"], inputs=["u"],
    ...                     params={"g": 9.81})
    >>> p = Plant.from_iosys(sys, Ts=0.05, theta=("g",), theta_box=([9.0], [10.5]),
    ...                      X=([-1, -3], [1, 3]), U=([-5], [5]))
    >>> p.ntheta, p.theta_names, p.theta_nominal.tolist()
    (1, ('g',), [9.81])
    """
    parts = iosys_parts(sys, theta, params)
    _carry_labels(kwargs, parts, str(getattr(sys, "name", "") or "iosys"))
    nth = len(parts["theta_names"])
    if nth:
        kwargs.setdefault("theta_names", parts["theta_names"])
        kwargs.setdefault("theta_nominal", parts["theta_nominal"])
    fn = parts["fn"]
    if parts["dt"] == 0.0:
        if Ts is None:
            raise ValueError("a continuous-time system needs Ts > 0 (the sampling "
                             "period of the model's Euler step)")
        return cls.from_continuous(lambda x, u, th: fn(x, u, th), parts["nx"],
                                   parts["nu"], Ts, nth, **kwargs)
    if Ts is not None and not np.isclose(Ts, parts["dt"], rtol=1e-12, atol=0.0):
        raise ValueError(f"Ts = {Ts!r} disagrees with the discrete system's dt = "
                         f"{parts['dt']!r}")
    return cls.from_discrete(lambda x, u, th: fn(x, u, th), parts["nx"], parts["nu"],
                             nth, Ts=parts["dt"], **kwargs)
