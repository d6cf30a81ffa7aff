"""python-control systems as the pieces of a :class:`~lbnmpc.plant.model.Plant`.

Duck-typed (``control`` is not imported here): a ``StateSpace`` needs ``A``, ``B``,
``dt`` and its labels; a ``NonlinearIOSystem`` its ``updfcn``, ``nstates``, ``ninputs``,
``dt``, ``params`` and labels. :meth:`Plant.from_statespace` and
:meth:`Plant.from_iosys` use them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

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
