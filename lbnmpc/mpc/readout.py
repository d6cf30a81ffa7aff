"""The controller's checks of a solution and the plan read from it, as one compiled call.

After each solve the controller judges the solution — its residual against the NLP's
bounds and rows (:func:`~lbnmpc.mpc.warmstart.violation`, the reference implementation),
the largest slack and state slack — and reads the plan from it: the inputs clipped to
their bounds, both predicted trajectories and the tracking cost. In numpy those are about
fifteen small calls; :class:`Readout` is one SX function of ``(w, g, the bounds, x, f)``,
generated as C with the controller's other helpers (``jit``). The bounds are inputs,
read from the :class:`~lbnmpc.mpc.builder.BuiltNLP` at every call, so bounds edited in
place reach the check as they reach the solver.

The residual is exact in floating point, as the numpy one: a NaN anywhere (solution or
bounds) or a ``+inf`` difference makes it ``inf`` (C's ``fmax`` skips NaN, so the test is
a count of the differences below ``+inf``, not a maximum).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
from numpy.typing import NDArray

from .builder import BuiltNLP
from .solvers import Buffered
from .solvers.compile import jit_options, sx


def residual(w: Any, g: Any, lbx: Any, ubx: Any, lbg: Any, ubg: Any) -> Any:
    """:func:`~lbnmpc.mpc.warmstart.violation` as a CasADi expression (SX or MX).

    ``max(0, max(g − ubg, lbg − g, w − ubx, lbx − w))``, and ``inf`` when any difference
    is NaN or ``+inf``.

    Parameters
    ----------
    w, g, lbx, ubx, lbg, ubg : casadi.SX or casadi.MX
        The point, its rows and their bounds.

    Returns
    -------
    casadi.SX or casadi.MX

    Examples
    --------
    >>> import casadi as ca, numpy as np
    >>> w, g, lx, ux, lg, ug = (ca.SX.sym(n) for n in ("w", "g", "lx", "ux", "lg", "ug"))
    >>> f = ca.Function("r", [w, g, lx, ux, lg, ug], [residual(w, g, lx, ux, lg, ug)])
    >>> float(f(0.5, 2.0, 0, 1, -ca.inf, 1.5)), float(f(np.nan, 0, 0, 1, 0, 1))
    (0.5, inf)
    """
    d = ca.vertcat(g - ubg, lbg - g, w - ubx, lbx - w, -ca.inf)
    below = ca.sum1(d < ca.inf)  # NaN < inf and inf < inf are false
    return ca.if_else(below == d.numel(), ca.fmax(ca.mmax(d), 0), ca.inf)


class Readout:
    """The residual, the slacks and the plan of a solution, in one buffered call.

    Parameters
    ----------
    built : BuiltNLP
        The main NLP (its layout and the bounds' sizes).
    nx : int
        The state dimension (the trajectories' rows).
    X0_H, X0_h : ndarray or None
        The tightened first state set ``{x : H x ≤ h}`` whose excess :meth:`__call__`
        reports (None: no such check).
    jit : bool
        Generate the function as C (:func:`~lbnmpc.mpc.solvers.compile.sx`, cached on
        disk; interpreted on a failed build).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design
    >>> from lbnmpc.plants import pendulum
    >>> b = LBNMPC(design(pendulum(), np.eye(2), 0.1, 5, verification=False),
    ...            jit=False).built
    >>> ro = Readout(b, 2, None, None)
    >>> w = np.clip(np.zeros(b.n_w), b.lbx, b.ubx)
    >>> g = np.clip(np.zeros(b.lbg.size), b.lbg, b.ubg)
    >>> r = ro(w, g, 0.0, np.zeros(2), np.zeros(2))
    >>> r["violation"], r["U"].shape
    (0.0, (5, 1))
    """

    def __init__(self, built: BuiltNLP, nx: int, X0_H: NDArray | None,
                 X0_h: NDArray | None, jit: bool = False) -> None:
        n_w, n_g = built.n_w, int(built.lbg.size)
        w, g = ca.SX.sym("w", n_w), ca.SX.sym("g", n_g)
        lbx, ubx = ca.SX.sym("lbx", n_w), ca.SX.sym("ubx", n_w)
        lbg, ubg = ca.SX.sym("lbg", n_g), ca.SX.sym("ubg", n_g)
        x, f, xc = ca.SX.sym("x", nx), ca.SX.sym("f"), ca.SX.sym("x_check", nx)
        iu = built.idx_u.ravel().tolist()
        s = w[built.idx_s.tolist()]
        s_state = w[built.idx_s_state.tolist()]

        def traj(idx: NDArray | None) -> Any:
            return x if idx is None else ca.vertcat(x, w[idx.ravel().tolist()])

        out = ca.mmax(ca.mtimes(ca.DM(X0_H), xc) - ca.DM(X0_h)) if X0_H is not None \
            else ca.SX(-ca.inf)
        self.u_shape = built.idx_u.shape
        self.has_xn, self.has_xl = built.idx_xn is not None, built.idx_xl is not None
        self.nx = nx
        fn = ca.Function("readout", [w, g, lbx, ubx, lbg, ubg, f, x, xc], [
            residual(w, g, lbx, ubx, lbg, ubg),
            ca.mmax(ca.vertcat(s, 0)), ca.mmax(ca.vertcat(s_state, 0)),
            ca.fmin(ca.fmax(w[iu], lbx[iu]), ubx[iu]),
            traj(built.idx_xn), traj(built.idx_xl),
            (f - ca.dot(ca.DM(built.slack_weights), s)) / built.scale, out])
        self.buf = Buffered(sx(fn, jit_options(jit)))
        self.built = built

    def __call__(self, w: NDArray, g: NDArray, f: float, x: NDArray, x_check: NDArray
                 ) -> dict[str, Any]:
        """Read the solution ``(w, g)`` with objective ``f`` from the start ``x``.

        Parameters
        ----------
        w, g : ndarray
            The solution and its rows.
        f : float
            The solver's objective (scaled, with the slack penalty).
        x : ndarray
            The trajectories' first state.
        x_check : ndarray
            The state whose excess over ``X0_H x ≤ X0_h`` is reported.

        Returns
        -------
        dict
            ``violation`` (the residual), ``slack`` and ``state_slack`` (largest, ≥ 0),
            ``U`` (N, nu) clipped to the bounds, ``x_nominal`` / ``x_learned``
            (N + 1, nx; None where the NLP has no such trajectory), ``cost`` (the
            tracking cost (10), unscaled, without the slack penalty) and ``X0_excess``.
        """
        b, a, r = self.built, self.buf.arg, self.buf.res
        a[0][:], a[1][:] = w, g
        a[2][:], a[3][:], a[4][:], a[5][:] = b.lbx, b.ubx, b.lbg, b.ubg
        a[6][0] = f
        a[7][:], a[8][:] = x, x_check
        self.buf()
        nx = self.nx
        return {"violation": float(r[0][0]), "slack": float(r[1][0]),
                "state_slack": float(r[2][0]), "U": r[3].reshape(self.u_shape).copy(),
                "x_nominal": r[4].reshape(-1, nx).copy() if self.has_xn else None,
                "x_learned": r[5].reshape(-1, nx).copy() if self.has_xl else None,
                "cost": float(r[6][0]), "X0_excess": float(r[7][0])}


__all__ = ["Readout", "residual"]
