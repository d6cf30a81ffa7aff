"""One SQP iteration of the symbolic core as one CasADi call.

On the small problems of ``"sqp"`` and ``"rti"`` (symbolic condensing) an iteration's
arithmetic — the QP data, the dense QP, the linearization at the new point — takes about
18 µs on the manipulator, and the numpy glue between those calls (the gradient's
``Aᵀλ``, finiteness tests, the slack raise, copies) as much again. The fused iteration
is one MX Function of the same pieces::

    (H, A) = qp_data(w(z), p, max(λ_T, 0))
    dz, λ_a⁺, λ_z⁺ = QP(H, ∇L − Aᵀλ_a, A, bounds at z)
    z⁺ = z + dz, slacks raised to what the softened rows need (RTI)
    the linearization at (z⁺, λ_a⁺, λ_z⁺)

called through the buffer interface (:class:`~lbnmpc.mpc.solvers.buffered.Buffered`): the
same functions on the same inputs, so the iterates equal the unfused loop's to rounding
(``tests/test_solvers.py``). A failed QP makes the call return nonzero
(``Buffered.buf.ret()``) before the later nodes run; the core then stops with the QP's
status.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from .buffered import Buffered

#: The linearization's outputs the fused iteration takes at the current point: ``w``,
#: ``∇_z L`` and the QP's row bounds ``lbc − c, ubc − c``. Evaluating them again inside
#: the call cost 8 of 48 µs interpreted, 1 of 21 µs compiled (manipulator); the bounds on
#: ``z``, ``lbz − z`` and ``ubz − z``, it forms itself (the same operations as the
#: linearization's, two copies fewer an iteration).
CURRENT = (0, 3, 4, 5)


def fused_iteration(core: Any, conic: Any) -> ca.Function:
    """The fused iteration of ``core`` (a symbolic :class:`GaussNewtonSQP`) around
    ``conic`` (a dense ``ca.conic``), as an MX Function.

    Inputs are the linearization's (``z, p, λ_c, λ_z, lbx, ubx, lbg, ubg``) and then its
    outputs :data:`CURRENT` at ``z`` (``w``, ``∇L`` and the QP's row bounds); outputs
    ``z⁺, λ_a⁺, λ_z⁺``, the linearization's outputs at the new point, and last a scalar
    that is finite exactly when the QP's outputs are (their sum).

    Parameters
    ----------
    core : GaussNewtonSQP
        Supplies ``lin``, ``qpd``, ``need``, the sizes and the terminal row.
    conic : casadi.Function
        The dense QP solver (fresh memories: qpOASES hot-starts from what it keeps).

    Returns
    -------
    casadi.Function

    Examples
    --------
    >>> import casadi as ca, numpy as np
    >>> from lbnmpc import LBNMPC, design
    >>> from lbnmpc.plants import pendulum
    >>> core = LBNMPC(design(pendulum(), np.eye(2), 0.1, 5, verification=False),
    ...               solver="sqp", jit=False).solver.function
    >>> from lbnmpc.mpc.solvers import quiet_c_stdout
    >>> sp = {"h": ca.Sparsity.dense(core.nz, core.nz),
    ...       "a": ca.Sparsity.dense(core.nc, core.nz)}
    >>> with quiet_c_stdout():  # qpOASES prints its banner for a new memory
    ...     f = fused_iteration(core, ca.conic("qp", "qpoases", sp, {"printLevel": "none"}))
    >>> f.n_in() == 8 + len(CURRENT), f.n_out() == 4 + core.lin.fn.n_out()
    (True, True)
    """
    nz, nc = core.nz, core.nc
    lin, qpd = core.lin.fn, core.qpd.fn
    z, p = ca.MX.sym("z", nz), ca.MX.sym("p", core.n_p)
    lam_c, lam_z = ca.MX.sym("lam_c", nc), ca.MX.sym("lam_z", nz)
    # the NLP's bounds, as the linearization takes them
    bounds = [ca.MX.sym(lin.name_in(i), lin.sparsity_in(i)) for i in range(4, 8)]
    iz = [int(i) for i in core.idx_z]
    lbz, ubz = bounds[0][iz], bounds[1][iz]
    # the linearization at z, which the caller has (outputs CURRENT of ``lin``): passed
    # in, not evaluated again (one linearization an iteration, not two)
    cur = [ca.MX.sym(f"lin_{i}", lin.nnz_out(i)) for i in CURRENT]
    w, grad_lag, lo_c, up_c = cur
    lo_z, up_z = lbz - z, ubz - z
    # a negative (or NaN: C fmax) terminal multiplier is 0, as in _terminal_multiplier
    lt = ca.fmax(lam_c[core.i_row_term], 0) if core.i_row_term >= 0 else ca.MX(0)
    H, A = qpd(w, p, lt)
    sol = conic(h=H, g=grad_lag - ca.mtimes(A.T, lam_c), a=A, lba=lo_c, uba=up_c,
                lbx=lo_z, ubx=up_z)
    z_new = z + sol["x"]
    if core.need is not None:
        need_fn, pos = core.need
        need = need_fn.fn(z_new, p)
        a, b = int(pos[0]), int(pos[-1]) + 1  # contiguous (after the inputs)
        assert b - a == len(pos)
        s = z_new[a:b]
        # not fmax: C's fmax(NaN, need) is need, and a NaN step must stay NaN; one
        # elementwise node, not one per slack (MX nodes cost ~0.1 µs each here)
        z_new = ca.vertcat(z_new[:a], ca.if_else(s < need, need, s), z_new[b:])
    after = lin(z_new, p, sol["lam_a"], sol["lam_x"], *bounds)
    # the QP's outputs finite: NaN or ±inf in a sum when an entry is (as the core's FIN)
    fin = ca.sum1(sol["x"]) + ca.sum1(sol["lam_a"]) + ca.sum1(sol["lam_x"])
    return ca.Function("fused_iteration", [z, p, lam_c, lam_z, *bounds, *cur],
                       [z_new, sol["lam_a"], sol["lam_x"], *after, fin])


def buffered_fused(core: Any, plugin: str, sparsity: dict[str, Any],
                   opts: dict[str, Any]) -> Buffered:
    """:func:`fused_iteration` buffered, with a fresh QP solver on every
    :meth:`~lbnmpc.mpc.solvers.buffered.Buffered.renew` (a reset forgets the working set).

    Parameters
    ----------
    core : GaussNewtonSQP
    plugin, sparsity, opts
        The conic's plugin, sparsity and options (as
        :func:`~lbnmpc.mpc.solvers.buffered.buffered_conic` takes them).

    Returns
    -------
    Buffered

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design
    >>> from lbnmpc.plants import pendulum
    >>> core = LBNMPC(design(pendulum(), np.eye(2), 0.1, 5, verification=False),
    ...               solver="sqp", jit=False).solver.function
    >>> core.fused.fn.name()  # what the core builds with buffered_fused
    'fused_iteration'
    """
    def make() -> ca.Function:
        return fused_iteration(core, ca.conic("fused_qp", plugin, sparsity, opts))

    return Buffered(make(), remake=make)


__all__ = ["CURRENT", "buffered_fused", "fused_iteration"]
