"""The local feedback ``κ_f(x) = u_e + K (x − x_e)`` by LQR (paper Section 1.4).

``K`` here is the terminal gain (or any gain in the package's sign convention, see
:mod:`lbnmpc.terminal`); every function taking ``A, B`` also takes a
``control.StateSpace`` in their place.
"""

from __future__ import annotations

import control
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix, as_weight
from .linearization import Time, require, unpack_system

# PBH rank decisions are made relative to the size of the data, so a mode counts as
# uncontrollable when [A - λI, B] loses rank up to this relative singular-value level.
_PBH_RTOL = 1e-9


def check_pair(A: ArrayLike, B: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A`` square ``(n, n)`` and ``B`` ``(n, m)``, as float arrays."""
    A = as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    B = as_matrix(B, "B")
    if B.shape[0] != A.shape[0]:
        raise ValueError(f"B must have {A.shape[0]} rows (as many as A), got shape {B.shape}")
    return A, B


def unstabilizable_modes(A: ArrayLike | control.StateSpace, B: ArrayLike | None = None,
                         time: Time | None = None
                         ) -> list[tuple[complex, NDArray[np.complex128]]]:
    """Unstable (or marginal) modes of ``A`` that ``B`` cannot reach — PBH test.

    A mode λ is not stabilizable when it is not strictly stable (``|λ| >= 1`` in discrete
    time, ``Re λ >= 0`` in continuous time) and ``rank [A − λI, B] < n``.

    Parameters
    ----------
    A, B : array_like, or a control.StateSpace in place of both
    time : {"discrete", "continuous"}, optional
        Default: from the StateSpace's ``dt``, else discrete.

    Returns
    -------
    list of (eigenvalue, left eigenvector w with w' [A − λI, B] ≈ 0)
    """
    A, B, _, time = unpack_system(A, B, (), time)
    require((B,), ("B",))
    A, B = check_pair(A, B)
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(A, 2), np.linalg.norm(B, 2))
    bad = []
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1 - 1e-12 if time == "discrete" else lam.real >= -1e-12
        # [A − λ̄I, B] is the conjugate of [A − λI, B] (A, B real): the same singular
        # values, so a complex pair is tested once, at the member with Im λ > 0
        if not unstable or lam.imag < 0:
            continue
        M = np.hstack([A - lam * np.eye(n), B.astype(complex)])
        # the singular values alone (cheaper); the left vector only for a failing mode
        if np.linalg.svd(M, compute_uv=False)[-1] <= _PBH_RTOL * scale:
            U, _, _ = np.linalg.svd(M)
            bad.append((complex(lam), U[:, -1].conj()))
            if lam.imag > 0:
                bad.append((complex(lam.conjugate()), U[:, -1]))
    return bad


def lqr_gain(A: ArrayLike | control.StateSpace, B: ArrayLike | None = None,
             Q: ArrayLike | None = None, R: ArrayLike | None = None,
             time: Time | None = None) -> NDArray[np.float64]:
    """LQR gain in the convention ``u = u_e + K (x − x_e)``, ``A_K = A + B K``.

    python-control returns the gain for ``u = −K x``; ours is its negative (the sign
    convention of the package, see :mod:`lbnmpc.terminal`), so that the closed loop of
    the paper's eq. (8) reads ``A* = A + B K``.

    Parameters
    ----------
    A, B : array_like
        Linearization (eq. (7)), discrete- or continuous-time according to ``time``; or
        a ``control.StateSpace`` in place of both, as in ``lqr_gain(sys, Q, R)``.
    Q : array_like
        State weight, symmetric positive semidefinite (scalar or vector → diagonal).
    R : array_like
        Input weight, symmetric positive definite.
    time : {"discrete", "continuous"}, optional
        ``control.dlqr`` or ``control.lqr``. Default: from the StateSpace's ``dt``
        (an error when it contradicts a given ``time``), else discrete.

    Returns
    -------
    K : ndarray, shape (nu, nx)

    Raises
    ------
    ValueError
        Wrong shapes, Q not PSD, R not PD, (A, B) not stabilizable (the offending mode is
        named), or a Riccati equation without a stabilizing solution (e.g. an unstable
        mode unobservable through Q).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.terminal import lqr_gain
    >>> A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    >>> K = lqr_gain(A, B, np.eye(2), np.eye(1))    # u = K x: A + B K is Schur-stable
    >>> bool(np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1)
    True
    """
    A, B, (Q, R), time = unpack_system(A, B, (Q, R), time, ("Q", "R"))
    require((B, Q, R), ("B", "Q", "R"))
    A, B = check_pair(A, B)
    n, m = B.shape
    Q = as_weight(Q, "Q", n, definite=False)
    R = as_weight(R, "R", m, definite=True)
    bad = unstabilizable_modes(A, B, time)
    if bad:
        lam, w = bad[0]
        region = "|λ| >= 1" if time == "discrete" else "Re λ >= 0"
        raise ValueError(
            f"(A, B) is not stabilizable ({time} time): the mode λ = {lam:.6g} ({region}) is "
            f"uncontrollable (PBH: left eigenvector w = {np.round(w, 4)} has w'B = 0); no "
            f"feedback K can make A + B K stable — change the inputs or the linearization "
            f"point")
    try:
        if time == "discrete":
            Kc, _, _ = control.dlqr(A, B, Q, R)
        else:
            Kc, _, _ = control.lqr(A, B, Q, R)
    except Exception as exc:  # python-control raises several types (ValueError, slycot)
        raise ValueError(
            f"the {time}-time Riccati equation has no stabilizing solution for these Q, R: "
            f"{exc}. Typical cause: an unstable mode of A that Q does not observe; make Q "
            f"positive definite") from exc
    return -np.asarray(Kc, dtype=float)


def doubling_gain(A: NDArray[np.float64], B: NDArray[np.float64], Q: NDArray[np.float64],
                  R: NDArray[np.float64], *, max_iter: int = 60, rtol: float = 1e-14
                  ) -> NDArray[np.float64] | None:
    """The discrete LQR gain (``u = K x``) by the structure-preserving doubling algorithm,
    or None when it does not converge or its Riccati residual is not small.

    SDA (Chu, Fan, Lin & Wang 2004): ``A_0 = A``, ``G_0 = B R⁻¹ B'``, ``H_0 = Q``,
    ``A_{k+1} = A_k (I + G_k H_k)⁻¹ A_k``, ``G_{k+1} = G_k + A_k (I + G_k H_k)⁻¹ G_k A_k'``,
    ``H_{k+1} = H_k + A_k' H_k (I + G_k H_k)⁻¹ A_k``; ``H_k`` converges quadratically to the
    stabilizing solution X of the DARE. A few dense solves per step: on the chain of 24
    pendula (nx = 48) 1.4 ms against 70 ms for :func:`lqr_gain` (``control.dlqr``'s QZ
    method and its PBH test), which :func:`lbnmpc.scaling.default_tube_weights` would
    otherwise call once per point of its grid. No stabilizability check of its own: a
    caller checks (A, B) once with :func:`lqr_gain`.

    Parameters
    ----------
    A, B, Q, R : ndarray
        The system and weights (Q symmetric PSD, R symmetric PD).
    max_iter : int
        Doubling steps at most.
    rtol : float
        Stop when ``|H_{k+1} − H_k| <= rtol |H_{k+1}|`` (max norms).

    Returns
    -------
    ndarray or None
        ``K = −(R + B'XB)⁻¹ B'XA``; None when the iteration did not converge, X is not
        finite, or the DARE's relative residual exceeds 1e-9 (the caller then uses the
        QZ method).

    Examples
    --------
    >>> import numpy as np
    >>> A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    >>> K = doubling_gain(A, B, np.eye(2), np.eye(1))
    >>> bool(np.allclose(K, lqr_gain(A, B, np.eye(2), np.eye(1)), rtol=1e-10))
    True
    """
    Ak, Hk = A.copy(), Q.copy()
    Gk = B @ np.linalg.solve(R, B.T)
    eye = np.eye(A.shape[0])
    with np.errstate(over="ignore", invalid="ignore"):  # divergence is answered by None
        for _ in range(int(max_iter)):
            W = eye + Gk @ Hk
            try:
                V1 = np.linalg.solve(W, Ak)            # (I + G H)⁻¹ A
                V2 = np.linalg.solve(W, Gk)            # (I + G H)⁻¹ G
            except np.linalg.LinAlgError:
                return None
            H1 = Hk + Ak.T @ Hk @ V1
            G1 = Gk + Ak @ V2 @ Ak.T
            Ak = Ak @ V1
            H1, G1 = 0.5 * (H1 + H1.T), 0.5 * (G1 + G1.T)
            done = np.max(np.abs(H1 - Hk)) <= rtol * np.max(np.abs(H1))
            Hk, Gk = H1, G1
            if not np.all(np.isfinite(Hk)):
                return None
            if done:
                break
        else:
            return None
        X = Hk
        try:
            K = -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        except np.linalg.LinAlgError:
            return None
        resid = A.T @ X @ A - X + Q + A.T @ X @ B @ K
    if not np.max(np.abs(resid)) <= 1e-9 * max(np.max(np.abs(X)), np.max(np.abs(Q))):
        return None
    return K


def closed_loop(A: ArrayLike | control.StateSpace, B: ArrayLike | None = None,
                K: ArrayLike | None = None) -> NDArray[np.float64]:
    """``A_K = A + B K`` with shapes checked (``closed_loop(sys, K)`` for a StateSpace).

    Parameters
    ----------
    A : array_like or control.StateSpace
        The state matrix, or a system carrying A and B.
    B, K : array_like, optional
        Input matrix and gain (``closed_loop(sys, K)``: K in the second place).

    Returns
    -------
    ndarray
        ``A + B K``.
    """
    A, B, (K,), _ = unpack_system(A, B, (K,), None, ("K",))
    require((B, K), ("B", "K"))
    A, B = check_pair(A, B)
    K = as_matrix(K, "K", (B.shape[1], A.shape[0]))
    return A + B @ K
