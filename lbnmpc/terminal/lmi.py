"""Beyond the paper: choose P and K together by an SDP that maximizes the terminal region.

Kothare-style LMIs (Kothare, Balakrishnan, Morari 1996) in the variables ``Y = α P⁻¹``
(the region is ``{x : (x − x_e)' Y⁻¹ (x − x_e) <= 1}``), ``L = K Y`` and ``γ = α``::

    [[Y,          (AY + BL)',  Y Q_τ^½,  L' R^½],
     [AY + BL,    Y,           0,        0     ],
     [Q_τ^½ Y,    0,           γ I,      0     ],
     [R^½ L,      0,           0,        γ I   ]]  ⪰ 0,      Q_τ = Q + τ I,

which is the Schur-complement form of ``A_K' P A_K − P ⪯ −(Q + τI + K'RK)`` — eq. (8) as an
inequality — with ``P = γ Y⁻¹``. The constraints (i) are exact LMIs:
``H_i Y H_i' <= (h_i − H_i x_e)²`` for X and ``[[m_i², G_i L], [L'G_i', Y]] ⪰ 0`` for U.

Objective. The volume ``det(Y)^½`` only grows with γ (larger γ relaxes the Q, R blocks);
its supremum is the largest contractive ellipsoid, ``[[Y, (AY+BL)'], [AY+BL, Y]] ⪰ 0``.
So we solve lexicographically: (1) maximize ``log det Y`` under contraction and the
constraints; (2) the smallest γ (bisection, one fixed-γ max-log-det SDP per step) whose
region keeps all but ``volume_slack`` of that volume — the smallest terminal cost that
certifies almost the largest region. A given ``gamma`` skips the search.

The nonlinear decrease condition (ii) is not part of the SDP: run
:func:`~lbnmpc.terminal.terminal_level` on the result (α may shrink).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import control
import cvxpy as cp
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector, as_weight, positive
from ..sets import as_set
from .linearization import require, unpack_system
from .lqr import check_pair, unstabilizable_modes
from .options import default_tau


@dataclass(frozen=True, eq=False)
class LmiResult:
    """Outcome of :func:`lmi_terminal`.

    Attributes
    ----------
    K : ndarray (nu, nx)
        Gain ``L Y⁻¹`` (``u = u_e + K (x − x_e)``).
    P : ndarray (nx, nx)
        Terminal weight ``γ Y⁻¹``; satisfies eq. (8) as an inequality.
    Y : ndarray (nx, nx)
        Region shape ``α P⁻¹``.
    alpha : float
        ``γ``: the level of the linear design (before condition (ii)).
    volume : float
        ``det(Y)^½`` (the region's volume up to the unit-ball constant).
    volume_contractive : float
        Stage (1) optimum (NaN when ``gamma`` was given).
    status : str
        Solver status of the last stage.
    polish : float
        How far the SDP's P missed eq. (8) (largest eigenvalue of the residual, 0 if it
        did not); that much was added back through a Lyapunov solve. ``volume`` is the
        SDP's; the polished P's region at level ``alpha`` is a hair smaller.
    settings : dict
    """

    K: NDArray[np.float64]
    P: NDArray[np.float64]
    Y: NDArray[np.float64]
    alpha: float
    volume: float
    volume_contractive: float
    status: str
    polish: float = 0.0
    settings: dict[str, Any] = field(default_factory=dict)


def _constraint_rows(X, U, x_e, u_e, n, m):
    rows_x, rows_u = [], []
    for S, what, c, nd, rows in ((X, "X", x_e, n, rows_x), (U, "U", u_e, m, rows_u)):
        if S is None:
            continue
        Hp = as_set(S, what, nd).to_hpolytope()
        marg = Hp.h - Hp.H @ c
        i = int(np.argmin(marg))
        if marg[i] <= 0:
            where = "x_e" if what == "X" else "u_e"
            raise ValueError(f"{where} = {c} is not in the interior of {what} (facet {i}: "
                             f"margin {marg[i]:.6g}): α = 0")
        rows.extend(zip(Hp.H, marg, strict=True))
    return rows_x, rows_u


def _half_widths(S, c, n):
    """Per-coordinate extent of S around c (1 where S is absent or unbounded)."""
    if S is None:
        return np.ones(n)
    Hp = as_set(S, "set", n).to_hpolytope()
    try:
        hull = Hp.interval_hull()
    except ValueError:
        return np.ones(n)
    r = np.minimum(hull.ub - c, c - hull.lb)
    return np.where(r > 0, r, 1.0)


def lmi_terminal(A: ArrayLike | control.StateSpace, B: ArrayLike | None = None,
                 Q: ArrayLike | None = None, R: ArrayLike | None = None, X=None, U=None,
                 x_e: ArrayLike | None = None, u_e: ArrayLike | None = None, *,
                 tau: float | None = None, gamma: float | None = None, volume_slack: float = 1e-2,
                 decay: float = 1e-4, gamma_rtol: float = 0.02, solver: str = "CLARABEL"
                 ) -> LmiResult:
    """Jointly choose K and P maximizing the terminal region (discrete time).

    Parameters
    ----------
    A, B : array_like
        Discrete-time linearization (eq. (7)), or a discrete-time ``control.StateSpace``
        in place of both (``lmi_terminal(sys, Q, R, X, U)``; ``dt = 0`` is refused).
    Q, R : array_like
        Stage weights; P certifies ``A_K' P A_K − P ⪯ −(Q + K'RK + τ I)`` (eq. (8)).
    X, U : Box or HPolytope, optional
        (Tightened) state and input sets; at least one must bound the region.
    x_e, u_e : array_like, optional
        Equilibrium (default zero).
    tau : float, optional
        Margin of eq. (8), > 0. Default :func:`~lbnmpc.terminal.default_tau` ``(Q)``.
    gamma : float, optional
        Fix γ (= α of the linear design) and only maximize volume.
    volume_slack : float
        Stage (2) keeps ``det(Y)^½ >= volume_contractive / (1 + volume_slack)``.
    decay : float
        ρ in [0, 1): require ``A_K' P A_K − (1 − ρ) P ⪯ −(Q + K'RK + τI)``, i.e. V_f drops
        by an extra ``ρ V_f`` per step — the discrete analogue of Chen–Allgöwer's κ. Stage
        (2) makes the inequality tight in some direction, leaving the nonlinear remainder
        only τ there; ρ > 0 gives condition (ii) room proportional to V_f. On the
        manipulator ρ = 1e-4 costs 0.01 % of the volume and lets the region fill X, while
        ρ = 0 leaves (ii) binding at a 30x smaller volume.
    gamma_rtol : float
        Relative precision of the stage-(2) bisection on γ.
    solver : str
        cvxpy solver name.

    Returns
    -------
    LmiResult

    Raises
    ------
    ValueError
        For a continuous-time system, a ``decay`` outside [0, 1), an unstabilizable (A, B),
        no X and no U, or an LMI without a usable solution (increase ``volume_slack``).
    """
    A, B, (Q, R, X, U, x_e, u_e), time = unpack_system(
        A, B, (Q, R, X, U, x_e, u_e), None, ("Q", "R", "X", "U", "x_e", "u_e"))
    if time != "discrete":
        raise ValueError("lmi_terminal is a discrete-time design; the StateSpace has dt = 0 "
                         "(continuous): discretize it first (e.g. control.c2d)")
    require((B, Q, R), ("B", "Q", "R"))
    A, B = check_pair(A, B)
    n, m = B.shape
    Q = as_weight(Q, "Q", n, definite=False)
    R = as_weight(R, "R", m, definite=True)
    tau = positive(default_tau(Q) if tau is None else tau, "tau")
    slack = positive(volume_slack, "volume_slack")
    rho = float(decay)
    if not 0 <= rho < 1:
        raise ValueError(f"decay must lie in [0, 1), got {decay!r}")
    x_e = np.zeros(n) if x_e is None else as_vector(x_e, "x_e", n)
    u_e = np.zeros(m) if u_e is None else as_vector(u_e, "u_e", m)
    bad = unstabilizable_modes(A, B, "discrete")
    if bad:
        raise ValueError(f"(A, B) is not stabilizable: mode λ = {bad[0][0]:.6g} is "
                         f"uncontrollable (PBH)")
    rows_x, rows_u = _constraint_rows(X, U, x_e, u_e, n, m)
    if not rows_x and not rows_u:
        raise ValueError("lmi_terminal needs X or U: without constraints the region is "
                         "unbounded")
    # Interior-point SDP solvers need data of unit size: solve in x = T x̂, u = S û with T, S
    # the box half-widths of X, U (when bounded), and with the costs divided by c (P = γ Y⁻¹
    # is unchanged when Q, R, τ and γ are all scaled by c).
    T = np.diag(_half_widths(X, x_e, n))
    S = np.diag(_half_widths(U, u_e, m))
    Ti = np.linalg.inv(T)
    As, Bs = Ti @ A @ T, Ti @ B @ S
    Qt, Rt = T @ (Q + tau * np.eye(n)) @ T, S @ R @ S
    c = max(np.linalg.eigvalsh(Qt).max(), np.linalg.eigvalsh(Rt).max())
    Qh = np.real(scipy.linalg.sqrtm(Qt / c))
    Rh = np.real(scipy.linalg.sqrtm(Rt / c))
    Y = cp.Variable((n, n), symmetric=True)
    L = cp.Variable((m, n))
    AYBL = As @ Y + Bs @ L
    base = []
    for H_i, mg in rows_x:
        hs = (H_i @ T) / mg
        base.append(hs @ Y @ hs <= 1.0)
    for G_i, mg in rows_u:
        gl = cp.reshape(((G_i @ S) / mg) @ L, (1, n), order="C")
        base.append(cp.bmat([[np.ones((1, 1)), gl], [gl.T, Y]]) >> 0)

    def solve(prob):
        try:
            prob.solve(solver=solver)
        except cp.error.SolverError as exc:
            # Clarabel occasionally stalls on the nearly marginal contraction LMI; SCS is
            # less accurate but robust, and the polish below restores eq. (8) exactly.
            if solver == "SCS":
                raise RuntimeError(f"SDP solver {solver} failed: {exc}") from exc
            try:
                prob.solve(solver="SCS", eps=1e-9, max_iters=200_000)
            except cp.error.SolverError as exc2:
                raise RuntimeError(f"SDP solvers {solver} and SCS failed: {exc}; "
                                   f"{exc2}") from exc2
        if prob.status not in ("optimal", "optimal_inaccurate"):
            raise ValueError(f"the terminal LMI is {prob.status}: no region satisfies the "
                             f"constraints with these weights")
        return prob.status

    def lyap(g):
        Z = np.zeros
        return cp.bmat([[(1 - rho) * Y, AYBL.T, Y @ Qh, L.T @ Rh],
                        [AYBL, Y, Z((n, n)), Z((n, m))],
                        [Qh @ Y, Z((n, n)), g * np.eye(n), Z((n, m))],
                        [Rh @ L, Z((m, n)), Z((m, n)), g * np.eye(m)]])

    vol_c = float("nan")
    logdet_T = float(np.log(np.linalg.det(T)))
    g_par = cp.Parameter(nonneg=True)
    p_fixed = cp.Problem(cp.Maximize(cp.log_det(Y)), [lyap(g_par) >> 0, *base])
    n_sdp = 0

    def max_logdet(g):
        nonlocal n_sdp
        n_sdp += 1
        g_par.value = g
        st = solve(p_fixed)
        return float(p_fixed.value), st, Y.value.copy(), L.value.copy()

    if gamma is None:
        # stage 1: the largest contractive ellipsoid (γ → ∞ limit of the Kothare LMI)
        contr = cp.bmat([[(1 - rho) * Y, AYBL.T], [AYBL, Y]]) >> 0
        p1 = cp.Problem(cp.Maximize(cp.log_det(Y)), [contr, *base])
        solve(p1)
        n_sdp += 1
        ld1 = float(p1.value)
        vol_c = float(np.exp(0.5 * ld1 + logdet_T))
        target = ld1 - 2 * np.log1p(slack)
        # stage 2: the smallest γ whose largest region keeps that volume. "minimize γ subject
        # to log det Y >= target" in one SDP is badly conditioned (Clarabel stalls); the
        # fixed-γ problem is well posed and monotone in γ, so bisect on γ instead.
        hi = 1.0
        best = max_logdet(hi)
        grew = best[0] < target
        while best[0] < target:
            if hi > 1e12:
                raise ValueError("no finite terminal cost reaches the contractive volume; "
                                 "increase volume_slack")
            hi *= 10.0
            best = max_logdet(hi)
        lo = hi / 10.0
        if not grew:  # otherwise max_logdet(lo) was solved above and missed the target
            while (cur := max_logdet(lo))[0] >= target:
                hi, best, lo = lo, cur, lo / 10.0
        while hi / lo > 1.0 + gamma_rtol:
            mid = float(np.sqrt(lo * hi))
            cur = max_logdet(mid)
            if cur[0] >= target:
                hi, best = mid, cur
            else:
                lo = mid
        gam_s = hi
    else:
        gam_s = positive(gamma, "gamma") / c
        best = max_logdet(gam_s)
    _, status, Yval, Lval = best
    gam = gam_s * c
    Yv = T @ (0.5 * (Yval + Yval.T)) @ T
    Yinv = np.linalg.inv(Yv)
    K = S @ Lval @ T @ Yinv
    P = gam * Yinv
    P = 0.5 * (P + P.T)
    # The SDP meets eq. (8) only to solver tolerance (~1e-8 of γ), far more than τ: polish
    # P so the inequality holds exactly — A_K' X A_K − X = −λ⁺ I adds what is missing.
    A_K = A + B @ K
    res = A_K.T @ P @ A_K - P + Q + K.T @ R @ K + tau * np.eye(n)
    lam = float(np.linalg.eigvalsh(0.5 * (res + res.T)).max())
    if lam > 0:
        if np.max(np.abs(np.linalg.eigvals(A_K))) >= 1:
            raise ValueError("the LMI gain is not Schur stable to working precision; "
                             "increase volume_slack")
        Xc = scipy.linalg.solve_discrete_lyapunov(A_K.T, lam * np.eye(n))
        P = P + 0.5 * (Xc + Xc.T)
    return LmiResult(K=K, P=P, Y=Yv, alpha=float(gam), volume=float(np.sqrt(np.linalg.det(Yv))),
                     volume_contractive=vol_c, status=status, polish=max(lam, 0.0),
                     settings={"tau": tau, "gamma": gamma, "volume_slack": slack, "decay": rho,
                               "gamma_rtol": gamma_rtol, "n_sdp": n_sdp,
                               "solver": solver})


__all__ = ["LmiResult", "lmi_terminal"]
