"""Outer bound of the minimal robust positively invariant set ``F_∞ = ⊕_{j>=0} A_K^j W``.

After Raković, Kerrigan, Kouramas & Mayne (2005), "Invariant approximations of the
minimal robust positively invariant set", IEEE TAC 50(3): find the smallest ``s`` with
``A_K^s W ⊆ ε W``; then ``F_∞ ⊆ F(ε, s) = (1 - ε)^-1 ⊕_{j<s} A_K^j W``, the set is
robust positively invariant, and it is within ``ε (1 - ε)^-1 ||F_s||_∞`` of ``F_∞``.

A flat ``W`` (no interior — e.g. a model error that only enters the velocity rows)
never satisfies ``A^s W ⊆ ε W``. Then we apply the same theorem to the ``k``-step
system ``(A^k, F_k)``, ``F_k = ⊕_{j<k} A^j W`` with the smallest ``k`` that makes ``F_k``
full-dimensional: ``F_∞`` is also its mRPI set, ``A^s F_k ⊆ ε F_k`` gives
``A^s F_∞ ⊆ ε F_∞`` (sum the inclusion over ``A^{ik}``), hence the same outer bound and
error bound. Invariance for the one-step system is then not implied by the
construction; :attr:`MRPIBound.certified_rpi` says which case applied.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validate import positive
from ..sets import Zonotope
from .reachability import as_zonotope, closed_loop_matrix, generator_blocks

#: Default reduction order of :attr:`MRPIBound.reduced` (generators per dimension).
DEFAULT_REDUCE_ORDER = 10
_CHUNK = 64
_CHUNK_MAX = 4096


@dataclass(frozen=True, eq=False)
class MRPIBound:
    """Result of :func:`mrpi_outer`.

    Attributes
    ----------
    set : Zonotope
        ``F(ε, s) = (1 - ε)^-1 ⊕_{j<s} A_K^j W ⊇ F_∞`` (exact zonotope, ``s m``
        generators).
    s : int
        Number of terms.
    eps : float
        The ``ε`` with ``A_K^s F_k ⊆ ε F_k``.
    error_bound : float
        ``ε (1 - ε)^-1 max_i h_{F_s}(±e_i)``: ``set ⊆ F_∞ ⊕ {||x||_∞ <= error_bound}``.
    reduced : Zonotope
        ``set`` reduced (Girard) to ``reduce_order * n`` generators: still ``⊇ F_∞``,
        cheap to use, but not necessarily invariant.
    reduce_order : float
        Order used for ``reduced``.
    k : int
        Block length: 1 when ``W`` is full-dimensional (the original theorem), else the
        steps needed for ``⊕_{j<k} A_K^j W`` to become full-dimensional.
    certified_rpi : bool
        True when ``k == 1``: then ``A_K set ⊕ W ⊆ set`` holds by the theorem.
    spectral_radius : float
        Of ``A_K``.
    seconds : float
        Wall time of the computation.
    """

    set: Zonotope
    s: int
    eps: float
    error_bound: float
    reduced: Zonotope
    reduce_order: float
    k: int
    spectral_radius: float
    seconds: float

    @property
    def certified_rpi(self) -> bool:
        """True when ``k == 1``: then ``A_K set ⊕ W ⊆ set`` holds by the theorem."""
        return self.k == 1


def mrpi_outer(A_K: ArrayLike, W, eps: float = 1e-5, reduce_order: float | None = None,
               max_terms: int = 200_000) -> MRPIBound:
    """Outer approximation of the minimal RPI set of ``e+ = A_K e + w``, ``w ∈ W``.

    Parameters
    ----------
    A_K : array_like, shape (n, n)
        Schur-stable closed-loop matrix (``A + B K``). Spectral radius >= 1 raises
        ValueError.
    W : Box or Zonotope
        Disturbance set containing the origin in its relative interior.
    eps : float
        ``ε ∈ (0, 1)``: the smaller, the tighter (and the larger ``s``).
    reduce_order : float, optional
        Order of :attr:`MRPIBound.reduced`; default ``DEFAULT_REDUCE_ORDER``.
    max_terms : int
        Give up (ValueError) if ``s`` would exceed this.

    Returns
    -------
    MRPIBound
        The outer bound (exact zonotope), ``s``, ``eps``, the error bound and a reduced copy.

    Raises
    ------
    ValueError
        If ``eps`` is not in (0, 1), ``A_K`` is not Schur stable, ``W`` is a point or flat,
        or no ``s <= max_terms`` reaches ``eps``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> from lbnmpc.tubes import mrpi_outer
    >>> m = mrpi_outer(0.5 * np.eye(2), Box([-0.1, -0.1], [0.1, 0.1]))
    >>> m.certified_rpi, round(float(m.set.support([1.0, 0.0])), 4)   # 0.1 / (1 − 0.5)
    (True, 0.2)
    """
    t0 = time.perf_counter()
    eps = positive(eps, "eps")
    if eps >= 1:
        raise ValueError(f"eps must lie in (0, 1), got {eps}")
    Wz = as_zonotope(W)
    n = Wz.dim
    A = closed_loop_matrix(A_K, n)
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if rho >= 1:
        raise ValueError(f"mrpi_outer needs a Schur-stable A_K, but its spectral radius is "
                         f"{rho:.6g} >= 1; the sums ⊕ A_K^j W grow without bound (check the "
                         f"sign convention u = K x, A_K = A + B K)")
    G = Wz.G[:, np.any(Wz.G != 0, axis=0)]
    c = Wz.c
    m = G.shape[1]
    if m == 0:
        raise ValueError("W is a single point; its mRPI set is a point — use "
                         "reachable_tube or pass a W with generators")

    # Smallest k with F_k = ⊕_{j<k} A^j W full-dimensional.
    blocks = [G]
    k = 1
    while np.linalg.matrix_rank(np.hstack(blocks)) < n:
        if k >= n:
            raise ValueError(
                f"⊕ A_K^j W stays flat (rank {np.linalg.matrix_rank(np.hstack(blocks))} < {n})"
                f": the disturbance does not excite every mode, so no ε-inclusion exists; "
                f"add a small full-dimensional part to W (e.g. + Box.symmetric(1e-9 * ones))")
        blocks.append(A @ blocks[-1])
        k += 1
    Gk = np.hstack(blocks)
    ck = np.zeros(n)
    cj = c.copy()
    for _ in range(k):
        ck = ck + cj
        cj = A @ cj
    Fk = Zonotope._trusted(ck, Gk)
    Hk = Fk.to_hpolytope() if k > 1 or m != n else None
    if Hk is None:
        # A full-dimensional parallelotope W = c + G [-1,1]^n: facets are the rows of G^-1.
        Ginv = np.linalg.inv(G)
        H = np.vstack([Ginv, -Ginv])
        g = H @ ck + np.abs(H @ Gk).sum(axis=1)
    else:
        H, g = Hk.H, Hk.h
    if np.any(g <= 1e-14 * np.abs(H).sum(axis=1) * max(1.0, np.abs(Gk).max())):
        raise ValueError("mrpi_outer needs the origin in the interior of ⊕_{j<k} A_K^j W "
                         "(W must contain 0 in its relative interior)")

    # Walk s up in chunks: the test at s is h_{A^s F_k}(H_i) <= ε g_i, i.e. the support of
    # blocks s..s+k-1 (plus the shifted center) in every facet normal. A^1..A^L are built
    # once by repeated multiplication; each chunk of L blocks is then one batched product
    # from the last block computed, so the Python loop runs s / L times, not s times.
    # The chunk length doubles (up to _CHUNK_MAX) while no s is found, so a large s costs
    # O(log s + s / _CHUNK_MAX) iterations; A^{L+1}..A^{2L} = A^L (A^1..A^L).
    L = _CHUNK
    P = generator_blocks(A, np.eye(n), L + 1)[1:]  # A^1 .. A^L
    cap = int(max_terms) + k
    Ball = np.empty((cap, n, m))
    Ball[:k] = np.array(blocks)
    HB = np.empty((cap, H.shape[0]))  # ||H_i A^j G||_1 per block j
    HB[:k] = np.abs(H @ Ball[:k]).sum(axis=2)
    Cv = np.empty((cap, n))  # A^j c_{F_k}
    Cv[0] = ck
    for j in range(1, k):
        Cv[j] = A @ Cv[j - 1]
    filled, s_done, s = k, 0, 0
    while not s:
        new = min(L, cap - filled)
        if new <= 0:
            raise ValueError(f"mrpi_outer: no s <= max_terms={max_terms} gives A_K^s W ⊆ "
                             f"{eps:g} W (spectral radius {rho:.6g}); raise eps or max_terms")
        Ball[filled:filled + new] = P[:new] @ Ball[filled - 1]
        Cv[filled:filled + new] = P[:new] @ Cv[filled - 1]
        HB[filled:filled + new] = np.abs(H @ Ball[filled:filled + new]).sum(axis=2)
        filled += new
        cand = np.arange(s_done + 1, filled - k + 1)
        cand = cand[cand <= max_terms]
        window = sum(HB[cand + i] for i in range(k))  # direct sums: no cancellation
        ok = np.all(Cv[cand] @ H.T + window <= eps * g, axis=1)
        if ok.any():
            s = int(cand[np.argmax(ok)])
        s_done = filled - k
        if not s and L < _CHUNK_MAX:
            P = np.concatenate([P, P[-1] @ P])
            L *= 2
    scale = 1.0 / (1.0 - eps)
    # Scaled generators of F in one pass (no unscaled copy); the row sums for the error
    # bound straight from the blocks.
    Fs = np.empty((n, s, m))
    np.multiply(Ball[:s].transpose(1, 0, 2), scale, out=Fs)
    Gsum = np.abs(Ball[:s]).sum(axis=(0, 2))
    cs = np.zeros(n)
    cj = c.copy()
    for _ in range(s) if np.any(c) else ():
        cs = cs + cj
        cj = A @ cj
    F = Zonotope._trusted(scale * cs, Fs.reshape(n, s * m))
    r_inf = max(float(np.max(np.abs(cs) + Gsum)), 0.0)
    order = DEFAULT_REDUCE_ORDER if reduce_order is None else float(reduce_order)
    reduced = F.reduce(order)
    return MRPIBound(set=F, s=s, eps=eps, error_bound=eps * scale * r_inf, reduced=reduced,
                     reduce_order=order, k=k, spectral_radius=rho,
                     seconds=time.perf_counter() - t0)
