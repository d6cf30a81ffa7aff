"""The condensed Gauss–Newton Hessian by the adjoint (backward) substitution, for plants
whose state Jacobian blocks are sparse.

The core (:class:`~lbnmpc.mpc.solvers.core.GaussNewtonSQP`) condenses ``y = M y + N z``
(``M``: the gap rows' state blocks ``E_k``; ``N``: their input blocks ``F_k``) into the
sensitivities ``S = (I − M)⁻¹ N`` and forms the Hessian ``Sᵀ C S`` (``C`` the constant
Gauss–Newton Hessian of the cost on ``y``) as the Gram of ``Lᵀ S``: O(N³ nu² nx) flops,
the largest part of an iteration at nx = 48, N = 20. The same matrix is

    Sᵀ C S = Nᵀ W,   W = (I − M)⁻ᵀ C S:

``W = C S`` (``C`` is block diagonal by stage), then backwards over the blocks
``W_prev += E_kᵀ W_out``, and ``Nᵀ W`` through ``F_kᵀ``; both with the blocks in CSR
form, so each costs a block's nonzeros times its columns instead of a Gram. Only the
lower triangle is used: the rows of H of block ``k``'s inputs need ``W`` only on the
columns up to block ``k``'s last (inputs up to stage k), and the rest is the mirror
image. The products are bound by
their memory traffic (scipy copies the strided blocks), not their flops: at nx = 48 the
Hessian takes 3.1 against the Gram's 3.7 ms, and the closed-loop step 13 % less.

The result equals the Gram's up to rounding (``tests/test_adjoint_hessian.py``
compares both, also on blocks that do not start at the first input). The
core takes this path when the blocks are large and sparse (:func:`takes_adjoint`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .condensing import as_slice, batched_runs, contiguous_runs

#: Largest share of structural nonzeros in the state blocks for the adjoint Hessian.
SPARSE_DENSITY_MAX = 0.15
#: Smallest mean state block (rows × previous variables) for the adjoint Hessian: on
#: small blocks the Gram's few large products cost less than many sparse products.
#: Measured on the chain's closed loop (``solver="auto"``, interleaved): blocks of
#: 48 × 48 (nx = 48, N = 20) 9.22 ms per step against 10.57 with the Gram; 32 × 32
#: (nx = 32, N = 20) 4.76 against 4.19, and 24 × 24 (nx = 24, N = 10) 0.84 against 0.66:
#: slower.
SPARSE_BLOCK_MIN = 2048


class AdjointHessian:
    """The condensed Hessian ``Hzz + Sᵀ (C + λ_T C_T) S`` by the adjoint substitution.

    Parameters
    ----------
    blocks : list of tuple
        The core's substitution blocks ``(out, prev, cols, zc, e_sl, e_shape, f_sl,
        f_shape, sign)`` (see ``GaussNewtonSQP``).
    e_map, f_map : ndarray
        Where each entry of the gathered state and input blocks comes from in the
        Jacobian's nonzeros; the index ``pad`` marks a structural zero.
    pad : int
        The index of the trailing structural zero.
    S : ndarray, shape (ny, nz)
        The sensitivities (read).
    Ebuf, Fbuf : ndarray
        The gathered, signed blocks (filled by the core's condensing).
    C, Ct : sparse matrix, shape (ny, ny)
        The Gauss–Newton Hessian of the cost on ``y`` (``Lᵀ L``), and the terminal row's
        per unit multiplier (``L_Tᵀ L_T``).
    """

    def __init__(self, blocks: list[tuple], e_map: NDArray, f_map: NDArray, pad: int,
                 S: NDArray, Ebuf: NDArray, Fbuf: NDArray, C: Any, Ct: Any) -> None:
        self.S, self.Ebuf, self.Fbuf = S, Ebuf, Fbuf
        ny, nz = S.shape
        self.W = np.zeros((ny, nz))
        self.Hy = np.zeros((nz, nz))
        self.runs = []
        for run in batched_runs(blocks):
            out = slice(run[0][0].start, run[-1][0].stop)
            prev = (run[0][1] if len(run) == 1 else
                    slice(run[0][1].start, run[-1][1].stop))
            cols, zc = run[0][2], run[0][3]
            nb, npv = run[0][5]
            nf = run[0][7][1]
            r = len(run)
            Et = et_idx = None
            if npv:
                e_lo = run[0][4].start
                mask = (e_map[e_lo:e_lo + r * nb * npv] != pad).reshape(r, nb, npv)
                Et, et_idx = _block_diagonal_t(mask, e_lo)
            Ft = ft_idx = None
            zcols = (slice(cols.start + zc.start, cols.start + zc.stop)
                     if isinstance(zc, slice) else cols.start + np.asarray(zc))
            if nf:
                f_lo = run[0][6].start
                fmask = (f_map[f_lo:f_lo + r * nb * nf] != pad).reshape(r * nb, nf)
                rr, cc = np.nonzero(fmask)
                Ft, ft_idx = _csr(cc, rr, f_lo + rr * nf + cc, (nf, r * nb))
            # W on the prefix of columns up to the block's last: a block whose first
            # column is past 0 (independent subsystems) still gets the columns of the
            # other inputs before its own, which its rows of H need in the lower triangle
            self.runs.append((out, prev, slice(0, cols.stop), zcols, Et, et_idx, Ft, ft_idx))
        # The lower triangle of Hy is complete (each of its rows on the columns up to
        # the row's block); the mask keeps it and half the diagonal, and H is that plus
        # its transpose.
        self.mask = np.tril(np.ones((nz, nz)), -1) + 0.5 * np.eye(nz)
        self.C_blocks = _blocks(C)
        self.Ct_blocks = _blocks(Ct)
        # W's rows that C does not write are zeroed before each pass (the terminal
        # row's term, when its multiplier is positive, is added on top)
        reached = np.zeros(ny, bool)
        diag, blks = self.C_blocks
        for where, _ in (*diag, *blks):
            reached[where] = True
        self.unreached = [sl for _, sl in contiguous_runs(np.flatnonzero(~reached))]

    def hessian(self, Hzz: NDArray, lam_t: float, H: NDArray) -> None:
        """``H = Hzz + Sᵀ (C + λ_T C_T) S`` at the current ``S`` and blocks, into ``H``.

        Parameters
        ----------
        Hzz : ndarray
            The constant Hessian on the free variables.
        lam_t : float
            The terminal row's multiplier (>= 0).
        H : ndarray
            Written.
        """
        S, W, Eb, Fb = self.S, self.W, self.Ebuf, self.Fbuf
        for sl in self.unreached:
            W[sl] = 0.0
        diag, blks = self.C_blocks
        for sl, w in diag:
            np.multiply(S[sl], w, out=W[sl])
        for where, M in blks:
            W[where] = M @ S[where]
        if lam_t > 0:
            tdiag, tblks = self.Ct_blocks
            for sl, w in tdiag:
                W[sl] += lam_t * (w * S[sl])
            for where, M in tblks:
                W[where] += lam_t * (M @ S[where])
        for out, prev, cols, _, Et, et_idx, _, _ in reversed(self.runs):
            if Et is not None:
                np.take(Eb, et_idx, out=Et.data)
                W[prev, cols] += Et @ W[out, cols]
        Hy = self.Hy
        Hy.fill(0.0)
        for out, _, cols, zcols, _, _, Ft, ft_idx in self.runs:
            if Ft is not None:
                np.take(Fb, ft_idx, out=Ft.data)
                Hy[zcols, cols] += Ft @ W[out, cols]
        np.multiply(Hy, self.mask, out=Hy)
        np.add(Hy, Hy.T, out=H)
        H += Hzz


def takes_adjoint(blocks: list[tuple], e_map: NDArray, pad: int, force: bool | None = None
                 ) -> bool:
    """Whether the core takes the adjoint Hessian: its state blocks' structural
    density at most :data:`SPARSE_DENSITY_MAX` and their mean size at least
    :data:`SPARSE_BLOCK_MIN` (``force`` decides when given).

    Examples
    --------
    >>> import numpy as np
    >>> blk = (slice(0, 48), slice(0, 48), slice(0, 3), slice(0, 1), slice(0, 2304),
    ...        (48, 48), slice(0, 48), (48, 1), None)
    >>> takes_adjoint([blk], np.where(np.eye(48).ravel() > 0, 0, 5), pad=5)
    True
    """
    if force is not None:
        return bool(force)
    sizes = [b[5][0] * b[5][1] for b in blocks if b[5][1]]
    if not sizes or np.mean(sizes) < SPARSE_BLOCK_MIN:
        return False
    return float(np.mean(e_map != pad)) <= SPARSE_DENSITY_MAX


def _csr(rows: NDArray, cols: NDArray, src: NDArray, shape: tuple[int, int]
         ) -> tuple[Any, NDArray]:
    """A CSR of pattern ``(rows, cols)`` with zero data, and the buffer index ``src`` of
    each stored entry in the CSR's own order (found by a probe: scipy sorts)."""
    probe = sp.csr_matrix((np.arange(1, rows.size + 1, dtype=float), (rows, cols)),
                          shape=shape)
    probe.sort_indices()
    order = probe.data.astype(int) - 1
    probe.data[:] = 0.0
    return probe, src[order]


def _block_diagonal_t(mask: NDArray, offset: int) -> tuple[Any, NDArray]:
    """The CSR of the transpose of the ``r`` blocks of ``mask`` (r, nb, npv) on the
    diagonal, with the gathered buffer's index of every stored entry."""
    r, nb, npv = mask.shape
    t, i, j = np.nonzero(mask)
    src = offset + (t * nb * npv + i * npv + j)
    return _csr(t * npv + j, t * nb + i, src, (r * npv, r * nb))


def _blocks(C: Any) -> tuple[list[tuple[slice, NDArray]], list[tuple[Any, NDArray]]]:
    """``C`` (sparse, symmetric) as its diagonal part (the singleton components of its
    pattern, as contiguous runs with their weights) and its dense blocks (the other
    components: ``(indices or slice, block)``)."""
    from scipy.sparse.csgraph import connected_components

    C = sp.csr_matrix(C)
    C.eliminate_zeros()
    ncomp, lab = connected_components(C, directed=False)
    diag = C.diagonal()
    singles, out = [], []
    for c in range(ncomp):
        idx = np.flatnonzero(lab == c)
        if idx.size == 1:
            if diag[idx[0]] != 0:
                singles.append(int(idx[0]))
        else:
            out.append((as_slice(idx), C[idx][:, idx].toarray()))
    s = np.array(sorted(singles), int)
    return [(sl, diag[sl][:, None].copy()) for _, sl in contiguous_runs(s)], out
