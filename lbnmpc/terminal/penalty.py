"""The terminal penalty ``V_f(x) = (x − x_e)' P (x − x_e)`` (paper eqs. (5), (8))."""

from __future__ import annotations

import control
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .._validate import as_weight
from .linearization import Time, require, unpack_system
from .lqr import closed_loop
from .options import default_tau


def kappa_range(A_K: ArrayLike) -> float:
    """Supremum of admissible κ in continuous time: ``−max Re λ(A_K)`` (κ in [0, this)).

    Parameters
    ----------
    A_K : array_like
        The continuous closed-loop matrix.

    Returns
    -------
    float
    """
    return float(-np.max(np.linalg.eigvals(np.asarray(A_K, float)).real))


def terminal_penalty(A: ArrayLike | control.StateSpace, B: ArrayLike | None = None,
                     K: ArrayLike | None = None, Q: ArrayLike | None = None,
                     R: ArrayLike | None = None, tau: float | None = None,
                     kappa: float | None = None, time: Time | None = None
                     ) -> NDArray[np.float64]:
    """Terminal weight P from the closed-loop Lyapunov equation.

    Discrete time, eq. (8) with ``A* = A + B K`` and ``Q* = Q + K'RK``::

        A*' P A* − P = −(Q* + τ I),          τ > 0, A* Schur stable.

    Continuous time (Chen & Allgöwer 1998, the paper's reference [28])::

        (A_K + κ I)' P + P (A_K + κ I) = −Q*,   0 <= κ < −max Re λ(A_K).

    Parameters
    ----------
    A, B, K : array_like
        Linearization and terminal gain (sign convention of :mod:`lbnmpc.terminal`:
        ``u = u_e + K (x − x_e)``). A ``control.StateSpace`` may replace ``A, B``:
        ``terminal_penalty(sys, K, Q, R, tau=...)``.
    Q, R : array_like
        Stage weights (Q PSD, R PD).
    tau : float, optional
        Discrete time only: the strictness margin of eq. (8); must be > 0 so that the
        nonlinear decrease condition has room near x_e. Default
        :func:`~lbnmpc.terminal.default_tau` ``(Q)``.
    kappa : float
        Continuous time only (required there): the decay margin of Chen–Allgöwer.
    time : {"discrete", "continuous"}, optional
        Default: from the StateSpace's ``dt`` (an error when they contradict), else
        discrete.

    Returns
    -------
    P : ndarray, symmetric positive definite

    Raises
    ------
    ValueError
        If ``tau`` is not positive, A + B K is not stable, ``kappa`` is missing or out of
        range (continuous time), or the solution P is not positive definite.
    """
    A, B, (K, Q, R), time = unpack_system(A, B, (K, Q, R), time, ("K", "Q", "R"))
    require((B, K, Q, R), ("B", "K", "Q", "R"))
    A_K = closed_loop(A, B, K)
    n, m = np.shape(B)
    K = np.asarray(K, float)
    Q = as_weight(Q, "Q", n, definite=False)
    R = as_weight(R, "R", m, definite=True)
    Qs = Q + K.T @ R @ K
    eig = np.linalg.eigvals(A_K)
    if time == "discrete":
        tau = default_tau(Q) if tau is None else tau
        if not np.isfinite(tau) or tau <= 0:
            raise ValueError(f"tau must be finite and > 0 in eq. (8) (it makes the decrease "
                             f"strict so the nonlinear remainder has room), got {tau!r}")
        rho = float(np.max(np.abs(eig)))
        if rho >= 1:
            raise ValueError(f"A + B K is not Schur stable (spectral radius {rho:.6g} >= 1): "
                             f"eq. (8) has no positive definite solution; choose another K")
        # scipy solves a X a' − X + q = 0, so a = A_K' gives A_K' P A_K − P = −q.
        P = scipy.linalg.solve_discrete_lyapunov(A_K.T, Qs + tau * np.eye(n))
    else:
        kmax = kappa_range(A_K)
        if kmax <= 0:
            raise ValueError(f"A + B K is not Hurwitz (max Re λ = {-kmax:.6g} >= 0); "
                             f"choose another K")
        if kappa is None:
            raise ValueError(f"kappa is required in continuous time; admissible range "
                             f"[0, {kmax:.6g}) (= −max Re λ(A + B K))")
        kappa = float(kappa)
        if not np.isfinite(kappa) or kappa < 0 or kappa >= kmax:
            raise ValueError(f"kappa = {kappa!r} is out of range: it must lie in "
                             f"[0, {kmax:.6g}) (= −max Re λ(A + B K)) so that A_K + κI stays "
                             f"Hurwitz")
        Ak = A_K + kappa * np.eye(n)
        # solve_continuous_lyapunov solves a X + X a' = q, so a = Ak' gives Ak'P + P Ak = −Q*.
        P = scipy.linalg.solve_continuous_lyapunov(Ak.T, -Qs)
    P = 0.5 * (P + P.T)
    lam = np.linalg.eigvalsh(P).min()
    if lam <= 0:
        raise ValueError(f"the Lyapunov solution P is not positive definite (smallest "
                         f"eigenvalue {lam:.3g}); Q + K'RK + τI must be positive definite")
    return P


def lyapunov_residual(A: ArrayLike | control.StateSpace, B: ArrayLike | None = None,
                      K: ArrayLike | None = None, Q: ArrayLike | None = None,
                      R: ArrayLike | None = None, P: ArrayLike | None = None,
                      tau: float | None = None, kappa: float | None = None,
                      time: Time | None = None) -> float:
    """Max-abs residual of eq. (8) (or its continuous analogue), relative to ``max |P|``.

    Arguments as in :func:`terminal_penalty` (a ``control.StateSpace`` may replace
    ``A, B``); ``tau`` defaults to :func:`~lbnmpc.terminal.default_tau` ``(Q)``.

    Parameters
    ----------
    A : array_like or control.StateSpace
        The state matrix, or a system carrying A and B.
    B, K, Q, R, P : array_like
        Input matrix, gain, weights and the solution to test.
    tau, kappa : float, optional
        The scalings of eq. (8) / its continuous analogue.
    time : {"discrete", "continuous"}, optional
        Which equation.

    Returns
    -------
    float
    """
    A, B, (K, Q, R, P), time = unpack_system(A, B, (K, Q, R, P), time,
                                             ("K", "Q", "R", "P"))
    require((B, K, Q, R, P), ("B", "K", "Q", "R", "P"))
    A_K = closed_loop(A, B, K)
    n, m = np.shape(B)
    K = np.asarray(K, float)
    P = np.asarray(P, float)
    Qw = as_weight(Q, "Q", n, definite=False)
    Qs = Qw + K.T @ as_weight(R, "R", m, definite=True) @ K
    if time == "discrete":
        tau = default_tau(Qw) if tau is None else tau
        res = A_K.T @ P @ A_K - P + Qs + tau * np.eye(n)
    else:
        Ak = A_K + (kappa or 0.0) * np.eye(n)
        res = Ak.T @ P + P @ Ak + Qs
    return float(np.abs(res).max() / max(1.0, np.abs(P).max()))
