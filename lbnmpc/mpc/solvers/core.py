"""The one Gauss–Newton SQP core of the back-ends ``"sqp"``, ``"sqp-condensed"`` and
``"rti"``: linearization, condensing (symbolic or numeric), the dense QP, full steps, and
the convergence and residual checks.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..builder import BuiltNLP
from .adjoint_hessian import AdjointHessian, takes_adjoint
from .buffered import Buffered, buffered_conic, renew_quietly, vec
from .compile import sx
from .condensing import (
    as_slice,
    batched_runs,
    condensed_hessian,
    contiguous_runs,
    multiplier_gather,
    psd_factor,
    raise_slacks,
    row_blocks,
    slack_need,
    step_views,
)
from .fused import CURRENT, buffered_fused
from .process import quiet_casadi_stdout
from .qp import REPAIRS, complementarity, qp_choice, working_set_qp, zero_inactive
from .symbolic import symbolic_qp_data

#: Largest ``rows × dependent variables`` for which the numeric condensing keeps the
#: rows' state Jacobian dense (see :class:`~lbnmpc.mpc.solvers.core.GaussNewtonSQP`).
DENSE_JY_MAX = 50_000

#: SQP iterations after which the core checks every QP's status. Before, only a
#: non-finite step is checked and the convergence test judges the iterates — and the QP
#: whose multipliers a converged solve returns is always checked (pr and du do not see
#: the multipliers' signs).
QP_STATS_AFTER = 3

#: Relative size below which a multiplier of the cold (IPOPT) solution counts as inactive
#: at the next warm start, so the working-set shortcut guesses the active set, not every
#: row (on the chain nx = 48, N = 20 that step took 638 ms in qpOASES, then 22 ms).
ACTIVE_TOL = 1e-7

#: Status of a real-time iteration (``rti=True``) that stopped after its QPs with the
#: rows and bounds met to ``rti_tol``.
RTI_STATUS = "RTI_QP_Solved"


class GaussNewtonSQP:
    """Gauss–Newton SQP on the condensed NLP (dense QPs in z), our own loop.

    ``condensing="numeric"`` (``"sqp-condensed"``) condenses with numpy at every iteration
    (steps 2–3 below); ``condensing="symbolic"`` (``"sqp"``) has steps 2–3 written out as
    one SX function once (:func:`~lbnmpc.mpc.solvers.symbolic.symbolic_qp_data`) and
    sends the QPs straight to qpOASES.

    The free variables are ``z = (ũ, slacks)``; every other variable ``y`` (x_0, the
    nominal and learned trajectories, the last stage's slack carries) is fixed by the x_0
    and gap rows and simulated from ``z`` (builder's ``w_of_z``), so each iterate
    satisfies the dynamics exactly (single shooting). Per iteration:

    1. one buffered SX call at ``w(z)`` (the linearization ``lin``): ``w``, ``f``, ``g``,
       the Lagrangian gradient ``∇_z L`` (one reverse sweep), the QP's bounds and the
       convergence test's residuals; then the sparse ``∂g/∂w`` at that ``w`` (``jac``),
       linear in N to build and to evaluate;
    2. the sensitivities ``S = ∂y/∂z`` by forward substitution through the gap rows,
       stage by stage (``S_{k+1} = ∓(E_k S_k + F_k)`` with ``E_k``, ``F_k`` the gap rows'
       Jacobian blocks: ``A_k`` and ``B_k`` of both trajectories, one batched matmul per
       stage), O(N² nx² nu);
    3. the condensed QP: Hessian ``H_zz + (Lᵀ S)ᵀ(Lᵀ S) + λ_T⁺ (L_Tᵀ S)ᵀ(L_Tᵀ S)`` with
       ``L Lᵀ`` the (constant) Gauss–Newton Hessian of the cost on ``y`` and ``L_T L_Tᵀ``
       that of the terminal ellipsoid (a rank-``nx`` update), O(N³ nu² nx); rows
       ``J_z + J_y S`` (non-gap rows) and ``S`` (finite bounds on ``y``); the gradient
       ``∇_z f = ∇_z L − A_cᵀ λ_c``;
    4. the dense QP: with ``working_set`` on the previous working set by
       :func:`working_set_qp` when that is optimal (checked), else by qpOASES, which
       CasADi *hot-starts* from its previous working set (the same conic object across
       iterations and steps; rebuilt after a failed solve).

    Both trajectories of the LBNMPC are functions of ``z``: the QP has the ``N nu``
    inputs and the slacks whatever the number of trajectories. Full steps from the warm
    start; converged when bound and row violation ≤ ``tol_pr``, the condensed
    Lagrangian gradient ≤ ``tol_du`` (``sqpmethod``'s test), everything finite, the
    multipliers complementary (:func:`complementarity` ≤ ``tol_comp``) and the QP that
    gave them successful: the same KKT point as the full NLP. Cold starts (no
    multipliers) go to IPOPT.
    """

    def __init__(self, built: BuiltNLP, qp: str, fopts: dict[str, Any], tol_pr: float = 1e-8,
                 tol_du: float = 1e-6, max_iter: int = 50, slack_reg: float = 1e-8,
                 condensing: str = "numeric", working_set: bool | None = None,
                 rti: bool = False, rti_tol: float = 1e-5, rti_max_iter: int = 3,
                 rti_step_tol: float = np.inf, cold_max_iter: int = 0,
                 adjoint_hessian: bool | None = None) -> None:
        import scipy.sparse as sp

        #: Real-time iteration: stop after the first QP whose new point meets the rows
        #: and bounds to ``rti_tol`` (and moved no input more than ``rti_step_tol``), at
        #: most ``rti_max_iter`` QPs; the controller judges the point (its residual check).
        self.rti = bool(rti)
        self.rti_tol, self.rti_max_iter = float(rti_tol), int(rti_max_iter)
        self.rti_step_tol = float(rti_step_tol)
        self.n_u = int(built.idx_u.size)

        if condensing not in ("numeric", "symbolic"):
            raise ValueError(f"condensing must be 'numeric' or 'symbolic', got {condensing!r}")
        self.condensing = condensing
        # The working-set shortcut saves qpOASES's refactorization on large QPs; on the
        # small ones of the symbolic condensing qpOASES's hot start (~15 µs) is cheaper
        # than the shortcut's numpy calls (measured on the manipulator: 13 vs ~100 µs).
        self.working_set = (condensing == "numeric") if working_set is None else working_set
        assert built.w_of_z is not None and built.idx_z is not None
        assert built.hess_gn is not None and built.idx_g_x0 is not None
        nlp = built.nlp
        n_w, n_g = built.n_w, int(built.lbg.size)
        self.n_w, self.n_p, self.n_g = n_w, built.n_p, n_g
        self.idx_z = iz = np.asarray(built.idx_z, int)
        self.nz = nz = iz.size
        self.tol_pr, self.tol_du, self.max_iter = float(tol_pr), float(tol_du), int(max_iter)
        #: the largest ``min(|λ|, 1) ·`` distance of a row or bound with a nonzero
        #: multiplier to its side, at a converged point (see :func:`complementarity`)
        self.tol_comp = 1e-6
        # ---- the linearization: SX functions of (z, p) and of w, linear in N
        fg = ca.Function("nc_fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).expand()
        # The constraint Jacobian at w(z), evaluated only when a QP follows (not on the
        # convergence test that ends a solve)
        # (symbolic condensing reads only its sparsity: not compiled then)
        self.jac = Buffered(sx(ca.Function("nc_jac", [nlp["x"], nlp["p"]], [
            ca.jacobian(nlp["g"], nlp["x"])]), fopts if condensing == "numeric" else {}))
        z = ca.SX.sym("z", nz)
        p = ca.SX.sym("p", built.n_p)
        w = built.w_of_z(z, p)
        lin_out = fg(w, p)
        jsp = self.jac.fn.sparsity_out(0)
        jrow, jcol = (np.asarray(v, int) for v in jsp.get_triplet())
        nnz = jrow.size
        where = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(jrow, jcol, strict=True))}
        # ---- the dependent variables y, stage by stage, from the x0 and gap rows
        is_z = np.zeros(n_w, bool)
        is_z[iz] = True
        rows_of = [[] for _ in range(n_g)]
        for r, c in zip(jrow, jcol, strict=True):
            rows_of[int(r)].append(int(c))
        # Values of the constant ±1 entries (gap rows are y_{k+1} − F, σ_N − v, x_0 − x).
        w0 = np.zeros(n_w)
        jval = np.asarray(ca.Function("j0", [nlp["x"], nlp["p"]], [
            ca.jacobian(nlp["g"], nlp["x"])]).expand()(w0, np.zeros(built.n_p)))
        zpos_of = np.full(n_w, -1)
        zpos_of[iz] = np.arange(nz)
        crange: dict[int, tuple[int, int]] = {}  # columns of S a y variable can depend on
        blocks: list[tuple] = []
        order: list[int] = []                 # y in stage order
        pos = np.full(n_w, -1)                # position of a y variable in ``order``
        for k, rows in enumerate([built.idx_g_x0, *built.idx_g_gap]):
            new, sign = [], []
            for r in rows:
                cand = [c for c in rows_of[int(r)] if not is_z[c] and pos[c] < 0
                        and c not in new]
                if len(cand) != 1 or abs(abs(jval[int(r), cand[0]]) - 1.0) > 0:
                    raise ValueError(f"row {r} does not define one dependent variable "
                                     f"with coefficient ±1 (got {cand})")
                new.append(cand[0])
                sign.append(jval[int(r), cand[0]])
            start = len(order)
            order.extend(new)
            pos[new] = np.arange(start, len(order))
            if k == 0:  # x_0 − x = 0: x_0 is fixed, S = 0
                for j in range(start, len(order)):
                    crange[j] = (nz, 0)
                continue
            # Split the stage's rows into independent blocks (the nominal and the learned
            # trajectory do not share variables): each block is one small matmul over
            # the columns of S its variables can depend on (a prefix: inputs so far).
            for blk_rows in row_blocks(rows, rows_of, is_z):
                newb = [order[start + list(rows).index(r)] for r in blk_rows]
                prev = sorted({c for r in blk_rows for c in rows_of[int(r)]
                               if not is_z[c] and c not in new})
                zc = sorted({int(zpos_of[c]) for r in blk_rows for c in rows_of[int(r)]
                             if is_z[c]})
                lo = min([crange[pos[c]][0] for c in prev] + zc + [nz])
                hi = max([crange[pos[c]][1] for c in prev] + [j + 1 for j in zc] + [0])
                for c in newb:
                    crange[pos[c]] = (lo, hi)
                if hi <= lo:  # depends on nothing free (S stays 0)
                    continue
                e_map = np.array([[where.get((int(r), c), nnz) for c in prev]
                                  for r in blk_rows], int).reshape(len(blk_rows), len(prev))
                f_map = np.array([[where.get((int(r), int(iz[j])), nnz) for j in zc]
                                  for r in blk_rows], int).reshape(len(blk_rows), len(zc))
                sgn = np.array([sign[list(rows).index(r)] for r in blk_rows])
                blocks.append((pos[newb], pos[prev], lo, hi, np.array(zc, int) - lo,
                               e_map, f_map, -1.0 / sgn))
        if len(order) + nz != n_w:
            raise ValueError("some variables are neither free nor fixed by a gap row")
        self.y = y = np.array(order, int)
        self.ny = ny = y.size
        # Contiguous index sets become slices and the blocks of all stages are gathered
        # in one call: the loop then runs small matmuls and nothing else.
        self.blocks = []
        e_off = f_off = 0
        for out_pos, prev_pos, lo, hi, zc, e_map, f_map, nsign in blocks:
            ne, nf = e_map.size, f_map.size
            self.blocks.append((as_slice(out_pos), as_slice(prev_pos), slice(lo, hi),
                                as_slice(zc), slice(e_off, e_off + ne), e_map.shape,
                                slice(f_off, f_off + nf), f_map.shape,
                                None if np.all(nsign == -1.0) else nsign[:, None]))
            e_off += ne
            f_off += nf
            if not isinstance(self.blocks[-1][0], slice):  # a view is written in place
                raise ValueError("the dependent variables of a block are not contiguous")
        self.e_map = np.concatenate([b[5].ravel() for b in blocks] + [np.zeros(0, int)])
        self.f_map = np.concatenate([b[6].ravel() for b in blocks] + [np.zeros(0, int)])
        # S_{k+1} = −D⁻¹(E S_k + F): the row signs −D⁻¹ are folded into the gathered blocks
        self.e_sign = np.concatenate([np.broadcast_to(b[7][:, None], b[5].shape).ravel()
                                      for b in blocks] + [np.zeros(0)])
        self.f_sign = np.concatenate([np.broadcast_to(b[7][:, None], b[6].shape).ravel()
                                      for b in blocks] + [np.zeros(0)])
        self.Ebuf = np.zeros(self.e_map.size)
        self.Fbuf = np.zeros(self.f_map.size)
        self.jpad = np.zeros(nnz + 1)        # Jacobian nonzeros + a trailing structural 0
        self.S = np.zeros((ny, nz))          # ∂y/∂z
        # Persistent views, so that the loop over the blocks makes two numpy calls each
        # (it is bound by the per-call overhead at these sizes, not by the flops).
        self.steps = []
        for run in batched_runs(self.blocks):
            self.steps.append(step_views(self.S, self.Ebuf, self.Fbuf, run))
        # ---- rows kept: all but the x0 and gap rows; finite bounds on y become rows
        drop = np.zeros(n_g, bool)
        drop[np.concatenate([built.idx_g_x0, *built.idx_g_gap]).astype(int)] = True
        self.rows = rows_kept = np.flatnonzero(~drop)
        self.sb = np.array([j for j in range(ny) if np.isfinite(built.lbx[y[j]])
                            or np.isfinite(built.ubx[y[j]])], int)
        nr, nsb = rows_kept.size, self.sb.size
        # the bounded y rows of A copied run by run (a gathered copy into the QP's
        # column-major A took 0.74 ms per iteration at nx = 48, N = 20; the runs 0.25)
        self.sb_runs = [(nr + a, sl) for a, sl in contiguous_runs(self.sb)]
        self.nc = nc = nr + nsb
        # The linearization gives what needs no condensing: the QP's bounds (its outputs
        # are the QP's lba/uba/lbx/ubx buffers), the condensed Lagrangian's gradient (one
        # reverse sweep through the simulation, a few rollouts' cost) and the convergence
        # test's residuals, so the test after a step needs no condensing.
        lam_c, lam_z = ca.SX.sym("lam_c", nc), ca.SX.sym("lam_z", nz)
        # the NLP's own bounds in, gathered here (compiled: no numpy gather a call)
        lbx, ubx = ca.SX.sym("lbx", n_w), ca.SX.sym("ubx", n_w)
        lbg, ubg = ca.SX.sym("lbg", n_g), ca.SX.sym("ubg", n_g)
        ysb, rk = y[self.sb].tolist(), rows_kept.tolist()
        lbc, ubc = ca.vertcat(lbg[rk], lbx[ysb]), ca.vertcat(ubg[rk], ubx[ysb])
        lbz, ubz = lbx[iz.tolist()], ubx[iz.tolist()]
        cz = ca.vertcat(lin_out[1][rk], w[ysb])
        lag = lin_out[0] + ca.dot(lam_c, cz)
        viol = ca.vertcat(lbc - cz, cz - ubc, lbz - z, z - ubz, 0)
        # One reverse sweep, of the Lagrangian: the QP's ∇f = ∇L − A_cᵀ λ_c is recovered
        # in :meth:`_qp_data` from the rows the QP needs anyway (a second sweep for ∇f
        # was a third of this function's instructions).
        grad_lag = ca.gradient(lag, z)
        # FIN: a sum is NaN or ±inf when an entry is (barring overflow near 1e308, which
        # then reads as non-finite: conservative), so one float replaces four isfinite
        # tests of arrays (~2 µs each in numpy)
        fin = lin_out[0] + ca.sum1(w) + ca.sum1(lin_out[1]) + ca.sum1(grad_lag)
        self.lin = Buffered(sx(ca.Function("nc_lin", [z, p, lam_c, lam_z, lbx, ubx, lbg, ubg], [
            w, *lin_out, grad_lag, lbc - cz, ubc - cz, lbz - z, ubz - z,
            ca.mmax(viol), ca.norm_inf(grad_lag + lam_z), fin]), fopts,
            cache_bound=condensing == "numeric"))
        # One buffer for the multipliers the linearization (and the fused iteration)
        # read, filled by one gather from the caller's vectors
        self.lam_src = multiplier_gather(n_g, rows_kept, y[self.sb], iz)
        self.lam_buf = np.zeros(nc + nz)
        self.lin.link_arg(2, self.lam_buf[:nc])
        self.lin.link_arg(3, self.lam_buf[nc:])
        self.jac.link_arg(0, self.lin.res[0])  # J at the simulated w, same parameters
        self.jac.link_arg(1, self.lin.arg[1])
        sel = np.isin(jrow, rows_kept)
        rmap = np.full(n_g, -1)
        rmap[rows_kept] = np.arange(nr)
        zpos = np.full(n_w, -1)
        zpos[iz] = np.arange(nz)
        ent = np.flatnonzero(sel)
        on_z = is_z[jcol[ent]]
        # J_y (sparse, rows × y) with its data gathered from the Jacobian's nonzeros
        ey = ent[~on_z]
        self.jy_src = ey
        # Few kept rows (the terminal constraint, a few coupled rows): a dense J_y and one
        # gemm beat scipy's sparse product, whose call overhead was ~30 µs here.
        self.Jy_dense = (np.zeros((nr, ny)) if nr * ny <= DENSE_JY_MAX else None)
        self.jy_flat = rmap[jrow[ey]] * ny + pos[jcol[ey]]
        if self.Jy_dense is None:
            self.Jy = sp.csr_matrix((np.zeros(ey.size), (rmap[jrow[ey]], pos[jcol[ey]])),
                                    shape=(nr, ny))
            # csr_matrix sorts its entries: recover the order of ``ey`` in its data
            probe = sp.csr_matrix((np.arange(1, ey.size + 1, dtype=float),
                                   (rmap[jrow[ey]], pos[jcol[ey]])), shape=(nr, ny))
            self.jy_perm = ey[probe.data.astype(int) - 1]
        ez = ent[on_z]
        self.jz = (rmap[jrow[ez]], zpos[jcol[ez]], ez)
        # ---- the Gauss–Newton Hessian: constant cost part plus λ_T times the terminal's
        lam0 = np.zeros(n_g)
        H0 = np.asarray(ca.densify(built.hess_gn(w0, np.zeros(built.n_p), 1.0, lam0)))
        Ht = np.zeros_like(H0)
        self.i_row_term = -1
        if built.idx_g_terminal is not None:
            self.i_row_term = int(np.flatnonzero(rows_kept == built.idx_g_terminal)[0])
            lam1 = lam0.copy()
            lam1[built.idx_g_terminal] = 1.0
            Ht = np.asarray(ca.densify(built.hess_gn(w0, np.zeros(built.n_p), 1.0, lam1))) - H0
        Hzz = H0[np.ix_(iz, iz)].copy()
        # The trajectories without cost carry a 1e-8 regularization in the full space
        # (for the sparse QP solvers); condensed, z already has curvature from R, and
        # the slacks (linear penalty only) get ``slack_reg`` so that the QP is convex.
        dz = np.diag(Hzz).copy()
        Hzz[np.diag_indices(nz)] = np.where(dz <= 1e-7, slack_reg, dz)
        self.Hzz = Hzz
        if np.any(np.abs(H0[np.ix_(iz, y)]) > 0) or np.any(np.abs(Ht[np.ix_(iz, iz)]) > 0):
            raise ValueError("the Gauss–Newton Hessian couples inputs and states")
        L = psd_factor(sp, H0[np.ix_(y, y)], drop_below=1e-7)
        # Rows of Lᵀ S at stage k depend on the inputs up to k only (block lower
        # triangular): sorted by their last nonzero column and summed in 4 chunks,
        # (Lᵀ S)ᵀ(Lᵀ S) skips about half of the zero blocks' flops. Measured at
        # nx = 12, N = 20 it is no faster than one syrk (per-call overhead; 8 or 12
        # chunks were slower), so this is a wash at these sizes, kept for longer N.
        last = np.array([max((crange[int(j)][1] for j in L.indices[L.indptr[i]:L.indptr[i + 1]]),
                             default=0) for i in range(L.shape[0])], int)
        perm = np.argsort(last, kind="stable")
        self.L, last = L[perm], last[perm]
        n_chunks = min(4, max(1, L.shape[0]))
        edges = np.linspace(0, L.shape[0], n_chunks + 1).astype(int)
        self.chunks = [(slice(int(a), int(b)), int(last[b - 1])) for a, b in
                       zip(edges[:-1], edges[1:], strict=True) if b > a and last[b - 1] > 0]
        self.Lt = psd_factor(sp, Ht[np.ix_(y, y)], drop_below=0.0)
        # Large sparse state blocks (rule: :func:`takes_adjoint`): the adjoint Hessian
        self.adjoint = (AdjointHessian(self.blocks, self.e_map, self.f_map, nnz, self.S,
                                       self.Ebuf, self.Fbuf, self.L.T @ self.L,
                                       self.Lt.T @ self.Lt)
                        if condensing == "numeric"
                        and takes_adjoint(self.blocks, self.e_map, nnz, adjoint_hessian)
                        else None)
        # ---- the dense QP (qpOASES hot-starts from its previous working set)
        plugin, qopts = qp_choice(built, qp, dense=True)
        self.qp = buffered_conic("nc_qp", plugin, {"h": ca.Sparsity.dense(nz, nz),
                                                   "a": ca.Sparsity.dense(nc, nz)}, qopts)
        qi = self.qp.i_in
        self.qp.arg[qi["x0"]][:] = 0.0
        # column-major views of the QP's H and A buffers
        self.Hq = self.qp.arg[qi["h"]].reshape(nz, nz)
        self.Aq = self.qp.arg[qi["a"]].reshape(nz, nc).T
        for i, name in ((4, "lba"), (5, "uba"), (6, "lbx"), (7, "ubx")):
            self.qp.link_arg(qi[name], self.lin.res[i])
        #: the QP's gradient ∇_z f, written by :meth:`_qp_data`
        self.grad = self.qp.arg[qi["g"]]
        self.qpd: Buffered | None = None
        if condensing == "symbolic":
            self.qpd = symbolic_qp_data(self, built, p, w, fopts)
            self.Hq = self.qpd.res[0].reshape(nz, nz)
            self.Aq = self.qpd.res[1].reshape(nz, self.nc).T
        #: QPs solved from the previous working set (no qpOASES call), over the lifetime
        self.n_guessed = 0
        self.cold: Any = None
        #: Full steps a cold call (no multipliers) takes itself before handing over to
        #: :attr:`cold` (IPOPT); 0: straight to IPOPT.
        self.cold_max_iter = int(cold_max_iter)
        self._after_cold = False
        self._stats: dict[str, Any] = {}
        # RTI: softened rows the nonlinearity pushes past their bounds get their slack
        self.need = slack_need(built, fopts) if self.rti else None
        #: The symbolic core's iteration as one call (:mod:`~lbnmpc.mpc.solvers.fused`;
        #: not with qrqp, whose failures return 0) and its linearization at the new point
        self.fused = (buffered_fused(self, plugin, {"h": ca.Sparsity.dense(nz, nz),
                                                    "a": ca.Sparsity.dense(nc, nz)}, qopts)
                      if self.qpd is not None and not self.working_set
                      and plugin == "qpoases" else None)
        self.fused_lin = None if self.fused is None else self.fused.res[3:-1]
        if self.fused is not None:  # it reads the linearization's inputs, in place
            for i in range(8):
                self.fused.link_arg(i, self.lin.arg[i])

    def _qp_data(self, lam_a: NDArray) -> None:
        """The condensed QP's ``H``, ``A`` and ``g`` at the last linearization, into the QP.

        ``lam_a`` must be the row multipliers the linearization was evaluated with.
        """
        if self.qpd is None:
            self._condense()
            self._hessian(lam_a)
        else:
            self.qpd.arg[2][0] = self._terminal_multiplier(lam_a)
            self.qpd()
        # ∇f = ∇L − A_cᵀ λ_c (Aq.T is the C-ordered nz × nc buffer: one gemv)
        np.subtract(self.lin.res[3], self.Aq.T @ lam_a, out=self.grad)

    def _condense(self) -> None:
        """The condensed QP's gradient and rows at the last linearization, into the QP."""
        self.jac()
        jv = self.jac.res[0]
        self.jpad[:-1] = jv
        S, jp = self.S, self.jpad
        np.take(jp, self.e_map, out=self.Ebuf)
        np.multiply(self.Ebuf, self.e_sign, out=self.Ebuf)
        np.take(jp, self.f_map, out=self.Fbuf)
        np.multiply(self.Fbuf, self.f_sign, out=self.Fbuf)
        for E, prev, out, out_z, F in self.steps:
            if E is not None:
                np.matmul(E, prev, out=out)
            else:
                out.fill(0.0)
            if F is not None:
                np.add(out_z, F, out=out_z)
        nr = self.rows.size
        A = self.Aq
        if self.Jy_dense is not None:
            self.Jy_dense.flat[self.jy_flat] = jv[self.jy_src]
            A[:nr] = self.Jy_dense @ S
        else:
            self.Jy.data[:] = jv[self.jy_perm]
            A[:nr] = self.Jy @ S
        jr, jc, je = self.jz
        np.add.at(A, (jr, jc), jv[je])
        for off, sl in self.sb_runs:
            A[off:off + sl.stop - sl.start] = S[sl]

    def _terminal_multiplier(self, lam_a: NDArray) -> float:
        """The terminal row's multiplier in the Hessian: a negative (or NaN) estimate is 0,
        as it would make the Hessian indefinite (as in builder._gauss_newton_hessian)."""
        lt = float(lam_a[self.i_row_term]) if self.i_row_term >= 0 else 0.0
        return lt if lt > 0 else 0.0

    def _hessian(self, lam_a: NDArray) -> None:
        """The condensed Gauss–Newton Hessian at the last :meth:`_condense`, into the QP."""
        lt = self._terminal_multiplier(lam_a)
        if self.adjoint is not None:
            self.adjoint.hessian(self.Hzz, lt, self.Hq)
            return
        condensed_hessian(self.Hq, self.Hzz, self.S, self.L, self.Lt, self.chunks, lt)

    def __call__(self, **args: Any) -> dict[str, Any]:
        if args.get("lam_g0") is None or args.get("lam_x0") is None:
            # Cold (no multipliers): the core itself from the given start, at most
            # cold_max_iter full steps, then IPOPT's globalization if that did not converge.
            if self.cold_max_iter > 0 or self.cold is None:
                sol = self._solve(args, self.cold_max_iter if self.cold is not None
                                  else self.max_iter, rti=False)
                if self.cold is None or self._stats["return_status"] == "Solve_Succeeded":
                    self._stats["cold"] = "core"
                    return sol
            sol = self.cold(**args)
            self._after_cold = True
            self._stats = {**self.cold.stats(), "cold": "ipopt"}
            return sol
        return self._solve(args, self.max_iter, rti=self.rti)

    def _solve(self, args: dict[str, Any], max_iter: int, rti: bool) -> dict[str, Any]:
        """The loop (class docstring) from ``args`` (multipliers zero where absent)."""
        n_w, n_g = self.n_w, self.n_g
        la, r = self.lin.arg, self.lin.res
        w0 = vec(args["x0"], n_w)
        la[1][:] = vec(args["p"], self.n_p)
        p = la[1]
        la[4][:], la[5][:] = vec(args["lbx"], n_w), vec(args["ubx"], n_w)
        la[6][:], la[7][:] = vec(args["lbg"], n_g), vec(args["ubg"], n_g)
        lg, lx = args.get("lam_g0"), args.get("lam_x0")
        # lam_a, lam_z are the linearization's (and the fused iteration's) input buffers
        lam_a, lam_z = la[2], la[3]
        if lg is not None and lx is not None:
            np.take(np.concatenate((vec(lg, n_g), vec(lx, n_w))), self.lam_src,
                    out=self.lam_buf)
            if self._after_cold:  # IPOPT's multipliers: never exactly zero
                zero_inactive(lam_a, ACTIVE_TOL)
                zero_inactive(lam_z, ACTIVE_TOL)
            self._after_cold = False
        else:
            self.lam_buf.fill(0.0)
        z = w0[self.idx_z].copy()
        guessed0 = self.n_guessed
        qr, qo = self.qp.res, self.qp.i_out
        it, status = 0, "Maximum_Iterations_Exceeded"
        pr = du = np.inf
        qp_unread = False  # whether the multipliers come from a QP whose status is unread
        last_step = np.inf  # largest input move of the last QP step (rti_step_tol)
        fz = self.fused
        at_new = False  # the fused call has linearized at z already
        while True:
            status = "Maximum_Iterations_Exceeded"  # what this iteration ends as, unless...
            if at_new:
                r = self.fused_lin
            else:
                la[0][:] = z
                self.lin()
                r = self.lin.res
            pr, du = float(r[8][0]), float(r[9][0])
            finite = math.isfinite(r[10][0])  # w, f, g and ∇L (see FIN)
            if rti and it and (it >= self.rti_max_iter or (
                    pr <= self.rti_tol and last_step <= self.rti_step_tol)):
                status = RTI_STATUS if finite and math.isfinite(pr) else "Invalid_Number_Detected"
                if status == RTI_STATUS and qp_unread:
                    st = self.qp.buf.stats()
                    if not st.get("success", False):
                        status = f"QP_Failed ({st.get('return_status')})"
                break
            if pr <= self.tol_pr and du <= self.tol_du:
                # CasADi's mmax / norm_inf skip NaN entries (C fmax), so pr and du alone
                # would pass a point whose states, objective, rows or gradient are NaN.
                status = "Solve_Succeeded" if finite else "Invalid_Number_Detected"
                if status == "Solve_Succeeded" and qp_unread:
                    # pr and du do not see the multipliers' signs: the QP that gave them
                    # must have succeeded (read once per solve, the last QP only).
                    st = self.qp.buf.stats()
                    if not st.get("success", False):
                        status = f"QP_Failed ({st.get('return_status')})"
                comp = max(complementarity(lam_a, r[4], r[5]),
                           complementarity(lam_z, r[6], r[7]))
                if status != "Solve_Succeeded" or comp <= self.tol_comp:
                    break
                # Stationary and feasible, but a row with a nonzero multiplier is off the
                # side its sign says (a wrong working set): iterate on.
                status = "Multipliers_Not_Complementary"
            if not (math.isfinite(pr) and math.isfinite(du)):
                status = "Invalid_Number_Detected"
                break
            if it >= max_iter:
                break
            it += 1
            if fz is not None:  # QP data, QP, step and linearization in one call
                fa = fz.arg  # 0..7 are the linearization's inputs (linked)
                for i, j in enumerate(CURRENT, start=8):  # the linearization at z
                    fa[i][:] = r[j]
                with quiet_casadi_stdout():
                    fz()
                fr = fz.res
                zn = fr[0]
                ret = fz.buf.ret()  # nonzero: the QP failed (its later nodes did not run)
                if ret != 0 or not math.isfinite(fr[-1][0]):  # the QP's outputs (FIN)
                    status = (f"QP_Failed (the fused iteration returned {ret})" if ret else
                              "QP_Failed (non-finite output)")
                    if at_new:  # the failed call may have overwritten the current point's
                        self.lin()  # (its inputs still hold the current point)
                        r = self.lin.res
                    break
                if self.rti_step_tol < np.inf:
                    last_step = float(np.max(np.abs(zn[:self.n_u] - z[:self.n_u]),
                                             initial=0.0))
                z = la[0]
                z[:] = zn
                lam_a[:] = fr[1]
                lam_z[:] = fr[2]
                at_new, qp_unread = True, False
                continue
            self._qp_data(lam_a)
            guess = working_set_qp(self.Hq, self.grad, self.Aq, r[4], r[5], r[6], r[7],
                                    lam_a, lam_z, repairs=REPAIRS) if self.working_set else None
            if guess is not None:  # the previous active set is optimal: no qpOASES call
                self.n_guessed += 1
                dz, lam_a[:], lam_z[:] = guess
                last_step = float(np.max(np.abs(dz[:self.n_u]), initial=0.0))
                z = self._with_slacks(z + dz, p)
                qp_unread = False  # the shortcut checked the QP's KKT conditions itself
                continue
            with quiet_casadi_stdout():  # qpOASES's messages (see there)
                self.qp()
            dz, qla, qlx = qr[qo["x"]], qr[qo["lam_a"]], qr[qo["lam_x"]]
            if not (np.isfinite(dz).all() and np.isfinite(qla).all()
                    and np.isfinite(qlx).all()):
                status = "QP_Failed (non-finite output)"
                break
            # Reading the QP's statistics costs ~9 µs (a dict built in C++), a tenth of an
            # iteration here; every iterate faces the SQP's own convergence test, so they
            # are read once the solve runs long, and for the QP a converged solve ends on.
            qp_unread = it <= QP_STATS_AFTER
            if not qp_unread:
                st = self.qp.buf.stats()
                if not st.get("success", False):
                    status = f"QP_Failed ({st.get('return_status')})"
                    break
            last_step = float(np.max(np.abs(dz[:self.n_u]), initial=0.0))
            z = self._with_slacks(z + dz, p)
            lam_a[:] = qla
            lam_z[:] = qlx
        if status not in ("Solve_Succeeded", RTI_STATUS) and it:
            renew_quietly(self.qp if fz is None else fz)
        self._stats = {"return_status": status, "iter_count": it,
                       "success": status in ("Solve_Succeeded", RTI_STATUS), "pr_inf": pr,
                       "du_inf": du,
                       "qp_from_working_set": self.n_guessed - guessed0}
        lam_gx = np.zeros(n_g + n_w)  # scattered back where the gather took them
        lam_gx[self.lam_src] = self.lam_buf
        return {"x": r[0].copy(), "f": float(r[1][0]), "g": r[2].copy(),
                "lam_g": lam_gx[:n_g], "lam_x": lam_gx[n_g:]}

    def _with_slacks(self, z: NDArray, p: NDArray) -> NDArray:
        """RTI: raise each slack to what its softened rows need at ``z`` (else ``z``)."""
        return z if self.need is None else raise_slacks(self.need, z, p)

    def stats(self) -> dict[str, Any]:
        """The last call's ``return_status``, ``iter_count``, residuals and cold path."""
        return self._stats
