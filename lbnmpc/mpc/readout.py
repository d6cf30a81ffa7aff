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
import numpy as np
from numpy.typing import NDArray

from .builder import BuiltNLP
from .solvers import Buffered
from .solvers.compile import jit_options, sx
from .warmstart import violation

#: Largest read-out function (SX instructions) that is compiled; beyond, and without
#: jit, numpy reads the solution (interpreted SX would be slower than numpy's vectorized
#: calls there). gcc's time grows fast with it (its long chains of ``fmax``): the
#: manipulator's 1 674 instructions compile in 1.6 s, the chain nx = 16, N = 10 (9 041)
#: in 22 s and nx = 24 in 52 s (numpy reads those); nx = 48, N = 20
#: (52 433, 1.7 MB of C) had gcc at 13.7 GB resident after 9 minutes, unfinished.
READOUT_COMPILE_MAX = 5_000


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
        The tightened first state set ``{x : H x ≤ h}`` whose excess the call
        reports (None: no such check).
    jit : bool
        Generate the function as C (:func:`~lbnmpc.mpc.solvers.compile.sx`, cached on
        disk) when it has at most :data:`READOUT_COMPILE_MAX` instructions; otherwise
        (or on a failed build) numpy computes the same values
        (:attr:`compiled` tells which).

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
        self.u_shape = built.idx_u.shape
        self.has_xn, self.has_xl = built.idx_xn is not None, built.idx_xl is not None
        self.nx, self.built = nx, built
        self._X0 = (None if X0_H is None else (np.asarray(X0_H, float),
                                                np.asarray(X0_h, float)))
        #: whether the generated C reads the solution (else numpy does)
        self.compiled = False
        self.buf: Buffered | None = None
        if not jit:  # numpy reads it: no function to build
            return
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
        fn = ca.Function("readout", [w, g, lbx, ubx, lbg, ubg, f, x, xc], [
            residual(w, g, lbx, ubx, lbg, ubg),
            ca.mmax(ca.vertcat(s, 0)), ca.mmax(ca.vertcat(s_state, 0)),
            ca.fmin(ca.fmax(w[iu], lbx[iu]), ubx[iu]),
            traj(built.idx_xn), traj(built.idx_xl),
            (f - ca.dot(ca.DM(built.slack_weights), s)) / built.scale, out])
        fx = sx(fn, jit_options(True), max_instructions=READOUT_COMPILE_MAX)
        self.compiled = "External" in fx.class_name()
        self.buf = Buffered(fx) if self.compiled else None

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
        if self.buf is None:
            return self._numpy(w, g, f, x, x_check)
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

    def _numpy(self, w: NDArray, g: NDArray, f: float, x: NDArray, x_check: NDArray
               ) -> dict[str, Any]:
        """The call by numpy (the reference: :func:`violation` and indexing)."""
        b, nx = self.built, self.nx
        iu = b.idx_u.ravel()
        s, s_state = w[b.idx_s], w[b.idx_s_state]

        def traj(idx: NDArray | None) -> NDArray | None:
            return None if idx is None else np.concatenate([x, w[idx.ravel()]]).reshape(-1, nx)

        return {"violation": violation(w, g, b),
                "slack": max(float(s.max()), 0.0) if s.size else 0.0,
                "state_slack": max(float(s_state.max()), 0.0) if s_state.size else 0.0,
                "U": np.minimum(np.maximum(w[iu], b.lbx[iu]), b.ubx[iu]).reshape(self.u_shape),
                "x_nominal": traj(b.idx_xn), "x_learned": traj(b.idx_xl),
                "cost": (f - float(b.slack_weights @ s)) / b.scale,
                "X0_excess": (float((self._X0[0] @ x_check - self._X0[1]).max())
                              if self._X0 is not None else -np.inf)}


__all__ = ["READOUT_COMPILE_MAX", "Readout", "residual"]
