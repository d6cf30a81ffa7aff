"""The user's dynamics, read as ``f0(x, u) + z(x, u) θ``.

:meth:`Plant.from_continuous <lbnmpc.plant.model.Plant.from_continuous>` and
:meth:`~lbnmpc.plant.model.Plant.from_discrete` call the user's function on CasADi symbols
(:func:`call_user`, with ``np.sin`` on a symbol meaning ``casadi.sin`` for the call) and
split the result into the part without θ and the regressor ``z = ∂f/∂θ``
(:func:`split_affine`), rejecting a model that is not affine in θ — by AD, and numerically
at test points for branches AD reads as piecewise constant.
"""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Callable, Iterator
from typing import Any

import casadi as ca
import numpy as np


def check_sizes(nx: Any, nu: Any, ntheta: Any) -> None:
    """Reject bad dimensions before any CasADi symbol is made from them.

    Parameters
    ----------
    nx, nu, ntheta : int
        The dimensions (``nx, nu >= 1``, ``ntheta >= 0``).

    Raises
    ------
    ValueError
        If a dimension is not an integer in its range.
    """
    for name, v, low in (("nx", nx, 1), ("nu", nu, 1), ("ntheta", ntheta, 0)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")


@contextlib.contextmanager
def _casadi_aware_numpy() -> Iterator[None]:
    """Let a user's ``np.sin(x[0])`` on CasADi symbols mean ``casadi.sin`` while it runs.

    CasADi >= 3.8 warns about its legacy numpy dispatch (issue #2959) and offers an opt-in
    mode; it is a process-wide option, so it is set for the call only and restored.
    """
    opts = ca.GlobalOptions
    if not (hasattr(opts, "setNumpyMode") and hasattr(opts, "getNumpyMode")):
        yield
        return
    old = opts.getNumpyMode()
    opts.setNumpyMode(1)
    try:
        yield
    finally:
        opts.setNumpyMode(old)


def call_user(fn: Callable[..., Any], x, u, theta, ntheta: int, what: str):
    """Call ``fn(x, u)`` or ``fn(x, u, theta)`` depending on its signature, on CasADi
    symbols, as one SX column (``what`` names ``fn`` in the messages).

    Parameters
    ----------
    fn : callable
        The user's ``fn(x, u)`` or ``fn(x, u, theta)``.
    x, u, theta : casadi.SX
        The symbols.
    ntheta : int
        Number of parameters (``fn(x, u)`` is allowed only for 0).
    what : str
        ``fn``'s name in error messages.

    Returns
    -------
    casadi.SX
        The result as one column.

    Raises
    ------
    TypeError
        If ``fn`` takes ``(x, u)`` although ``ntheta > 0``, or returns no expression.
    """
    try:
        n_args = len(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        n_args = 3 if ntheta else 2
    if n_args < 3 and ntheta:
        raise TypeError(f"{what} takes (x, u) but ntheta={ntheta}: it must take (x, u, theta)")
    with _casadi_aware_numpy():
        out = fn(x, u, theta) if n_args >= 3 else fn(x, u)
    if isinstance(out, list | tuple):
        out = ca.vertcat(*out)
    try:
        out = ca.SX(out)
    except NotImplementedError as exc:
        raise TypeError(f"{what} must return a CasADi expression or a list of them") from exc
    return out


def split_affine(expr: ca.SX, x: ca.SX, u: ca.SX, th: ca.SX, what: str
                  ) -> tuple[ca.Function, ca.Function]:
    """Split ``expr(x, u, θ)`` into ``f0(x, u)`` and ``z(x, u)``; reject non-affine θ.

    Parameters
    ----------
    expr : casadi.SX
        The expression.
    x, u, th : casadi.SX
        Its symbols.
    what : str
        The expression's name in error messages.

    Returns
    -------
    f0, z : casadi.Function
        ``f0(x, u)`` and ``z(x, u)``.

    Raises
    ------
    ValueError
        If ``expr`` is not affine in ``th``.
    """
    nx = x.shape[0]
    p = th.shape[0]
    if p == 0:
        z = ca.SX(nx, 0)
        f0 = expr
    else:
        z = ca.jacobian(expr, th)
        if ca.depends_on(z, th):
            deps = [j for j in range(p) if ca.depends_on(z, th[j])]
            raise ValueError(
                f"{what} is not affine in theta: ∂/∂theta still depends on theta"
                f"{deps}; write the model as f0(x, u) + z(x, u) theta (e.g. use 1/m as the "
                f"parameter instead of m)")
        f0 = ca.substitute(expr, th, ca.SX.zeros(p))
        # AD sees through if_else/sign branches as piecewise constant; compare numerically
        # too, so a model whose θ-dependence switches is caught.
        full = ca.Function("full", [x, u, th], [expr])
        split = ca.Function("split", [x, u, th], [f0 + ca.mtimes(z, th)])
        rng = np.random.default_rng(12345)
        for _ in range(8):
            args = (rng.uniform(-1, 1, nx), rng.uniform(-1, 1, u.shape[0]),
                    rng.normal(0, 3, p))
            a, b = np.asarray(full(*args)).ravel(), np.asarray(split(*args)).ravel()
            if np.all(np.isfinite(a)) and not np.allclose(a, b, rtol=1e-9, atol=1e-9):
                raise ValueError(f"{what} is not affine in theta: f0 + z theta differs from "
                                 f"the model by {np.abs(a - b).max():.3g} at a test point "
                                 "(a branch on theta, e.g. if_else or sign?)")
    return (ca.Function("f0", [x, u], [f0], ["x", "u"], ["x_next"]),
            ca.Function("z", [x, u], [z], ["x", "u"], ["z"]))


__all__ = ["call_user", "check_sizes", "split_affine"]
