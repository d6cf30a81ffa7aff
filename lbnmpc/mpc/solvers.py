"""Solver back-ends selectable by name, each built once from a :class:`BuiltNLP`.

Every back-end is returned as a :class:`SolverChoice` whose ``function`` is called like
a CasADi ``nlpsol`` (keyword arguments ``x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0``;
result dict with ``x, f, g, lam_x, lam_g``) and has ``stats()`` with ``return_status``
and ``iter_count``. All of them

* take the initial guess as given (the controller puts the measured state into the
  guess of ``x_0`` — fixed by an equality, it matters only for the first linearization,
  which for a real-time iteration is the only one — and keeps the slack carries
  consistent);
* evaluate the NLP in SX (``expand``);
* call CasADi through its buffer interface (preallocated numpy arrays): a plain
  ``Function.__call__`` converts every numpy argument to a DM, which on a problem this
  small cost more than the solve itself (``benchmarks/bench_mpc.py`` times the step).

Names
-----
Kept (robust on the test problems: IPOPT's solution, no fallbacks on the manipulator's
soft-terminal LBNMPC run):

``"auto"`` (the controller's default)
    ``"sqp"`` while ``nx · N · nu <= AUTO_DENSE_MAX``, else ``"sqp-hpipm"``
    (:func:`auto_solver`; the crossover is measured by ``benchmarks/bench_scale.py``).
``"ipopt"``
    Interior point, exact Hessian (robust reference).
``"sqp"``
    Gauss–Newton SQP (CasADi ``sqpmethod``, full steps) on the *condensed* NLP: the
    states are simulated from the inputs (builder's ``w_of_z``), leaving the N·nu
    inputs and the slacks (16–22 variables here), whose dense QPs ``qpOASES`` solves in
    tens of µs. The Gauss–Newton Hessian is ``J_wᵀ H_GN J_w`` with
    ``H_GN`` of :func:`~lbnmpc.mpc.builder._gauss_newton_hessian`. Iterated to
    convergence (``tol_pr`` 1e-8; ``tol_du`` 1e-6 on the scaled objective, whose slack
    penalty puts gradients at O(1e3)); same minimizer as the full NLP.
``"sqp-hpipm"``
    Gauss–Newton SQP on the full multiple-shooting NLP, our own loop (:class:`_SparseSQP`:
    one buffered SX linearization and one buffered QP per iteration, full steps, the
    tolerances of ``"sqp"``), the QPs solved by HPIPM (Riccati interior point: linear in
    N) with CasADi's automatic detection of the stage structure. Its cost grows with
    the stage size, not with the dense condensed rows, so it wins on large problems.
    Cold starts as ``"sqp"``.
``"rti"``
    Real-time iteration on the condensed NLP: one Gauss–Newton QP (``qpOASES``) from
    the shifted previous solution; another one (up to ``rti_max_iter`` = 3) only while
    the new point violates a hard row by more than ``rti_tol`` = 1e-5 (with hard
    tightened state bounds a single step leaves O(|Δu|²) violations that the
    controller's check would reject). ``rti_step_tol`` (default off) also iterates
    while an input moves more than that. The first call, and any call without
    multipliers (after a fallback), is solved to convergence by IPOPT (RTI
    initialization), as the cold starts of ``"sqp"`` are.

Experimental (:data:`EXPERIMENTAL`; an :class:`ExperimentalSolverWarning` when built):

``"sqp-qrqp"``
    The same with the active-set ``qrqp`` (a proximal 1e-4 on the slacks stops most of
    its cycling on the dense QPs). Slower than qpOASES here and less robust: qrqp still
    hits its iteration limit on some dense QPs (reported; the controller falls back).
``"sqp-ms"``
    ``sqpmethod`` on the full multiple-shooting NLP with the sparse ``qrqp`` (it cycles
    on some QPs with O(1e3) multipliers).
``"sqp-exact"``
    ``sqpmethod`` + ``qrqp`` with the exact (regularized) Hessian. Diagnostic only: on
    the manipulator the exact Hessian is strongly indefinite (multiplier × dynamics
    curvature) and it does not converge.
``"fatrop"``
    The structure-exploiting interior-point NLP solver (exact Hessian) on the stage
    structure. Converges on the nominal NMPC; on the soft-terminal LBNMPC it stalls
    under heavy inertia regularization near the step where the slack reaches zero, and
    the controller falls back (reported).
``"rti-qrqp"``
    The same with ``qrqp`` (same caveat: occasional QP failures, reported as fallbacks).
``"sqp-codegen"``
    ``"sqp-qrqp"`` generated as one C function, compiled with the system C compiler and
    cached on disk by the hash of the generated code (:func:`compile_cached`: seconds
    once, milliseconds afterwards). A compiled function has no solver statistics, so
    its status comes from our own check of the returned point: the constraint
    residuals and the stationarity of the Lagrangian (see :class:`_Compiled`).

``jit=True`` compiles the SX functions of ``"sqp"``/``"rti"`` (Hessian, Jacobian oracle,
linearization, result map) through the same cache; for the others it sets CasADi's
``jit`` options (recompiled at every build).

Known traps (issue 6): osqp is not offered (its ADMM accuracy, ~1e-4, is too low for
the SQP to converge); hpipm gets no manual stage structure (``N, nx, nu, ng``: with it
every LBNMPC QP hit hpipm's iteration limit and the nominal one got a wrong step — the
plugin wants ``−I`` on ``x_{k+1}``, the builder writes ``+I``; this made the former
``sqpmethod`` + hpipm 30× slower on the LBNMPC than on the NMPC); buffered hpipm calls
need their pointers re-set (:meth:`Buffered.rebind`); the nominal trajectory and the
slacks carry no curvature, so the
Gauss–Newton Hessian gets a 1e-8 diagonal there; the gap rows are ``x_{k+1} − F`` in
stage order so that ``fatrop``/``hpipm`` see the OCP structure; ``qrqp`` cycles between
"dropped/enforced for regularity" on its default 1e-8 dual tolerance when the
multipliers are O(1e3) (soft constraints), so it gets 1e-6 (sparse) or 1e-4 (dense);
hpipm's default replacement of infinite bounds (1e8) stalls its iterations, 1e4 does not.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .builder import BuiltNLP

#: Solver names accepted by :class:`~lbnmpc.mpc.LBNMPC`.
SOLVERS: tuple[str, ...] = ("auto", "ipopt", "sqp", "sqp-qrqp", "sqp-ms", "sqp-hpipm", "sqp-exact",
                            "fatrop", "rti", "rti-qrqp", "sqp-codegen")

#: Back-ends that are not robust on the test problems (fallbacks on the manipulator's
#: soft-terminal LBNMPC run, or no convergence): kept for comparison and diagnosis, they
#: emit an :class:`ExperimentalSolverWarning` when built.
EXPERIMENTAL: tuple[str, ...] = ("sqp-qrqp", "sqp-ms", "sqp-exact", "fatrop", "rti-qrqp",
                                 "sqp-codegen")


class ExperimentalSolverWarning(UserWarning):
    """A back-end of :data:`EXPERIMENTAL` was built: it may fall back on some steps."""


#: ``solver="auto"`` takes the condensed dense SQP (``"sqp"``) while
#: ``nx · N · nu`` is at most this, else the sparse SQP with HPIPM (``"sqp-hpipm"``).
#: Condensing costs about ``N² nu (nx · N · nu)`` (dense state rows, dense Hessian built
#: in SX), the Riccati QP about ``N (2 nx + nu)³``; ``benchmarks/bench_scale.py`` measures
#: where they cross (see :func:`auto_solver`).
AUTO_DENSE_MAX = 400

#: Status reported by a real-time iteration whose QP was solved.
RTI_STATUS = "RTI_QP_Solved"
#: Status reported by a compiled solver whose result passed our residual check.
CODEGEN_OK = "Compiled_Solution_Checked"


@dataclass(frozen=True)
class SolverChoice:
    """A built solver and how to read its status."""

    name: str
    function: Any
    ok_status: tuple[str, ...]
    #: Real-time iteration: one QP per step, judged by our own residual check.
    single_iteration: bool = False


def _quiet_qrqp() -> dict[str, Any]:
    # qrqp's default dual tolerance (1e-8) is below what its QR factorization reaches
    # when multipliers are O(1e3) (exact-penalty slacks): it then cycles between
    # "dropped/enforced for regularity" for hundreds of iterations.
    return {"print_iter": False, "print_header": False, "print_info": False,
            "error_on_fail": False, "dual_inf_tol": 1e-6, "max_iter": 200}


def _stages(built: BuiltNLP) -> dict[str, Any]:
    """The stage structure as hpipm and fatrop take it (no controls at the last stage)."""
    return {"N": len(built.stage_nu), "nx": list(built.stage_nx),
            "nu": list(built.stage_nu) + [0], "ng": list(built.stage_ng)}


def _hpipm_options(built: BuiltNLP, manual_structure: bool = True) -> dict[str, Any]:
    # Infinite bounds become ±inf in hpipm's box/general constraints; the default
    # replacement (1e8) makes the interior-point iterations stall near the 1e-8
    # tolerances. 1e4 is far outside every physical bound here (states, inputs O(1),
    # slacks O(10)), and every bound row that large is inactive.
    stages = _stages(built) if manual_structure else {}
    return {**stages, "inf": 1e4, "error_on_fail": False,
            "hpipm": {"mode": "robust", "iter_max": 50, "res_g_max": 1e-8, "res_b_max": 1e-10,
                      "res_d_max": 1e-10, "res_m_max": 1e-10}}


def _qp_choice(built: BuiltNLP, qp: str, dense: bool = False) -> tuple[str, dict[str, Any]]:
    if qp == "hpipm" and not dense:
        return "hpipm", _hpipm_options(built)
    if qp == "piqp":
        # Sparse proximal interior point (sparse LDLᵀ: linear in N on the banded KKT
        # system). Tolerances well below the SQP's, so that its steps do not limit it.
        return "piqp", {"error_on_fail": False,
                        "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-12, "verbose": False}}
    if qp == "qpoases":
        return "qpoases", {"printLevel": "none", "error_on_fail": False}
    if qp == "qrqp":
        opts = _quiet_qrqp()
        if dense:
            # Condensed QPs are dense and worse conditioned (the slacks' 1e-8 curvature
            # next to O(1) blocks): 1e-6 still makes qrqp cycle, 1e-4 does not.
            opts["dual_inf_tol"] = 1e-4
        return "qrqp", opts
    raise ValueError(f"unknown QP solver {qp!r}")


class Buffered:
    """A CasADi Function called through its buffer interface.

    Inputs and outputs live in preallocated numpy arrays (the nonzeros of each
    argument); ``Function.__call__`` instead converts every numpy argument to a DM, which
    costs more than the arithmetic here (``benchmarks/bench_mpc.py`` times the step). Public
    because the controller uses it for its own helper functions (rollouts, Lemma 1's
    candidate, the constraint check).

    Parameters
    ----------
    fn : casadi.Function
        The function; ``arg[i]`` / ``res[i]`` hold the nonzeros of its input / output i,
        ``i_in`` / ``i_out`` map their names to indices.
    """

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.arg = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.i_in = {fn.name_in(i): i for i in range(fn.n_in())}
        self.i_out = {fn.name_out(i): i for i in range(fn.n_out())}
        self.buf, self._call = fn.buffer()
        for i, x in enumerate(self.arg):
            self.buf.set_arg(i, memoryview(x))
        for i, x in enumerate(self.res):
            self.buf.set_res(i, memoryview(x))

    def link_arg(self, i: int, array: NDArray) -> None:
        """Read input ``i`` from ``array`` (e.g. another function's output buffer)."""
        self.arg[i] = array
        self.buf.set_arg(i, memoryview(array))

    def rebind(self) -> None:
        """Point the buffer at the arrays again (a few µs).

        CasADi 3.8's hpipm plugin called through a buffer writes its outputs only on the
        first call (later calls leave ``res`` untouched, so an SQP would repeat its first
        step); re-setting the pointers before each call makes it write them.
        """
        for i, x in enumerate(self.arg):
            self.buf.set_arg(i, memoryview(x))
        for i, x in enumerate(self.res):
            self.buf.set_res(i, memoryview(x))

    def __call__(self) -> None:
        """Evaluate: read ``arg``, write ``res``."""
        self._call()

    def stats(self) -> dict[str, Any]:
        """The statistics of the last call (solvers: ``return_status``, ...)."""
        return dict(self.buf.stats())


def _vec(x: Any, n: int) -> NDArray:
    return np.asarray(x, float).reshape(n)


class _FullNLP:
    """A buffered ``nlpsol`` on the full (multiple-shooting) NLP."""

    def __init__(self, fn: ca.Function, built: BuiltNLP) -> None:
        self.b = Buffered(fn)
        self.n_w, self.n_p, self.n_g = built.n_w, built.n_p, int(built.lbg.size)

    def __call__(self, **args: Any) -> dict[str, Any]:
        b = self.b
        a = b.arg
        a[0][:] = _vec(args["x0"], self.n_w)
        a[1][:] = _vec(args["p"], self.n_p)
        a[2][:], a[3][:] = _vec(args["lbx"], self.n_w), _vec(args["ubx"], self.n_w)
        a[4][:], a[5][:] = _vec(args["lbg"], self.n_g), _vec(args["ubg"], self.n_g)
        lx, lg = args.get("lam_x0"), args.get("lam_g0")
        a[6][:] = 0.0 if lx is None else _vec(lx, self.n_w)
        a[7][:] = 0.0 if lg is None else _vec(lg, self.n_g)
        b()
        r = b.res
        return {"x": r[0].copy(), "f": float(r[1][0]), "g": r[2].copy(),
                "lam_x": r[3].copy(), "lam_g": r[4].copy()}

    def stats(self) -> dict[str, Any]:
        return self.b.stats()


class _Fatrop(_FullNLP):
    """fatrop reports an integer return flag; name it like the other solvers do."""

    def stats(self) -> dict[str, Any]:
        st = self.b.stats()
        flag = st.get("return_status")
        st["return_status"] = ("Solve_Succeeded" if st.get("success") else
                               f"fatrop_return_flag_{flag}")
        return st


class _SparseSQP:
    """Gauss–Newton SQP on the full multiple-shooting NLP, one sparse QP per iteration.

    Our own loop (``sqpmethod``'s per-call overhead is several times the QP here): one
    buffered SX function gives the Gauss–Newton Hessian, the objective gradient, the
    sparse constraint Jacobian, ``g`` and the Lagrangian gradient; the QP solver reads
    them straight from its output buffers. Full steps from the warm start; converged when
    the bound/row violation is at most ``tol_pr`` and the Lagrangian gradient at most
    ``tol_du`` (``sqpmethod``'s test, same tolerances).

    With ``qp="hpipm"`` the QP solver is HPIPM (Riccati-based interior point: cost linear
    in N, cubic in the stage size) with CasADi's *automatic* detection of the stage
    structure. Passing the structure by hand (``N, nx, nu, ng``) made every LBNMPC QP
    hit hpipm's iteration limit (and gave a wrong step on the nominal one: the plugin
    expects ``−I`` on ``x_{k+1}`` in the gap rows, the builder writes ``+I``), which is
    why the former ``sqpmethod`` + hpipm took 5.7 ms on the manipulator's LBNMPC.
    """

    def __init__(self, built: BuiltNLP, qp: str, fopts: dict[str, Any], tol_pr: float = 1e-8,
                 tol_du: float = 1e-6, max_iter: int = 50) -> None:
        assert built.hess_gn is not None
        nlp = built.nlp
        w, p = nlp["x"], nlp["p"]
        self.n_w, self.n_p, self.n_g = built.n_w, built.n_p, int(nlp["g"].shape[0])
        lam_g = ca.MX.sym("lam_g", self.n_g)
        H = built.hess_gn(w, p, 1.0, lam_g)
        J = ca.jacobian(nlp["g"], w)
        gf = ca.gradient(nlp["f"], w)
        self.lin = Buffered(_sx(ca.Function("ssqp_lin", [w, p, lam_g], [
            H, gf, J, nlp["g"], nlp["f"], gf + ca.mtimes(J.T, lam_g)]), fopts))
        if qp == "hpipm":
            plugin, qopts = "hpipm", _hpipm_options(built, manual_structure=False)
        else:
            plugin, qopts = _qp_choice(built, qp)
        fn = self.lin.fn
        self.qp = Buffered(ca.conic("ssqp_qp", plugin, {"h": fn.sparsity_out(0),
                                                       "a": fn.sparsity_out(2)}, qopts))
        q_in = self.qp.i_in
        for name, i in (("h", 0), ("g", 1), ("a", 2)):
            self.qp.link_arg(q_in[name], self.lin.res[i])
        self.qp.arg[q_in["x0"]][:] = 0.0  # QP steps start at 0; nothing else writes it
        self.tol_pr, self.tol_du, self.max_iter = float(tol_pr), float(tol_du), int(max_iter)
        self.cold: Any = None
        self._stats: dict[str, Any] = {}

    def __call__(self, **args: Any) -> dict[str, Any]:
        if self.cold is not None and (args.get("lam_g0") is None or args.get("lam_x0") is None):
            # Cold start, as for the condensed SQP: IPOPT's globalization gets the first
            # solution, full Gauss–Newton steps take it from there.
            sol = self.cold(**args)
            self._stats = self.cold.stats()
            return sol
        n_w, n_g = self.n_w, self.n_g
        w = _vec(args["x0"], n_w).copy()
        p = _vec(args["p"], self.n_p)
        lbx, ubx = _vec(args["lbx"], n_w), _vec(args["ubx"], n_w)
        lbg, ubg = _vec(args["lbg"], n_g), _vec(args["ubg"], n_g)
        lg, lx = args.get("lam_g0"), args.get("lam_x0")
        lam_g = np.zeros(n_g) if lg is None else _vec(lg, n_g).copy()
        lam_x = np.zeros(n_w) if lx is None else _vec(lx, n_w).copy()
        la, r = self.lin.arg, self.lin.res
        q, qi, qr, qo = self.qp.arg, self.qp.i_in, self.qp.res, self.qp.i_out
        it, status, qp_status = 0, "Maximum_Iterations_Exceeded", ""
        pr = du = np.inf
        while True:
            la[0][:], la[1][:], la[2][:] = w, p, lam_g
            self.lin()
            g = r[3]
            pr = max(np.max(lbg - g, initial=0.0), np.max(g - ubg, initial=0.0),
                     np.max(lbx - w, initial=0.0), np.max(w - ubx, initial=0.0))
            du = float(np.max(np.abs(r[5] + lam_x), initial=0.0))
            if pr <= self.tol_pr and du <= self.tol_du:
                status = "Solve_Succeeded"
                break
            if it >= self.max_iter:
                break
            q[qi["lba"]][:] = lbg - g
            q[qi["uba"]][:] = ubg - g
            q[qi["lbx"]][:] = lbx - w
            q[qi["ubx"]][:] = ubx - w
            q[qi["lam_x0"]][:] = lam_x
            q[qi["lam_a0"]][:] = lam_g
            self.qp.rebind()  # see Buffered.rebind: hpipm keeps stale output pointers
            self.qp()
            it += 1
            st = self.qp.buf.stats()
            if not st.get("success", False):
                qp_status = str(st.get("return_status"))
                status = f"QP_Failed ({qp_status})"
                break
            w += qr[qo["x"]]
            lam_g[:] = qr[qo["lam_a"]]
            lam_x[:] = qr[qo["lam_x"]]
        self._stats = {"return_status": status, "iter_count": it, "success":
                       status == "Solve_Succeeded", "pr_inf": pr, "du_inf": du}
        return {"x": w, "f": float(r[4][0]), "g": g.copy(), "lam_g": lam_g, "lam_x": lam_x}

    def stats(self) -> dict[str, Any]:
        return self._stats


class _Condensed:
    """The NLP in the free variables z only (single shooting), with maps to and from w.

    ``w = w(z, p)`` simulates the states from the measurement (builder's
    ``w_of_z``), so the gap rows and the x_0 rows hold by construction and drop out;
    the remaining rows of ``g`` stay, and finite bounds on states become rows. The
    Gauss–Newton Hessian is ``J_wᵀ H_GN J_w`` with ``J_w = ∂w/∂z`` (dense, nz × nz).
    """

    def __init__(self, built: BuiltNLP, fopts: dict[str, Any], slack_reg: float = 0.0
                 ) -> None:
        assert built.w_of_z is not None and built.idx_z is not None
        assert built.hess_gn is not None
        nlp = built.nlp
        ng = int(nlp["g"].shape[0])
        self.idx_z = built.idx_z
        self.n_w, self.n_p, self.n_g = built.n_w, built.n_p, ng
        self.nz = nz = self.idx_z.size
        drop = set(np.concatenate(list(built.idx_g_gap) + [built.idx_g_x0]).tolist()) \
            if built.idx_g_x0 is not None else set()
        self.rows = np.array([i for i in range(ng) if i not in drop], int)
        free = set(self.idx_z.tolist()) | set((built.idx_x0 if built.idx_x0 is not None
                                               else np.zeros(0, int)).tolist())
        self.sb = np.array([j for j in range(built.n_w) if j not in free and (
            np.isfinite(built.lbx[j]) or np.isfinite(built.ubx[j]))], int)
        fg = ca.Function("fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).expand()
        z = ca.SX.sym("z", nz)
        p = ca.SX.sym("p", built.n_p)
        w = built.w_of_z(z, p)
        f, g = fg(w, p)
        g_c = ca.vertcat(g[self.rows.tolist()], w[self.sb.tolist()])
        self.nlp = {"x": z, "p": p, "f": f, "g": g_c}
        self.nc = nc = int(g_c.shape[0])
        lam_f = ca.SX.sym("lam_f")
        lam_c = ca.SX.sym("lam_c", nc)
        lam_full = ca.SX.zeros(ng)
        for i, r in enumerate(self.rows):
            lam_full[int(r)] = lam_c[i]
        Jw = ca.jacobian(w, z)
        Hc = ca.mtimes([Jw.T, built.hess_gn(w, p, lam_f, lam_full), Jw])
        # The slacks carry only a linear penalty: a proximal term on them keeps the dense
        # QP's active-set solvers (qrqp) from cycling. It changes the SQP step, not its
        # fixed point (the NLP's KKT conditions do not involve the Hessian).
        n_s = nz - built.idx_u.size
        if n_s and slack_reg > 0:
            Hc = Hc + ca.diag(ca.vertcat(ca.DM.zeros(built.idx_u.size),
                                         slack_reg * ca.DM.ones(n_s)))
        self.hess = _sx(ca.Function("hess_c", [z, p, lam_f, lam_c], [Hc],
                                    ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]), fopts)
        # sqpmethod's Jacobian oracle, compiled along with the Hessian when jit is on
        self.jac_fg = _sx(ca.Function("jac_fg_c", [z, p], [
            f, ca.gradient(f, z), g_c, ca.jacobian(g_c, z)], ["x", "p"],
            ["f", "grad_f_x", "g", "jac_g_x"]), fopts) if fopts else None
        self.hess_full = ca.substitute(Hc, lam_f, ca.SX(1.0))
        lam_zx = ca.SX.sym("lam_zx", nz)
        lam_x_full = ca.SX.zeros(built.n_w)
        for i, j in enumerate(self.idx_z):
            lam_x_full[int(j)] = lam_zx[i]
        for i, j in enumerate(self.sb):
            lam_x_full[int(j)] = lam_c[len(self.rows) + i]
        self.post = Buffered(_sx(ca.Function(
            "post", [z, p, lam_c, lam_zx],
            [w, f, g, ca.densify(lam_full), ca.densify(lam_x_full)]), fopts))
        self.lam_c_full = lam_c  # symbols, for subclasses
        self.slack_pos = np.arange(built.idx_u.size, nz)
        self.need = (ca.Function("need_c", [z, p], [built.need_fn(w, p)]).expand()
                     if built.need_fn is not None else None)

    def bounds(self, args: dict[str, Any]) -> tuple[NDArray, ...]:
        # Recomputed every call (a few µs): bounds edited in place must reach the solver.
        lbx, ubx = _vec(args["lbx"], self.n_w), _vec(args["ubx"], self.n_w)
        lbg, ubg = _vec(args["lbg"], self.n_g), _vec(args["ubg"], self.n_g)
        return (lbx[self.idx_z], ubx[self.idx_z],
                np.concatenate([lbg[self.rows], lbx[self.sb]]),
                np.concatenate([ubg[self.rows], ubx[self.sb]]))

    def lam_in(self, args: dict[str, Any]) -> tuple[NDArray | None, NDArray | None]:
        lg, lx = args.get("lam_g0"), args.get("lam_x0")
        if lg is None or lx is None:
            return None, None
        lg = _vec(lg, self.n_g)
        lx = _vec(lx, self.n_w)
        return np.concatenate([lg[self.rows], lx[self.sb]]), lx[self.idx_z]

    def result(self, z: NDArray, p: NDArray, lam_c: NDArray, lam_z: NDArray
               ) -> dict[str, Any]:
        b = self.post
        b.arg[0][:], b.arg[1][:], b.arg[2][:], b.arg[3][:] = z, p, lam_c, lam_z
        b()
        r = b.res
        return {"x": r[0].copy(), "f": float(r[1][0]), "g": r[2].copy(),
                "lam_g": r[3].copy(), "lam_x": r[4].copy()}


class _CondensedSQP:
    """``sqpmethod`` on the condensed NLP (dense QPs), called like the full NLP."""

    def __init__(self, built: BuiltNLP, opts: dict[str, Any], name: str,
                 fopts: dict[str, Any], slack_reg: float = 0.0) -> None:
        self.c = _Condensed(built, fopts, slack_reg)
        self.opts = dict(opts, hess_lag=self.c.hess)
        if self.c.jac_fg is not None:
            self.opts["jac_fg"] = self.c.jac_fg
        for key in ("jit", "compiler", "jit_options"):  # compiled through compile_cached
            self.opts.pop(key, None)
        self.fn = ca.nlpsol(name, "sqpmethod", self.c.nlp, self.opts)
        self.b = Buffered(self.fn)
        self.n_w, self.n_p = built.n_w, built.n_p
        self.cold: _FullNLP | None = None
        self._stats: dict[str, Any] | None = None

    def use(self, fn: ca.Function) -> None:
        """Solve with ``fn`` (same signature, e.g. the compiled solver) from now on."""
        self.fn = fn
        self.b = Buffered(fn)

    def solve(self, args: dict[str, Any]) -> tuple[list[NDArray], dict[str, Any]]:
        """``(condensed result buffers, full-space result)`` for nlpsol-style args."""
        c = self.c
        w0 = _vec(args["x0"], self.n_w)
        p = _vec(args["p"], self.n_p)
        lbz, ubz, lbg, ubg = c.bounds(args)
        lam_c, lam_z = c.lam_in(args)
        a = self.b.arg
        a[0][:], a[1][:], a[2][:], a[3][:], a[4][:], a[5][:] = (w0[c.idx_z], p, lbz, ubz,
                                                               lbg, ubg)
        a[6][:] = 0.0 if lam_z is None else lam_z
        a[7][:] = 0.0 if lam_c is None else lam_c
        self.b()
        r = self.b.res
        return r, c.result(r[0], p, r[4], r[3])

    def __call__(self, **args: Any) -> dict[str, Any]:
        if self.cold is not None and (args.get("lam_g0") is None or args.get("lam_x0") is None):
            # Cold start (first step, or after a fallback): full Gauss–Newton steps from an
            # arbitrary guess can oscillate (seen on the Chen–Allgower plant); IPOPT's
            # globalization gets the first solution, the warm SQP takes it from there.
            sol = self.cold(**args)
            self._stats = self.cold.stats()
            return sol
        self._stats = None
        return self.solve(args)[1]

    def stats(self) -> dict[str, Any]:
        return self._stats if self._stats is not None else self.b.stats()


class _CondensedRTI:
    """Real-time iteration on the condensed NLP: one dense Gauss–Newton QP per call.

    The step keeps the states exactly on the model (they are simulated); softened rows
    that the nonlinearity pushes past their bounds get the slack they need. A hard row
    can still end up violated by O(|Δz|²) (an active velocity bound, say); then, and
    only then, another QP is solved from the new point, up to ``max_iter`` QPs, until
    the largest violation is at most ``tol``. A cold call (no multipliers: the first
    step, or after a fallback) runs the converged SQP instead (RTI initialization).
    """

    def __init__(self, built: BuiltNLP, qp: str, full: _CondensedSQP,
                 fopts: dict[str, Any], tol: float = 1e-5, max_iter: int = 3,
                 step_tol: float = np.inf) -> None:
        self.c = c = full.c
        self.full = full
        self.tol, self.max_iter, self.step_tol = float(tol), int(max_iter), float(step_tol)
        self.n_u = built.idx_u.size
        z, p = c.nlp["x"], c.nlp["p"]
        lam_c = c.lam_c_full
        J = ca.jacobian(c.nlp["g"], z)
        self.lin = Buffered(_sx(ca.Function("rti_lin", [z, p, lam_c], [
            ca.densify(c.hess_full), ca.gradient(c.nlp["f"], z), J, c.nlp["g"]]), fopts))
        self.gfun = Buffered(_sx(ca.Function("rti_g", [z, p], [c.nlp["g"]]), fopts))
        plugin, qopts = _qp_choice(built, qp, dense=True)
        self.qp = Buffered(ca.conic("rti_qp", plugin, {"h": ca.Sparsity.dense(c.nz, c.nz),
                                                        "a": J.sparsity()}, qopts))
        # The QP reads H, g, A straight from the linearization's output buffers.
        q_in = self.qp.i_in
        self.qp.link_arg(q_in["h"], self.lin.res[0])
        self.qp.link_arg(q_in["g"], self.lin.res[1])
        self.qp.link_arg(q_in["a"], self.lin.res[2])
        self.need = Buffered(c.need) if c.need is not None else None
        self.qp.arg[q_in["x0"]][:] = 0.0  # QP steps start at 0; nothing else writes it
        self._stats: dict[str, Any] = {}

    def __call__(self, **args: Any) -> dict[str, Any]:
        c = self.c
        lam_c, lam_z = c.lam_in(args)
        if lam_c is None:  # cold: converge once (RTI initialization)
            sol = self.full(**args)
            self._stats = self.full.stats()
            return sol
        z = _vec(args["x0"], self.full.n_w)[c.idx_z]
        p = _vec(args["p"], c.n_p)
        lbz, ubz, lbg, ubg = c.bounds(args)
        la, q, qi = self.lin.arg, self.qp.arg, self.qp.i_in
        r, ro = self.qp.res, self.qp.i_out
        ok, it, viol = True, 0, np.inf
        while it < self.max_iter:
            it += 1
            la[0][:], la[1][:], la[2][:] = z, p, lam_c
            self.lin()
            g = self.lin.res[3]
            q[qi["lba"]][:] = lbg - g
            q[qi["uba"]][:] = ubg - g
            q[qi["lbx"]][:] = lbz - z
            q[qi["ubx"]][:] = ubz - z
            q[qi["lam_x0"]][:] = lam_z
            q[qi["lam_a0"]][:] = lam_c
            self.qp()
            st = self.qp.buf.stats()
            ok = bool(st.get("success", False))
            dz = r[ro["x"]]
            step = float(np.max(np.abs(dz[:self.n_u]), initial=0.0))
            z = z + dz
            lam_c, lam_z = r[ro["lam_a"]].copy(), r[ro["lam_x"]].copy()
            if self.need is not None and c.slack_pos.size:
                self.need.arg[0][:], self.need.arg[1][:] = z, p
                self.need()
                z[c.slack_pos] = np.maximum(z[c.slack_pos], self.need.res[0])
            if not ok:
                break
            self.gfun.arg[0][:], self.gfun.arg[1][:] = z, p
            self.gfun()
            gz = self.gfun.res[0]
            viol = max(np.max(lbg - gz, initial=0.0), np.max(gz - ubg, initial=0.0),
                       np.max(lbz - z, initial=0.0), np.max(z - ubz, initial=0.0))
            if viol <= self.tol and step <= self.step_tol:
                break
        self._stats = {"return_status": RTI_STATUS if ok else
                       f"RTI_QP_Failed ({st.get('return_status')})",
                       "iter_count": it, "success": ok, "violation": viol,
                       "last_input_step": step}
        return c.result(z, p, lam_c, lam_z)

    def stats(self) -> dict[str, Any]:
        return self._stats


class _Compiled:
    """A generated, compiled solver: no statistics, so we judge the result ourselves.

    The returned point is accepted ("Compiled_Solution_Checked") when it is finite, its
    largest bound/constraint violation (full NLP) is at most ``tol_pr`` and the largest
    entry of the condensed Lagrangian gradient ``∇f + Jᵀ λ_g + λ_x`` is at most
    ``tol_du``; otherwise the status names the failed test, so the controller falls back.
    """

    def __init__(self, cond: _CondensedSQP, compiled: ca.Function, tol_pr: float,
                 tol_du: float) -> None:
        self.cond = cond
        cond.use(compiled)
        c = cond.c
        z, p = c.nlp["x"], c.nlp["p"]
        lam_c = ca.SX.sym("lam_c", c.nc)
        lam_z = ca.SX.sym("lam_z", z.shape[0])
        grad_l = (ca.gradient(c.nlp["f"], z) + ca.mtimes(ca.jacobian(c.nlp["g"], z).T, lam_c)
                  + lam_z)
        self.kkt = Buffered(ca.Function("kkt", [z, p, lam_c, lam_z], [grad_l]))
        self.tol_pr, self.tol_du = tol_pr, tol_du
        self._stats: dict[str, Any] = {}

    def __call__(self, **args: Any) -> dict[str, Any]:
        r, sol = self.cond.solve(args)
        w, g = sol["x"], sol["g"]
        c = self.cond.c
        lbx, ubx = _vec(args["lbx"], c.n_w), _vec(args["ubx"], c.n_w)
        lbg, ubg = _vec(args["lbg"], c.n_g), _vec(args["ubg"], c.n_g)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(g))):
            status = "Compiled_NonFinite"
        else:
            pr = max(np.max(lbx - w, initial=0.0), np.max(w - ubx, initial=0.0),
                     np.max(lbg - g, initial=0.0), np.max(g - ubg, initial=0.0))
            k = self.kkt
            k.arg[0][:], k.arg[1][:], k.arg[2][:], k.arg[3][:] = (
                r[0], _vec(args["p"], c.n_p), r[4], r[3])
            k()
            du = float(np.max(np.abs(k.res[0]), initial=0.0))
            if pr > self.tol_pr:
                status = f"Compiled_Infeasible (residual {pr:.2e})"
            elif not np.isfinite(du) or du > self.tol_du:
                status = f"Compiled_Not_Stationary (|grad L| {du:.2e})"
            else:
                status = CODEGEN_OK
        self._stats = {"return_status": status, "iter_count": -1,
                       "success": status == CODEGEN_OK}
        return sol

    def stats(self) -> dict[str, Any]:
        return self._stats


def cache_dir() -> Path:
    """Where compiled solvers are cached (``$LBNMPC_CACHE`` or ``~/.cache/lbnmpc``)."""
    root = os.environ.get("LBNMPC_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "lbnmpc")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def compile_cached(fn: ca.Function, flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """``fn`` generated as C, compiled to a shared library, cached by the code's hash.

    The first call generates and compiles (seconds); later calls with the same function
    (same generated code, same flags, same CasADi version) load the cached library.
    """
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{fn.name()}.c"
        cg = ca.CodeGenerator(cname, {"with_header": False})
        cg.add(fn)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        code = Path(tmp, cname).read_bytes()
    key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode()
                         ).hexdigest()[:16]
    lib = cache_dir() / f"{fn.name()}_{key}.so"
    if not lib.exists():
        src = cache_dir() / f"{fn.name()}_{key}.c"
        src.write_bytes(code)
        cc = os.environ.get("CC", "gcc")
        tmp_lib = lib.with_suffix(f".{os.getpid()}.tmp")
        subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(tmp_lib), "-lm"],
                       check=True, capture_output=True)
        os.replace(tmp_lib, lib)  # atomic: concurrent builders never see a partial file
    return ca.external(fn.name(), str(lib))


def _jit_options(jit: bool) -> dict[str, Any]:
    if not jit:
        return {}
    return {"jit": True, "compiler": "shell",
            "jit_options": {"flags": ["-O2"], "verbose": False}}


def auto_solver(built: BuiltNLP) -> str:
    """The back-end ``solver="auto"`` picks for ``built``: ``"sqp"`` or ``"sqp-hpipm"``.

    ``"sqp"`` (condensed, dense qpOASES QPs) while ``nx · N · nu <= AUTO_DENSE_MAX``,
    where ``nx`` is the plant's state dimension (the stage-0 state), ``N`` the horizon
    and ``nu`` the plant's input count (inputs without slacks); ``"sqp-hpipm"`` (sparse,
    Riccati) above.
    """
    N = len(built.stage_nu)
    nx = int(built.stage_nx[0]) if built.stage_nx else 0
    nu = int(built.idx_u.shape[1]) if built.idx_u.ndim == 2 else 0
    return "sqp" if nx * N * nu <= AUTO_DENSE_MAX else "sqp-hpipm"


def make_solver(built: BuiltNLP, name: str = "ipopt", options: dict[str, Any] | None = None,
                jit: bool = False) -> SolverChoice:
    """Build the named solver for ``built``.

    Parameters
    ----------
    name : str
        One of :data:`SOLVERS`; see the module docstring.
    options : dict, optional
        Extra CasADi options merged over the defaults (for ``"rti"``: those of the
        converged solver used on cold starts). ``"qp"`` picks the QP solver of the SQP
        and RTI options ("qpoases", "qrqp", "hpipm").
    jit : bool
        Generate C code for the NLP functions and compile it (needs a C compiler).
    """
    if name not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {name!r}")
    if name == "auto":
        name = auto_solver(built)
    if name in EXPERIMENTAL:
        warnings.warn(f"solver {name!r} is experimental (not robust on the test problems: "
                      f"see lbnmpc.mpc.solvers); use 'auto', 'sqp', 'sqp-hpipm', 'rti' or "
                      f"'ipopt'", ExperimentalSolverWarning, stacklevel=3)
    options = dict(options or {})
    base: dict[str, Any] = {"print_time": False, "error_on_fail": False, "expand": True}
    base.update(_jit_options(jit))
    if name == "ipopt":
        opts = dict(base, ipopt={"print_level": 0, "sb": "yes", "tol": 1e-8,
                                 "acceptable_tol": 1e-6, "max_iter": 200,
                                 "warm_start_init_point": "yes", "mu_init": 1e-3})
        ok: tuple[str, ...] = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        fn = ca.nlpsol("lbnmpc_ipopt", "ipopt", built.nlp, _merge(opts, options))
        return SolverChoice(name, _FullNLP(fn, built), ok)
    if name == "fatrop":
        opts = dict(base, structure_detection="manual", **_stages(built),
                    fatrop={"print_level": 0, "tol": 1e-8, "mu_init": 1e-4,
                            "max_iter": 200})
        fn = ca.nlpsol("lbnmpc_fatrop", "fatrop", built.nlp, _merge(opts, options))
        return SolverChoice(name, _Fatrop(fn, built), ("Solve_Succeeded",))
    condensed = name in ("sqp", "sqp-qrqp", "rti", "rti-qrqp", "sqp-codegen")
    rti_tol = float(options.pop("rti_tol", 1e-5))
    cold_start = options.pop("cold_start", "ipopt")
    if cold_start not in ("ipopt", None):
        raise ValueError(f"cold_start must be 'ipopt' or None, got {cold_start!r}")
    rti_max_iter = int(options.pop("rti_max_iter", 3))
    rti_step_tol = float(options.pop("rti_step_tol", np.inf))
    qp = options.pop("qp", None) or {"sqp": "qpoases", "rti": "qpoases",
                                     "sqp-hpipm": "hpipm"}.get(name, "qrqp")
    slack_reg = float(options.pop("slack_reg", 1e-4 if qp == "qrqp" else 0.0))
    plugin, qopts = _qp_choice(built, qp, dense=condensed)
    # tol_du is absolute, on the scaled objective: 1e-6 (1e-3 stopped early in the
    # stabilization runs, where the objective is small). Full steps (no line search):
    # from the shifted warm start the Gauss–Newton step is good, and the L1 merit line
    # search only shortened the first step (a slack jump) and cost an iteration.
    opts = dict(base, qpsol=plugin, qpsol_options=qopts, print_header=False,
                print_iteration=False, print_status=False, tol_pr=1e-8, tol_du=1e-6,
                max_iter=50, min_step_size=1e-10, max_iter_ls=0)
    # A step below min_step_size at a point that passes the controller's own residual
    # check is converged in practice.
    ok = ("Solve_Succeeded", "Search_Direction_Becomes_Too_Small")
    fname = f"lbnmpc_{name.replace('-', '_')}"
    if name == "sqp-codegen":
        cond = _CondensedSQP(built, _merge(opts, options), fname, {}, slack_reg=slack_reg)
        compiled = compile_cached(cond.fn)
        return SolverChoice(name, _Compiled(cond, compiled, tol_pr=1e-6, tol_du=1e-2),
                            (CODEGEN_OK,))
    if condensed:
        full = _CondensedSQP(built, _merge(opts, options), fname, _jit_options(jit),
                             slack_reg=slack_reg)
        if cold_start == "ipopt":
            full.cold = make_solver(built, "ipopt").function
        if name.startswith("rti"):
            rti = _CondensedRTI(built, qp, full, _jit_options(jit), tol=rti_tol,
                                max_iter=rti_max_iter, step_tol=rti_step_tol)
            return SolverChoice(name, rti, ok + (RTI_STATUS,), single_iteration=True)
        return SolverChoice(name, full, ok)
    if name == "sqp-hpipm":
        sparse = _SparseSQP(built, qp, _jit_options(jit), tol_pr=opts["tol_pr"],
                            tol_du=opts["tol_du"], max_iter=opts["max_iter"])
        if cold_start == "ipopt":
            sparse.cold = make_solver(built, "ipopt").function
        return SolverChoice(name, sparse, ok)
    if name == "sqp-exact":
        opts["convexify_strategy"] = "regularize"
        opts["max_iter_ls"] = 3
    else:
        opts["hess_lag"] = built.hess_gn
    fn = ca.nlpsol(fname, "sqpmethod", built.nlp, _merge(opts, options))
    return SolverChoice(name, _FullNLP(fn, built), ok)


def _sx(fn: ca.Function, fopts: dict[str, Any]) -> ca.Function:
    """``fn`` expanded to SX; with ``fopts`` (jit requested) generated as C, compiled and
    cached by :func:`compile_cached` (seconds once, milliseconds on later builds)."""
    fx = fn.expand()
    if not fopts:
        return fx
    flags = tuple(fopts.get("jit_options", {}).get("flags", ["-O2"]))
    return compile_cached(fx, flags)


def _merge(opts: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(opts)
    for key, val in extra.items():
        # Plugin option dicts merge; a replaced QP solver takes its own options whole.
        if key in ("ipopt", "fatrop") and isinstance(val, dict) and key in out:
            out[key] = dict(out[key], **val)
        elif key == "qpsol_options" and isinstance(val, dict) and "qpsol" not in extra:
            out[key] = dict(out.get(key, {}), **val)
        else:
            out[key] = val
    return out
