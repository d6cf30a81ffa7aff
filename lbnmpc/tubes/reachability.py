"""The tube sums ``C_k = ⊕_{j<k} A_K^j W``: how far the true state can drift from the
nominal one after ``k`` steps under the ancillary feedback ``u = ũ + K (x - x̄)``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix
from .box import Box
from .hpolytope import HPolytope
from .zonotope import Zonotope


def as_zonotope(W, name: str = "W") -> Zonotope:
    """``W`` (a Box or Zonotope) as a Zonotope; other sets raise TypeError."""
    if isinstance(W, Box):
        return W.to_zonotope()
    if isinstance(W, Zonotope):
        return W
    if isinstance(W, HPolytope):
        raise TypeError(f"{name} must be a Box or a Zonotope, got an HPolytope; pass "
                        f"{name}.interval_hull() (an outer approximation) instead")
    raise TypeError(f"{name} must be a Box or a Zonotope, got {type(W).__name__}")


def closed_loop_matrix(A_K: ArrayLike, dim: int, name: str = "A_K") -> NDArray[np.float64]:
    """``A_K`` checked to be square and to match the dimension of ``W``."""
    A = as_matrix(A_K, name)
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"{name} must be square, got shape {A.shape}")
    if A.shape[0] != dim:
        raise ValueError(f"dimension mismatch: {name} is {A.shape[0]}x{A.shape[1]}, "
                         f"W has dimension {dim}")
    return A


def generator_blocks(A: NDArray[np.float64], G: NDArray[np.float64], count: int
                     ) -> NDArray[np.float64]:
    """``[G, A G, A^2 G, ...]`` (``count`` blocks) as an array of shape ``(count, n, m)``.

    Each block is one product with the previous block, never a matrix power: ``count``
    small products instead of ``count`` powers, and no growth of rounding error from
    repeated squaring.
    """
    n, m = G.shape
    out = np.empty((count, n, m))
    if count == 0:
        return out
    out[0] = G
    for j in range(1, count):
        np.matmul(A, out[j - 1], out=out[j])
    return out


def reachable_tube(A_K: ArrayLike, W, N: int, reduce_order: float | None = None
                   ) -> list[Zonotope]:
    """The tube cross-sections ``[C_0, ..., C_N]`` with ``C_0 = {0}``,
    ``C_k = ⊕_{j<k} A_K^j W``.

    Exact as zonotopes (``C_k`` has ``k m`` generators for ``W`` with ``m``); a ``W`` with
    non-zero center shifts ``C_k`` by ``Σ_{j<k} A_K^j c_W``.

    Parameters
    ----------
    A_K : array_like, shape (n, n)
        Closed-loop matrix of the error dynamics, ``A + B K`` (convention ``u = K x``).
    W : Box or Zonotope
        Disturbance set (e.g. :attr:`DisturbanceBound.W`).
    N : int
        Horizon, >= 0.
    reduce_order : float, optional
        If given, each exact ``C_k`` is reduced (Girard) to at most ``reduce_order * n``
        generators — an outer approximation, so tightening with it stays safe.
    """
    Wz = as_zonotope(W)
    A = closed_loop_matrix(A_K, Wz.dim)
    if not isinstance(N, int | np.integer) or N < 0:
        raise ValueError(f"N must be a non-negative integer, got {N!r}")
    n, m = Wz.G.shape
    blocks = generator_blocks(A, Wz.G, int(N))
    # Generators of C_k are the first k blocks side by side: build them once, and let every
    # C_k be a read-only view of the first k m columns (O(N) memory, not O(N²)).
    G_all = np.ascontiguousarray(blocks.transpose(1, 0, 2).reshape(n, int(N) * m))
    G_all.setflags(write=False)
    centers = np.zeros((int(N) + 1, n))
    ck = Wz.c.copy()
    for k in range(1, int(N) + 1):
        centers[k] = centers[k - 1] + ck
        ck = A @ ck
    tube = []
    for k in range(int(N) + 1):
        Ck = Zonotope._trusted(centers[k], G_all[:, : k * m])
        if reduce_order is not None:
            Ck = Ck.reduce(reduce_order)
        tube.append(Ck)
    return tube
