"""The dense QPs of the Gauss–Newton core: the QP solver's options, and the working-set
shortcut that skips the QP solver when the previous active set is optimal."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrf, dpotrs

from ..builder import BuiltNLP


def qrqp_options() -> dict[str, Any]:
    """qrqp's options for the condensed QPs."""
    # qrqp's default dual tolerance (1e-8) is below what its QR factorization reaches
    # when multipliers are O(1e3) (exact-penalty slacks): it then cycles between
    # "dropped/enforced for regularity" for hundreds of iterations.
    return {"print_iter": False, "print_header": False, "print_info": False,
            "error_on_fail": False, "dual_inf_tol": 1e-6, "max_iter": 200}


def qp_choice(built: BuiltNLP, qp: str, dense: bool = False) -> tuple[str, dict[str, Any]]:
    """The CasADi conic plugin and its options for the QP solver named ``qp``."""
    if qp == "qpoases":
        return "qpoases", {"printLevel": "none", "error_on_fail": False}
    if qp == "qrqp":
        opts = qrqp_options()
        if dense:
            # Condensed QPs are dense and worse conditioned (the slacks' 1e-8 curvature
            # next to O(1) blocks): 1e-6 still makes qrqp cycle, 1e-4 does not.
            opts["dual_inf_tol"] = 1e-4
        return "qrqp", opts
    raise ValueError(f"unknown QP solver {qp!r}")


#: Working-set repairs the core's shortcut tries before it calls qpOASES (each one
#: equality-constrained solve; see :func:`working_set_qp`).
REPAIRS = 8


def working_set_qp(H: NDArray, g: NDArray, A: NDArray, lba: NDArray, uba: NDArray,
                    lbx: NDArray, ubx: NDArray, lam_a: NDArray, lam_x: NDArray,
                    tol: float = 1e-9, repairs: int = 0
                    ) -> tuple[NDArray, NDArray, NDArray] | None:
    """The QP's solution if the working set of ``lam_a``, ``lam_x`` is optimal, else None.

    ``min ½ xᵀHx + gᵀx`` s.t. ``lba ≤ Ax ≤ uba``, ``lbx ≤ x ≤ ubx``, with the rows and
    bounds whose multiplier is nonzero held at the side its sign says (CasADi's sign
    convention: positive at an upper bound). The equality-constrained problem is solved
    by a Cholesky factorization of the free variables' Hessian and the Schur complement
    of the active rows (LAPACK: tens of µs, against a few hundred for qpOASES's
    hot start, which refactorizes the new Hessian), and the result is accepted only if
    it satisfies the QP's KKT conditions — every row and bound within ``tol`` and every
    multiplier of the right sign — so it is the QP's unique minimizer (H ≻ 0 on the free
    variables); otherwise the caller runs the active-set solver.

    ``repairs`` > 0: where the check fails, the working set is changed and the
    equality-constrained problem solved again, at most that many times (a primal-dual
    active-set step: members whose multiplier has the wrong sign leave, rows and bounds
    the solution violates join at the violated side) — still accepted only by the same
    KKT check. The chain of 24 pendula's first warm step after IPOPT: qpOASES's cold start
    took 575 ms (480 working-set changes).
    """
    la_w, lx_w = np.sign(lam_a), np.sign(lam_x)
    for attempt in range(int(repairs) + 1):
        sol = _equality_qp(H, g, A, lba, uba, lbx, ubx, la_w, lx_w)
        if sol is None:
            return None
        x, la, lx, ax = sol
        act, at_up, at_lo = np.flatnonzero(la_w), lx_w > 0, lx_w < 0
        mu = la[act]
        ineq = lba[act] != uba[act]  # an equality row's multiplier may have either sign
        up = la_w[act] > 0
        wrong_a = act[ineq & ((up & (mu < -tol)) | (~up & (mu > tol)))]
        wrong_x = np.flatnonzero((at_up & (lx < -tol)) | (at_lo & (lx > tol)))
        # The working set must also hold: the Schur complement loses digits when H has
        # tiny entries (the slacks' 1e-8 against their O(1e3) linear cost made an active
        # row end 1.3e-5 inside its bound on the manipulator); no repair mends that.
        side = np.where(up, uba[act], lba[act])
        held = np.abs(ax[act] - side).max(initial=0.0)
        if not (held <= tol * (1.0 + np.abs(side).max(initial=0.0)) and np.isfinite(x).all()):
            return None
        over_a, under_a = ax - uba > tol, lba - ax > tol
        over_x, under_x = x - ubx > tol, lbx - x > tol
        if not (wrong_a.size or wrong_x.size or over_a.any() or under_a.any()
                or over_x.any() or under_x.any()):
            return x, la, lx
        if attempt == repairs:
            return None
        la_w, lx_w = la_w.copy(), lx_w.copy()
        la_w[wrong_a], lx_w[wrong_x] = 0.0, 0.0
        la_w[over_a], la_w[under_a] = 1.0, -1.0
        lx_w[over_x], lx_w[under_x] = 1.0, -1.0
    return None


def _equality_qp(H: NDArray, g: NDArray, A: NDArray, lba: NDArray, uba: NDArray,
                 lbx: NDArray, ubx: NDArray, lam_a: NDArray, lam_x: NDArray
                 ) -> tuple[NDArray, NDArray, NDArray, NDArray] | None:
    """``x``, the multipliers and ``A x`` of the QP with the working set held as
    equalities (see :func:`working_set_qp`); None when a factorization fails."""
    at_up, at_lo = lam_x > 0, lam_x < 0
    fixed = np.flatnonzero(at_up | at_lo)
    x = np.zeros(g.size)
    x[at_up], x[at_lo] = ubx[at_up], lbx[at_lo]
    xb = x[fixed]
    act = np.flatnonzero(lam_a)
    bw = np.where(lam_a[act] > 0, uba[act], lba[act])
    if not (np.isfinite(xb).all() and np.isfinite(bw).all()):
        return None
    # Fixed variables: identity rows and columns (cheaper than extracting the free block).
    # LAPACK works in Fortran order: H is symmetric, so the transposed copy is the same
    # matrix already in that order, and the right-hand sides are built in it (f2py would
    # copy C-ordered arrays first).
    n = g.size
    Hm = H.copy().T
    Aw = A[act]
    B = np.empty((n, 1 + act.size), order="F")
    np.negative(g, out=B[:, 0])
    if fixed.size:
        B[:, 0] -= H[:, fixed] @ xb
        bw = bw - Aw[:, fixed] @ xb
        Hm[fixed, :] = 0.0
        Hm[:, fixed] = 0.0
        Hm[fixed, fixed] = 1.0
        B[fixed, 0] = xb
        Aw[:, fixed] = 0.0
    B[:, 1:] = Aw.T
    c, info = dpotrf(Hm, lower=1, overwrite_a=1)
    if info != 0:
        return None
    X, info = dpotrs(c, B, lower=1, overwrite_b=1)
    if info != 0:
        return None
    mu = np.zeros(0)
    if act.size:
        try:
            mu = np.linalg.solve(Aw @ X[:, 1:], Aw @ X[:, 0] - bw)
        except np.linalg.LinAlgError:
            return None
        x = X[:, 0] - X[:, 1:] @ mu
    else:
        x = X[:, 0]
    la = np.zeros(lam_a.size)
    la[act] = mu
    lx = np.zeros(g.size)
    if fixed.size:
        lx[fixed] = -(H[fixed] @ x + g[fixed] + A[:, fixed].T @ la)
    return x, la, lx, A @ x


def zero_inactive(lam: NDArray, tol: float) -> None:
    """Set the multipliers at most ``tol`` times the largest (or 1) to zero, in place: an
    interior-point solution's inactive multipliers are small, never zero."""
    big = float(np.max(np.abs(lam), initial=0.0))
    lam[np.abs(lam) <= tol * max(big, 1.0)] = 0.0


def complementarity(lam: NDArray, lo_res: NDArray, up_res: NDArray) -> float:
    """How far the multipliers ``lam`` are from complementary to their rows or bounds.

    ``lo_res = lb − c`` and ``up_res = ub − c`` at the point; a positive multiplier
    belongs at the upper side, a negative one at the lower (CasADi's convention). Returns
    the largest ``min(|λ_i|, 1) · |distance of c_i to that side|`` over the nonzero
    multipliers: 0 at a KKT point, ``inf`` for a multiplier at an unbounded side.
    """
    nz = np.flatnonzero(lam)
    if nz.size == 0:
        return 0.0
    la = lam[nz]
    dist = np.where(la > 0, up_res[nz], -lo_res[nz])
    return float((np.minimum(np.abs(la), 1.0) * np.abs(dist)).max())
