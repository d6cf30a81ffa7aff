"""The symbolically condensed QP data of the Gauss–Newton core (``solver="sqp"``)."""

from __future__ import annotations

from typing import Any

import casadi as ca

from ..builder import BuiltNLP
from .buffered import Buffered
from .compile import sx


def symbolic_qp_data(core: Any, built: BuiltNLP, p: Any, w: Any,
                     fopts: dict[str, Any]) -> Buffered:
    """The QP's ``H`` and ``A`` as one SX function of ``(w, p, λ_T⁺)`` (``"sqp"``), linked
    to the core's linearization (its inputs) and QP (its outputs).

    The same arithmetic as the core's ``_condense`` and ``_hessian`` — the forward
    substitution through the gap rows' Jacobian blocks, ``Hzz + (Lᵀ S)ᵀ(Lᵀ S) +
    λ_T⁺ (L_Tᵀ S)ᵀ(L_Tᵀ S)`` with only the lower triangle computed — written out
    symbolically once, so that an iteration costs one buffered call instead of tens
    of small numpy calls. The expression grows like N² nx² nu (sensitivities) and
    N³ nu² nx (the Gram): for small problems (:func:`~lbnmpc.mpc.solvers.auto_solver`). It reads
    the simulated ``w`` and ``p`` from the linearization's buffers and writes
    straight into the QP's ``h`` and ``a``.
    """
    import scipy.sparse as sp

    nlp = built.nlp
    jfn = ca.Function("sc_jw", [nlp["x"], nlp["p"]],
                      [ca.jacobian(nlp["g"], nlp["x"])]).expand()
    # at the linearization's simulated w (an input: the rollout is not redone here)
    w_in = ca.SX.sym("w", w.shape[0])
    J = jfn(w_in, p)
    if J.sparsity() != core.jac.fn.sparsity_out(0):
        raise ValueError("the constraint Jacobian's pattern changed under substitution")
    jpad = ca.vertcat(*[J.nz[i] for i in range(J.nnz())], ca.SX(0))
    Ev = jpad[core.e_map.tolist()] * ca.DM(core.e_sign)
    Fv = jpad[core.f_map.tolist()] * ca.DM(core.f_sign)
    ny, nz = core.ny, core.nz

    def idx(sl: Any, n: int) -> list[int]:
        return list(range(*sl.indices(n))) if isinstance(sl, slice) else [int(i) for i in sl]

    S = ca.SX(ny, nz)
    for rows_, prev, cols, zc, e_sl, e_shape, f_sl, f_shape, _ in core.blocks:
        r, cl = idx(rows_, ny), idx(cols, nz)
        out = ca.SX(len(r), len(cl))
        if e_shape[1]:  # numpy's row-major reshape is casadi's reshape transposed
            E = ca.reshape(Ev[idx(e_sl, Ev.shape[0])], e_shape[1], e_shape[0]).T
            out = ca.mtimes(E, S[idx(prev, ny), cl])
        if f_shape[1]:
            F = ca.reshape(Fv[idx(f_sl, Fv.shape[0])], f_shape[1], f_shape[0]).T
            zcl = idx(zc, len(cl))
            out[:, zcl] = out[:, zcl] + F
        S[r, cl] = out
    rows, y = core.rows.tolist(), core.y.tolist()
    Jr = J[rows, :]
    A = ca.vertcat(Jr[:, core.idx_z.tolist()] + ca.mtimes(Jr[:, y], S), S[core.sb.tolist(), :])

    def gram(M: Any) -> Any:
        if M.shape[0] == 0:
            return ca.SX(nz, nz)
        F = ca.mtimes(ca.DM(sp.csc_matrix(M)), S)
        return ca.tril(ca.mtimes(F.T, F))  # only the lower triangle is evaluated

    lt = ca.SX.sym("lam_t")
    Hl = ca.tril(ca.DM(core.Hzz)) + gram(core.L) + lt * gram(core.Lt)
    H = Hl + ca.tril(Hl, False).T
    qpd = Buffered(sx(ca.Function("sc_qp", [w_in, p, lt],
                                  [ca.densify(H), ca.densify(A)]), fopts))
    qpd.link_arg(0, core.lin.res[0])
    qpd.link_arg(1, core.lin.arg[1])
    qi = core.qp.i_in
    core.qp.link_arg(qi["h"], qpd.res[0])
    core.qp.link_arg(qi["a"], qpd.res[1])
    return qpd
