"""Helpers of the numeric condensing: the sensitivities' block structure, and the square
roots of the constant Gauss–Newton Hessians."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


def batched_runs(blocks: list[tuple]) -> list[list[tuple]]:
    """Consecutive substitution blocks grouped into runs one batched matmul can do.

    Blocks join a run when they have the same shapes, columns and input columns, no row
    signs, their output rows, previous rows and gathered buffers follow each other, and
    none reads what the run writes (a batched matmul computes all outputs from the inputs
    before the call, so a chain — stage k+1 from stage k — must stay sequential).
    """
    runs: list[list[tuple]] = []
    for b in blocks:
        if runs and joins(runs[-1], b):
            runs[-1].append(b)
        else:
            runs.append([b])
    return runs


def joins(run: list[tuple], b: tuple) -> bool:
    """Whether block ``b`` continues ``run`` (see :func:`batched_runs`)."""
    a = run[-1]
    sl = (a[0], b[0], a[1], b[1], a[4], b[4], a[6], b[6])
    if not all(isinstance(x, slice) for x in sl) or a[8] is not None or b[8] is not None:
        return False
    if not (isinstance(a[3], slice) and a[3] == b[3] and a[2] == b[2]
            and a[5] == b[5] and a[7] == b[7] and a[5][1] > 0):
        return False
    out_lo, out_hi = run[0][0].start, b[0].stop
    reads_run = any(blk[1].start < out_hi and out_lo < blk[1].stop for blk in (*run, b))
    return (a[0].stop == b[0].start and a[1].stop == b[1].start
            and a[4].stop == b[4].start and a[6].stop == b[6].start
            and a[0].stop - a[0].start == a[5][0] and a[1].stop - a[1].start == a[5][1]
            and not reads_run)


def split_rows(view: NDArray, r: int, nrow: int, ncol: int, base: NDArray) -> NDArray:
    """``view`` (r·nrow × ncol, a strided view of ``base``) as an ``(r, nrow, ncol)`` view."""
    out = view.reshape(r, nrow, ncol)
    if not np.shares_memory(out, base):
        raise ValueError("a batched block is not a view of S")  # reshape copied
    return out


def row_blocks(rows: NDArray, rows_of: list[list[int]], is_z: NDArray) -> list[list[int]]:
    """``rows`` grouped into blocks that share no dependent variable (in row order)."""
    parent = list(range(len(rows)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owner: dict[int, int] = {}
    for i, r in enumerate(rows):
        for c in rows_of[int(r)]:
            if is_z[c]:
                continue
            if c in owner:
                parent[find(i)] = find(owner[c])
            else:
                owner[c] = i
    groups: dict[int, list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault(find(i), []).append(int(r))
    return sorted(groups.values(), key=lambda g: g[0])


def contiguous_runs(idx: NDArray) -> list[tuple[int, slice]]:
    """Sorted or not, ``idx`` cut where it stops counting up by one: ``(position in idx,
    slice)`` per run, so that ``X[idx]`` is read run by run without a gathered copy.

    Examples
    --------
    >>> contiguous_runs(np.array([3, 4, 5, 9, 10]))
    [(0, slice(3, 6, None)), (3, slice(9, 11, None))]
    """
    idx = np.asarray(idx, int)
    if not idx.size:
        return []
    cut = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [idx.size]])
    return [(int(a), slice(int(idx[a]), int(idx[b - 1]) + 1)) for a, b in zip(starts, stops,
                                                                              strict=True)]


def as_slice(idx: NDArray) -> NDArray | slice:
    """``idx`` as a slice when it is a contiguous increasing range (cheaper indexing)."""
    idx = np.asarray(idx, int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def psd_factor(sp: Any, M: NDArray, drop_below: float) -> Any:
    """A sparse ``Lᵀ`` (CSR) with ``Lᵀᵀ Lᵀ = M`` for a constant PSD matrix ``M``.

    Block by block (the connected components of ``M``'s pattern: the stages), by an
    eigendecomposition, so that ``Lᵀ S`` costs the blocks' size, not ``M``'s; eigenvalues
    at most ``drop_below`` (the full space's 1e-8 regularization) are dropped.
    """
    from scipy.sparse.csgraph import connected_components

    n = M.shape[0]
    pat = sp.csr_matrix(np.abs(M) > 0)
    ncomp, lab = connected_components(pat, directed=False)
    rows, cols, vals = [], [], []
    k = 0
    for c in range(ncomp):
        idx = np.flatnonzero(lab == c)
        blk = M[np.ix_(idx, idx)]
        if not np.any(blk):
            continue
        ev, V = np.linalg.eigh(0.5 * (blk + blk.T))
        if ev.min() < -1e-9 * max(1.0, ev.max()):
            raise ValueError("the Gauss–Newton Hessian is not positive semidefinite")
        for e, v in zip(ev, V.T, strict=True):
            if e > drop_below:
                nzv = np.flatnonzero(v)
                rows.extend([k] * nzv.size)
                cols.extend(idx[nzv].tolist())
                vals.extend((np.sqrt(e) * v[nzv]).tolist())
                k += 1
    return sp.csr_matrix((vals, (rows, cols)), shape=(k, n))


def step_views(S: NDArray, Ebuf: NDArray, Fbuf: NDArray, run: list[tuple]) -> tuple:
    """``(E, S_prev, S_out, S_out[.., inputs], F)`` views for a run of blocks.

    One block gives 2-D views; a run of ``r`` stacked blocks (the nominal and the
    learned trajectory of a stage: same shapes, adjacent rows and buffers) gives 3-D
    views of shape ``(r, ...)``, so that one batched ``matmul`` does the run.
    """
    r = len(run)
    rows_, prev, cols, zc, e_sl, e_shape, f_sl, f_shape, _ = run[0]
    for b in run:
        if (b[5][1] and not isinstance(b[1], slice)) or (
                b[7][1] and not isinstance(b[3], slice)):
            raise ValueError("a block's previous variables or inputs are not contiguous")
    if r == 1:
        out = S[rows_, cols]
        return (Ebuf[e_sl].reshape(e_shape) if e_shape[1] else None,
                S[prev, cols] if e_shape[1] else None, out,
                out[:, zc] if f_shape[1] else None,
                Fbuf[f_sl].reshape(f_shape) if f_shape[1] else None)
    nb, ncols = e_shape[0], cols.stop - cols.start
    out = split_rows(S[rows_.start:run[-1][0].stop, cols], r, nb, ncols, S)
    E = (Ebuf[e_sl.start:run[-1][4].stop].reshape(r, *e_shape)
         if e_shape[1] else None)
    Sp = (split_rows(S[prev.start:run[-1][1].stop, cols], r, e_shape[1], ncols, S)
          if e_shape[1] else None)
    F = (Fbuf[f_sl.start:run[-1][6].stop].reshape(r, *f_shape)
         if f_shape[1] else None)
    return E, Sp, out, out[:, :, zc] if f_shape[1] else None, F


def slack_need(built: Any, fopts: dict[str, Any]) -> tuple[Any, NDArray] | None:
    """The slack each softened row needs, as a buffered function of the condensed
    variables ``z`` and the parameters, and the slacks' positions in ``z`` (after the
    inputs, in ``idx_s``'s order); None without softened rows."""
    import casadi as ca

    from .buffered import Buffered
    from .compile import sx

    if built.need_fn is None or not built.idx_s.size:
        return None
    zs, ps = ca.SX.sym("z", built.idx_z.size), ca.SX.sym("p", built.n_p)
    need = Buffered(sx(ca.Function("rti_need", [zs, ps],
                                   [built.need_fn(built.w_of_z(zs, ps), ps)]), fopts))
    return need, np.arange(built.idx_u.size, built.idx_u.size + built.idx_s.size)


def raise_slacks(need: tuple[Any, NDArray], z: NDArray, p: NDArray) -> NDArray:
    """``z`` with each slack raised to what :func:`slack_need` says it needs, in place."""
    fn, pos = need
    fn.arg[0][:], fn.arg[1][:] = z, p
    fn()
    z[pos] = np.maximum(z[pos], fn.res[0])
    return z


def multiplier_gather(n_g: int, rows: NDArray, y_bounded: NDArray, iz: NDArray) -> NDArray:
    """Where the condensed QP's multipliers sit in the NLP's ``[λ_g; λ_x]``.

    ``[λ_c; λ_z]`` is ``[λ_g; λ_x]`` taken at the returned indices (and scattered back
    there): ``λ_c = [λ_g[rows]; λ_x[y_bounded]]``, ``λ_z = λ_x[iz]``; one ``np.take`` a
    call instead of a concatenation.

    Parameters
    ----------
    n_g : int
        The number of the NLP's rows.
    rows, y_bounded, iz : ndarray of int
        The kept rows, the bounded dependent variables and the free variables.

    Returns
    -------
    ndarray of intp

    Examples
    --------
    >>> import numpy as np
    >>> multiplier_gather(2, np.array([1]), np.array([2]), np.array([0])).tolist()
    [1, 4, 2]
    """
    return np.concatenate([rows, n_g + y_bounded, n_g + iz]).astype(np.intp)


def condensed_hessian(H: NDArray, Hzz: NDArray, S: NDArray, L: Any, Lt: Any,
                      chunks: list[tuple[slice, int]], lt: float) -> None:
    """``H = H_zz + (L S)ᵀ(L S) + λ_T (L_T S)ᵀ(L_T S)``, in place (the numeric core's step 3).

    ``chunks`` are row ranges of ``L S`` with the number of leading columns they touch
    (the block lower-triangular structure: each chunk's product skips the zero columns).

    Parameters
    ----------
    H : ndarray, shape (nz, nz)
        Written.
    Hzz : ndarray, shape (nz, nz)
        The Hessian's constant part.
    S : ndarray, shape (ny, nz)
        The sensitivities.
    L, Lt : scipy.sparse matrix
        Factors of the cost's and the terminal row's Gauss–Newton Hessians on ``y``.
    chunks : list of (slice, int)
    lt : float
        The terminal row's multiplier (≥ 0).

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> H = np.zeros((1, 1))
    >>> condensed_hessian(H, np.eye(1), np.ones((1, 1)), sp.csr_matrix([[2.0]]),
    ...                   sp.csr_matrix([[1.0]]), [(slice(0, 1), 1)], 4.0)
    >>> float(H[0, 0])  # 1 + 2² + 4 · 1²
    9.0
    """
    F = L @ S
    H[:] = Hzz
    for rows, m in chunks:
        Fc = F[rows, :m]
        H[:m, :m] += Fc.T @ Fc  # syrk: Fc.T is a view of Fc
    if lt > 0:
        Ft = np.sqrt(lt) * (Lt @ S)
        H += Ft.T @ Ft
