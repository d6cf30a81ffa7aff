"""The tube sums ``C_k = ⊕_{j<k} A_K^j W``: how far the true state can drift from the
nominal one after ``k`` steps under the ancillary feedback ``u = ũ + K (x - x̄)``."""

from __future__ import annotations

import operator
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..sets import Box, HPolytope, Zonotope
from ..sets.base import fast_matrix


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
    A = fast_matrix(A_K, name)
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


def stacked_blocks(A: NDArray[np.float64], M: NDArray[np.float64], count: int
                   ) -> NDArray[np.float64]:
    """``[M, A M, A^2 M, ...]`` (``count`` blocks side by side), shape ``(n, count * p)``.

    By doubling: with the first ``k`` blocks known, ``A^k [M, ..., A^{k-1} M]`` gives
    the next ``k`` in one product, and ``A^{2k} = A^k A^k``. So ``log2(count)`` products
    instead of ``count`` (Python-level overhead dominates for small ``n``); the rounding
    error of a block ``A^j M`` stays of the order ``j`` unit roundoffs, as for the
    one-step recursion.
    """
    n, p = M.shape
    # Built transposed, (count p, n) with block j = (A^j M)', so that every product
    # reads and writes contiguous rows: block rows times (A')^k.
    out = np.empty((count * p, n))
    if count == 0:
        return out.T
    out[:p] = M.T
    AT = A.T  # a transposed view: BLAS takes it as is
    if count <= 6:  # one product per block is no more products than doubling here
        for j in range(1, count):
            np.dot(out[(j - 1) * p: j * p], AT, out=out[j * p:(j + 1) * p])
        return out.T
    k, P = 1, AT
    while k < count:
        c = min(k, count - k)
        np.dot(out[: c * p], P, out=out[k * p:(k + c) * p])
        k += c
        if k < count:
            P = P.dot(P)
    return out.T


class ReachableTube(Sequence):
    """The tube ``[C_0, ..., C_N]`` returned by :func:`reachable_tube`: a read-only
    sequence of :class:`Zonotope` (``len``, indexing with negative indices and slices,
    iteration).

    All ``C_k`` share one generator array (``C_k`` has the first ``k m`` columns), and a
    ``C_k`` object is only built when it is first accessed (then cached, so ``tube[k] is
    tube[k]``).
    """

    def __init__(self, G_all: NDArray[np.float64], centers: NDArray[np.float64] | None,
                 m: int, N: int, reduce_order: float | None = None) -> None:
        n = G_all.shape[0]
        self._G = G_all
        self._centers = centers  # None: every center is 0
        self._zero = None
        if centers is None:
            self._zero = np.zeros(n)
            self._zero.setflags(write=False)
        self._m = m
        self._len = N + 1
        self._reduce_order = reduce_order
        self._cache: list[Zonotope | None] = [None] * (N + 1)

    def __len__(self) -> int:
        return self._len

    def _build(self, k: int) -> Zonotope:
        c = self._zero if self._centers is None else self._centers[k]
        Z = Zonotope._wrap(c, self._G[:, : k * self._m])
        if self._reduce_order is not None:
            Z = Z.reduce(self._reduce_order)
        self._cache[k] = Z
        return Z

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(self._len))]
        try:
            k = operator.index(k)
        except TypeError:
            raise TypeError(f"tube indices must be integers or slices, not "
                            f"{type(k).__name__}") from None
        if k < 0:
            k += self._len
        if not 0 <= k < self._len:
            raise IndexError(f"tube index out of range (the tube has {self._len} sets)")
        Z = self._cache[k]
        return self._build(k) if Z is None else Z

    def __iter__(self) -> Iterator[Zonotope]:
        cache = self._cache
        for k in range(self._len):
            Z = cache[k]
            yield self._build(k) if Z is None else Z

    def __repr__(self) -> str:
        return (f"ReachableTube(N={self._len - 1}, dim={self._G.shape[0]}, "
                f"generators per step={self._m})")


def reachable_tube(A_K: ArrayLike, W, N: int, reduce_order: float | None = None
                   ) -> ReachableTube:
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

    Returns
    -------
    ReachableTube
        A sequence of ``N + 1`` :class:`Zonotope` (indexable, ``len``, iterable); the
        ``C_k`` share one generator array and are built on first access.

    Raises
    ------
    ValueError
        If ``N`` is not a non-negative integer.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> from lbnmpc.tubes import reachable_tube
    >>> C = reachable_tube(0.5 * np.eye(2), Box([-0.1, -0.1], [0.1, 0.1]), 3)
    >>> [round(float(Ck.support([1.0, 0.0])), 6) for Ck in C]   # 0, 0.1, 0.15, 0.175
    [0.0, 0.1, 0.15, 0.175]
    """
    if type(W) is Box:
        c, G = W._center_generators()
    else:
        Wz = as_zonotope(W)
        c, G = Wz.c, Wz.G
    n, m = G.shape
    A = closed_loop_matrix(A_K, n)
    if not isinstance(N, int | np.integer) or N < 0:
        raise ValueError(f"N must be a non-negative integer, got {N!r}")
    N = int(N)
    if any(c.tolist()):
        # Carry the center as an extra column: block j is A^j [G, c].
        blocks = stacked_blocks(A, np.hstack([G, c[:, None]]), N).reshape(n, N, m + 1)
        G_all = np.ascontiguousarray(blocks[:, :, :m].reshape(n, N * m))
        centers = np.zeros((N + 1, n))
        np.cumsum(blocks[:, :, m].T, axis=0, out=centers[1:])
        centers.setflags(write=False)
    else:
        G_all = stacked_blocks(A, G, N)
        centers = None
    # Every C_k is a read-only view of the first k m columns (O(N) memory, not O(N²)).
    G_all.setflags(write=False)
    tube = ReachableTube(G_all, centers, m, N, reduce_order)
    if reduce_order is not None:  # reduce (and check the order) now, as a list would
        for k in range(N + 1):
            tube._build(k)
    return tube
