"""Evaluate a CasADi Function on many points with one mapped call on numpy buffers.

The offline design evaluates its functions (the regressor z, the remainder r, the decrease
function of condition (ii)) on 10⁴–10⁵ sampled points. A mapped CasADi call computes
them in C, but passing numpy arrays in and out converts them to and from ``DM``, and at
nx = 24 that conversion costs ten times the evaluation itself. :class:`BatchEval`
binds caller-owned numpy buffers to the mapped Function once
(``Function.buffer()``), so a batch costs the evaluation only. The values are
bitwise those of the ``DM`` path: the same compiled evaluation on the same inputs.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

#: Older CasADi has no ``Function.buffer``: fall back to the ``DM`` path there.
_HAS_BUFFER = hasattr(ca.Function, "buffer")


class BatchEval:
    """``f`` on many points: ``f(*args)`` per row, in chunks of ``chunk`` points.

    Every input of ``f`` must be a dense column vector. Inputs are passed as arrays of
    shape ``(n, size_i)`` (one point per row); each output comes back as an array of
    shape ``(n, nnz_j)``: the *structural nonzeros* of output ``j`` at each point, in
    CasADi's column-major order (``f.sparsity_out(j)``) — for a dense column output these
    are simply its entries, and for a sparse matrix output (the regressor ``z``) only
    the entries that can be nonzero are computed and copied.

    One mapped Function (and its buffers) of ``chunk`` points is built once; a last,
    partial chunk is padded with copies of its first point, so no second map is built.

    Parameters
    ----------
    f : casadi.Function
    chunk : int
        Points per mapped call (memory: ``chunk · (Σ size_in + Σ nnz_out)`` doubles).
    """

    def __init__(self, f: ca.Function, chunk: int) -> None:
        for i in range(f.n_in()):
            sp = f.sparsity_in(i)
            if sp.size2() != 1 or not sp.is_dense():
                raise ValueError(f"BatchEval needs dense column inputs; input {i} of "
                                 f"{f.name()} is {sp.size1()}x{sp.size2()} with {sp.nnz()} "
                                 f"nonzeros")
        self.f = f
        self.chunk = int(chunk)
        self.size_in = [f.size1_in(i) for i in range(f.n_in())]
        self.nnz_out = [f.nnz_out(j) for j in range(f.n_out())]
        # Mapped, output j is the horizontal concatenation of its copies: its nonzeros
        # (column-major) are output j's nonzeros point after point — the buffer layout
        # below, for a sparse matrix output (the regressor z) as for a dense column.
        self.fmap = f.map(self.chunk)
        # Row-major (chunk, size) arrays are the column-major (size, chunk) matrices
        # CasADi reads and writes: no transposes on either side.
        self._in = [np.zeros((self.chunk, n)) for n in self.size_in]
        self._out = [np.zeros((self.chunk, n)) for n in self.nnz_out]
        self._run = None
        if _HAS_BUFFER:
            buf, run = self.fmap.buffer()
            for i, a in enumerate(self._in):
                buf.set_arg(i, memoryview(a.reshape(-1)))
            for j, a in enumerate(self._out):
                buf.set_res(j, memoryview(a.reshape(-1)))
            self._buf, self._run = buf, run  # the buffer must outlive its bindings

    def _eval_chunk(self) -> None:
        if self._run is not None:
            self._run()
            if self._buf.ret() != 0:
                raise RuntimeError(f"evaluation of {self.f.name()} failed "
                                   f"(return code {self._buf.ret()})")
            return
        res = self.fmap(*[a.T for a in self._in])
        res = [res] if len(self._out) == 1 else list(res)
        for a, r in zip(self._out, res, strict=True):
            a[:] = np.asarray(ca.DM(r).nonzeros(), dtype=float).reshape(a.shape)

    def __call__(self, *args: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        """Outputs at the rows of ``args`` (each ``(n, size_i)``): a list of ``(n, nnz_j)``."""
        arrs = [np.asarray(a, dtype=float) for a in args]
        if len(arrs) != len(self._in):
            raise ValueError(f"{self.f.name()} takes {len(self._in)} inputs, got {len(arrs)}")
        n = arrs[0].shape[0]
        for a, size in zip(arrs, self.size_in, strict=True):
            if a.shape != (n, size):
                raise ValueError(f"expected shape ({n}, {size}), got {a.shape}")
        out = [np.empty((n, m)) for m in self.nnz_out]
        for a in range(0, n, self.chunk):
            b = min(n, a + self.chunk)
            for buf, x in zip(self._in, arrs, strict=True):
                buf[: b - a] = x[a:b]
                if b - a < self.chunk:  # pad with a valid point (its values are dropped)
                    buf[b - a:] = x[a]
            self._eval_chunk()
            for o, buf in zip(out, self._out, strict=True):
                o[a:b] = buf[: b - a]
        return out


__all__ = ["BatchEval"]
