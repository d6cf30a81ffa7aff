"""The history stack of concurrent learning and its selection rules.

The stack holds ``q`` recorded pairs ``(z_f(t_i), β(t_i))`` and, incrementally, the two
sums the update (42) needs: ``S = Σ z_f(t_i)' z_f(t_i)`` and ``b = Σ z_f(t_i)' β(t_i)``.
Theorem 2 needs ``λ_min(S) > 0`` (the finite-excitation condition of Remark 9); the
selection rule decides which data keep that margin large:

* ``"min_eig"`` — Chowdhary & Johnson (2010), singular-value maximizing: while the stack
  is not full every *novel* point is recorded (adding a PSD term can only raise
  ``λ_min``); when it is full, a novel point replaces the stored point whose replacement
  gives the largest ``λ_min(S)``, and only if that strictly raises ``λ_min(S)``.
* ``"rank"`` — the paper's Remark 9: record every novel point until ``rank(S) = p``, then
  freeze the stack (oldest point dropped if the capacity is reached first).

A point is *novel* when ``||z_f − z_f,last||_F ≥ novelty · ||z_f||_F`` with ``z_f,last`` the
most recently recorded point (Chowdhary's minimum-novelty test made scale-invariant):
measurement noise alone then cannot fill the stack with near-duplicates.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dsyevd

Selection = Literal["min_eig", "rank"]


def eig_extremes(M: NDArray[np.float64]) -> tuple[float, float]:
    """``(λ_min, λ_max)`` of a small symmetric PSD matrix.

    Closed forms for p = 1 and p = 2 (a call to ``eigvalsh`` costs more than the rest of
    an update; ``benchmarks/bench_estimator.py`` measures one); ``λ_min = det / λ_max``
    for p = 2 keeps relative accuracy when the matrix is ill-conditioned, where ``m − d``
    would cancel.

    Parameters
    ----------
    M : ndarray
        A symmetric PSD matrix, shape ``(p, p)``.

    Returns
    -------
    tuple of float
        ``(λ_min, λ_max)``.
    """
    p = M.shape[0]
    if p == 1:
        v = float(M[0, 0])
        return v, v
    if p == 2:
        a, b, c = float(M[0, 0]), float(M[0, 1]), float(M[1, 1])
        m = 0.5 * (a + c)
        lmax = m + math.sqrt(0.25 * (a - c) ** 2 + b * b)
        if lmax <= 0.0:
            return 0.0, 0.0
        return max((a * c - b * b) / lmax, 0.0), lmax
    # LAPACK's dsyevd directly: the same eigenvalues (ascending) at about half of
    # eigvalsh's cost for p = 8 (its gufunc machinery is most of it there)
    w, _, info = dsyevd(M, compute_v=0, lower=1)
    if info != 0:  # not converged: numpy's eigvalsh decides (it raises or returns NaN)
        w = np.linalg.eigvalsh(M)
    return float(max(w[0], 0.0)), float(w[-1])


def batched_lambda_min(Ms: NDArray[np.float64]) -> NDArray[np.float64]:
    """``λ_min`` of each matrix in a ``(q, p, p)`` stack; vectorized closed form for p ≤ 2.

    Parameters
    ----------
    Ms : ndarray
        Symmetric matrices, shape ``(q, p, p)``.

    Returns
    -------
    ndarray
        ``λ_min`` of each, shape ``(q,)``.
    """
    p = Ms.shape[-1]
    if p == 1:
        return Ms[:, 0, 0].copy()
    if p == 2:
        a, b, c = Ms[:, 0, 0], Ms[:, 0, 1], Ms[:, 1, 1]
        lmax = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
        det = a * c - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(lmax > 0, det / lmax, 0.0)
        return np.maximum(out, 0.0)
    return np.linalg.eigvalsh(Ms)[:, 0]


def check_stack_settings(capacity: int, selection: str, novelty: float
                         ) -> tuple[int, Selection, float]:
    """Validate the stack settings; return ``(capacity, selection, novelty)`` normalized."""
    if isinstance(capacity, bool) or not isinstance(capacity, int | np.integer) \
            or capacity < 1:
        raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
    if selection not in ("min_eig", "rank"):
        raise ValueError(f"selection must be 'min_eig' or 'rank', got {selection!r}")
    novelty = float(novelty)
    if not (np.isfinite(novelty) and novelty >= 0):
        raise ValueError(f"novelty must be finite and >= 0, got {novelty!r}")
    return int(capacity), selection, novelty  # type: ignore[return-value]


class HistoryStack:
    """A fixed-capacity stack of ``(z_f(t_i), β(t_i))`` with incremental Gram sums.

    Parameters
    ----------
    nx, ntheta : int
        Dimensions of ``z_f`` (nx × ntheta) and ``β`` (nx).
    capacity : int
        ``q`` in eq. (41), ≥ 1.
    selection : {"min_eig", "rank"}
        The selection rule (see the module docstring).
    novelty : float
        Minimum relative change of ``z_f`` from the last recorded point, ≥ 0.
    rank_tol : float
        An eigenvalue of ``S`` counts towards the rank when it exceeds
        ``rank_tol · λ_max(S)``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.estimator import HistoryStack
    >>> stack = HistoryStack(nx=2, ntheta=1, capacity=3)
    >>> theta = np.array([0.5])
    >>> for z in ([1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 0.0]):
    ...     zf = np.array(z).reshape(2, 1)
    ...     _ = stack.consider(zf, zf @ theta)
    >>> stack.size
    3
    >>> round(stack.relative_fit_error(theta), 12)
    0.0
    """

    def __init__(self, nx: int, ntheta: int, capacity: int = 20,
                 selection: Selection = "min_eig", novelty: float = 0.05,
                 rank_tol: float = 1e-9) -> None:
        capacity, selection, novelty = check_stack_settings(capacity, selection, novelty)
        rank_tol = float(rank_tol)
        if not (np.isfinite(rank_tol) and 0 < rank_tol < 1):
            raise ValueError(f"rank_tol must lie in (0, 1), got {rank_tol!r}")
        self.nx, self.ntheta, self.capacity = int(nx), int(ntheta), int(capacity)
        self.selection, self.novelty, self.rank_tol = selection, novelty, rank_tol
        self.version = 0  # bumped on every change of the stored data
        self.clear()

    # ------------------------------------------------------------------ state
    def clear(self) -> None:
        """Empty the stack (keeps the settings)."""
        q, n, p = self.capacity, self.nx, self.ntheta
        self.version += 1
        self._Z = np.zeros((q, n, p))
        self._B = np.zeros((q, n))
        self._G = np.zeros((q, p, p))
        self._g = np.zeros((q, p))
        self._t = np.full(q, -1, dtype=int)
        self.size = 0
        self._last = -1
        self._frozen = False
        self.S = np.zeros((p, p))
        self.b = np.zeros(p)
        self.bb = 0.0  # Σ β_i'β_i, for the stack's own residual
        self.lambda_min = 0.0
        self.lambda_max = 0.0
        self._v = np.eye(self.ntheta)[0]
        self._min_vGv = 0.0
        self.n_added = 0
        self.n_replaced = 0

    def _refresh_sums(self) -> None:
        # Recomputing the sums after a replacement (rare) avoids drift from repeated
        # add/subtract; additions stay incremental.
        n = self.size
        self.S = self._G[:n].sum(axis=0)
        self.b = self._g[:n].sum(axis=0)
        self.bb = float(np.einsum("ij,ij->", self._B[:n], self._B[:n]))
        self._refresh_eigs()

    def _refresh_eigs(self) -> None:
        S = self.S
        p = self.ntheta
        if p == 1:
            self.lambda_min = self.lambda_max = float(S[0, 0])
            v = np.ones(1)
        elif p == 2:
            self.lambda_min, self.lambda_max = eig_extremes(S)
            a, b, c = S[0, 0], S[0, 1], S[1, 1]
            # Eigenvector of λ_min from whichever row of (S − λ I) is better conditioned.
            v1 = np.array([b, self.lambda_min - a])
            v2 = np.array([self.lambda_min - c, b])
            v = v1 if v1 @ v1 >= v2 @ v2 else v2
            nv = float(np.sqrt(v @ v))
            v = v / nv if nv > 0 else np.array([1.0, 0.0])
        else:
            w, V = np.linalg.eigh(S)
            self.lambda_min, self.lambda_max = float(max(w[0], 0.0)), float(w[-1])
            v = V[:, 0]
        # Screening data for replacements: with v the unit λ_min eigenvector of S,
        # λ_min(S − G_j + G) ≤ v'(S − G_j + G)v = λ_min(S) − |Z_j v|² + |z_f v|², so a point
        # with |z_f v|² ≤ min_j |Z_j v|² cannot raise λ_min by any swap.
        self._v = v
        n = self.size
        if n:
            Zv = self._Z[:n] @ v
            self._min_vGv = float(np.min(np.einsum("ij,ij->i", Zv, Zv)))
        else:
            self._min_vGv = 0.0

    @property
    def screen_vector(self) -> NDArray[np.float64]:
        """Unit eigenvector of ``λ_min(S)``, used to screen replacement candidates."""
        return self._v

    @property
    def full(self) -> bool:
        """Whether the stack holds ``capacity`` samples."""
        return self.size == self.capacity

    @property
    def rank(self) -> int:
        """Numerical rank of ``S``."""
        if self.size == 0 or self.lambda_max <= 0:
            return 0
        tol = self.rank_tol * self.lambda_max
        if self.ntheta <= 2:
            return 1 + int(self.ntheta == 2 and self.lambda_min > tol)
        return int(np.sum(np.linalg.eigvalsh(self.S) > tol))

    @property
    def times(self) -> NDArray[np.int_]:
        """Sample indices ``t_i`` of the recorded points."""
        return self._t[:self.size].copy()

    @property
    def points(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Copies of the recorded ``z_f(t_i)`` (size, nx, p) and ``β(t_i)`` (size, nx)."""
        return self._Z[:self.size].copy(), self._B[:self.size].copy()

    def relative_fit_error(self, theta: NDArray[np.float64]) -> float:
        """``sqrt(Σ ||β_i − z_f(t_i) θ||² / Σ ||β_i||²)`` from the running sums (O(p²)).

        Parameters
        ----------
        theta : ndarray
            The parameters to test.

        Returns
        -------
        float
            The relative residual of the stack at ``theta``.
        """
        if self.bb <= 0:
            return 0.0
        r2 = self.bb - 2.0 * float(theta @ self.b) + float(theta @ self.S @ theta)
        return float(np.sqrt(max(r2, 0.0) / self.bb))

    # ------------------------------------------------------------------ selection
    def _novel(self, zf: NDArray[np.float64], d2: float | None, zz: float | None) -> bool:
        if zz is None:
            zz = float(np.vdot(zf, zf))
        if zz == 0.0:
            return False
        if self._last < 0:
            return True
        if d2 is None:
            d = zf - self._Z[self._last]
            d2 = float(np.vdot(d, d))
        return d2 >= self.novelty * self.novelty * zz

    def _store(self, j: int, zf, beta, G, g, t) -> None:
        self._Z[j] = zf
        self._B[j] = beta
        self._G[j] = G
        self._g[j] = g
        self._t[j] = t
        self._last = j
        self.version += 1

    def consider(self, zf: NDArray[np.float64], beta: NDArray[np.float64],
                 G: NDArray[np.float64] | None = None, g: NDArray[np.float64] | None = None,
                 t: int = -1, *, d2: float | None = None, zz: float | None = None,
                 vGv: float | None = None) -> bool:
        """Offer the pair ``(z_f, β)``; return True when it was recorded.

        ``G = z_f' z_f``, ``g = z_f' β``, ``zz = ||z_f||²`` and ``d2 = ||z_f − z_last||²``
        (``z_last`` the most recently recorded point) may be passed when the caller already
        has them, and ``vGv = ||z_f v||²`` with ``v`` = :attr:`screen_vector`; the arrays
        are copied, never kept.

        Parameters
        ----------
        zf : ndarray
            The filtered regressor ``z_f``, shape ``(nx, p)``.
        beta : ndarray
            The filtered target β, shape ``(nx,)``.
        G, g, d2, zz, vGv : optional
            The precomputed quantities above.
        t : int, optional
            The sample index recorded with the pair.

        Returns
        -------
        bool
            Whether the pair entered the stack.
        """
        if self._frozen or not self._novel(zf, d2, zz):
            return False
        if G is None:
            G = zf.T @ zf
        if g is None:
            g = zf.T @ beta
        if not self.full:
            self._store(self.size, zf, beta, G, g, t)
            self.size += 1
            self.S = self.S + G
            self.b = self.b + g
            self.bb += float(beta @ beta)
            self._refresh_eigs()
            self.n_added += 1
            if self.selection == "rank" and self.rank == self.ntheta:
                self._frozen = True
            return True
        if self.selection == "rank":
            # Full before reaching rank p: keep the newest data (FIFO), the only sensible
            # reading of "add all incoming data until rank p" with a bounded memory.
            j = int(np.argmin(self._t))
            self._store(j, zf, beta, G, g, t)
            self._refresh_sums()
            self.n_replaced += 1
            if self.rank == self.ntheta:
                self._frozen = True
            return True
        margin = 1e-12 * self.lambda_max
        if vGv is None:
            zv = zf @ self._v
            vGv = float(zv @ zv)
        if vGv <= self._min_vGv + margin:
            return False  # exact screen, see _refresh_eigs
        cand = batched_lambda_min(self.S + G - self._G)
        j = int(np.argmax(cand))
        # Strict improvement (beyond round-off) so that ties — e.g. a rank-deficient stack
        # where every swap gives λ_min = 0 — do not churn the stack.
        if cand[j] <= self.lambda_min * (1 + 1e-9) + margin:
            return False
        self._store(j, zf, beta, G, g, t)
        self._refresh_sums()
        self.n_replaced += 1
        return True
