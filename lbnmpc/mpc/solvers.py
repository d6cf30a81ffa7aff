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
    ``"sqp"`` on small problems (``nx · N · nu <= AUTO_DENSE_MAX`` and
    ``N³ · nu² · nx <= AUTO_GRAM_MAX``), else ``"sqp-condensed"`` (:func:`auto_solver`;
    the crossover is measured by ``benchmarks/bench_scale.py``).
``"ipopt"``
    Interior point, exact Hessian (robust reference).
``"sqp"``
    Gauss–Newton SQP (full steps, our own loop: :class:`_CondensedGNSQP` with
    ``condensing="symbolic"``) on the *condensed* NLP: the states are simulated from
    the inputs (builder's ``w_of_z``), leaving the N·nu inputs and the slacks (16–22
    variables here), whose dense QPs ``qpOASES`` solves, hot-started, in ~15 µs. The
    Gauss–Newton Hessian is ``H_zz + (Lᵀ S)ᵀ(Lᵀ S) + λ_T⁺ (L_Tᵀ S)ᵀ(L_Tᵀ S)`` with
    ``S = ∂y/∂z`` the trajectories' sensitivities and ``L Lᵀ`` the cost's constant
    Gauss–Newton Hessian (:func:`~lbnmpc.mpc.builder._gauss_newton_hessian`); ``H``
    and the QP's rows come from *one* SX function written out once (the forward
    substitution of ``"sqp-condensed"``, symbolically), so an iteration is three
    buffered calls: linearization, QP data, QP. Iterated to convergence (``tol_pr``
    1e-8; ``tol_du`` 1e-6 on the scaled objective, whose slack penalty puts gradients
    at O(1e3)); same minimizer as the full NLP. Cheaper than CasADi's ``sqpmethod`` on
    the same condensed NLP (``"sqp-qrqp"``'s path), whose separate Hessian and Jacobian
    oracles take 17 000 + 7 000 SX instructions on the manipulator against 5 400 +
    7 900 here.
``"sqp-condensed"``
    The same Gauss–Newton SQP (same tolerances, same minimizer), condensed
    *numerically* at every iteration (:class:`_CondensedGNSQP`): one buffered SX
    linearization of the single-shooting problem, the sensitivities of both
    trajectories by forward substitution through the gap rows' Jacobian blocks, the
    condensed Hessian as a ``syrk`` of the cost's square root times the sensitivities,
    and the dense QP in the inputs and slacks: first solved on the previous working set
    (one Cholesky factorization, accepted only if the QP's KKT conditions hold — the
    usual case on a warm step), else by qpOASES hot-started from its own. It builds in
    well under a second at any size (the symbolic expression of ``"sqp"`` grows like
    N² nx² nu for the sensitivities and N³ nu² nx for the Hessian), and the LBNMPC's second
    trajectory does not enlarge its QP. Cold starts as ``"sqp"``.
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

``"sqp-hpipm"``
    Gauss–Newton SQP on the full multiple-shooting NLP, our own loop (:class:`_SparseSQP`:
    one buffered SX linearization and one buffered QP per iteration), the QPs solved by
    HPIPM with CasADi's automatic detection of the stage structure. Slower than
    ``"sqp-condensed"`` at every size measured (the LBNMPC doubles its stage state,
    and each QP takes ms), and hpipm hits its iteration limit on some of the
    manipulator's soft-terminal LBNMPC QPs (fallbacks).
``"sqp-qrqp"``
    CasADi's ``sqpmethod`` on the symbolically condensed NLP (separate Hessian and
    Jacobian oracles: what ``"sqp"`` was before) with the active-set ``qrqp`` (a proximal
    1e-4 on the slacks stops most of its cycling on the dense QPs). Slower than qpOASES
    here and less robust: qrqp still hits its iteration limit on some dense QPs
    (reported; the controller falls back).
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

``jit=True`` compiles the SX functions of ``"sqp"``, ``"sqp-condensed"`` (linearization,
QP data or Jacobian) and ``"rti"`` (linearization, result map) through the same cache;
for the others it sets CasADi's ``jit`` options (recompiled at every build).

The controller runs every solve with OpenBLAS on one thread (:class:`SingleThreadedBLAS`):
on these small matrices its threads only synchronize, and on busy shared cores that
made a 240 × 120 product 100× slower and qpOASES's hot start 15× slower.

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

import contextlib
import ctypes
import hashlib
import io
import os
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dpotrf, dpotrs

from .builder import BuiltNLP

#: Solver names accepted by :class:`~lbnmpc.mpc.LBNMPC`.
SOLVERS: tuple[str, ...] = ("auto", "ipopt", "sqp", "sqp-condensed", "sqp-qrqp", "sqp-ms",
                            "sqp-hpipm", "sqp-exact", "fatrop", "rti", "rti-qrqp",
                            "sqp-codegen")

#: Back-ends that are not robust on the test problems (fallbacks on the manipulator's
#: soft-terminal LBNMPC run, or no convergence): kept for comparison and diagnosis, they
#: emit an :class:`ExperimentalSolverWarning` when built.
EXPERIMENTAL: tuple[str, ...] = ("sqp-hpipm", "sqp-qrqp", "sqp-ms", "sqp-exact", "fatrop",
                                 "rti-qrqp", "sqp-codegen")


class ExperimentalSolverWarning(UserWarning):
    """A back-end of :data:`EXPERIMENTAL` was built: it may fall back on some steps."""


#: ``solver="auto"`` takes the symbolically condensed SQP (``"sqp"``: one SX function for
#: the QP data, the least overhead per iteration) while ``nx · N · nu`` is at most this
#: and ``N³ · nu² · nx`` at most :data:`AUTO_GRAM_MAX`, else the numerically condensed
#: one (``"sqp-condensed"``: tens of small numpy calls per iteration, but its cost grows
#: like the dense QP, not like the symbolic expression: the sensitivities' N² nx² nu and
#: the Hessian's Gram, N³ nu² nx). Measured by ``benchmarks/bench_scale.py`` (whole
#: controller step, chain plant, both in the same run): ``"sqp"`` faster at 2·50·1 = 100
#: (0.51 vs 0.59 ms), 4·20·2 = 160 (0.37 vs 0.43) and 6·10·3 = 180 (0.30 vs 0.39), even at
#: 8·10·4 = 320 (0.42 vs 0.43); ``"sqp-condensed"`` faster at 4·30·2 = 240 (0.54 vs 0.72),
#: 8·20·4 = 640 (0.67 vs 1.18) and at 2·100·1 = 200 (0.86 vs 1.78: the Gram, N³ nu² nx =
#: 2e6); the manipulator is 4·7·2 = 56.
AUTO_DENSE_MAX = 200
#: The second bound of ``solver="auto"``'s rule, on ``N³ · nu² · nx`` (the symbolic Gram's
#: size): 2.5e5 is the 2·50·1 chain, measured faster with ``"sqp"``; 2e6 (2·100·1) was not.
AUTO_GRAM_MAX = 250_000

#: Largest ``rows × dependent variables`` for which the numeric condensing keeps the
#: rows' state Jacobian dense (see :class:`_CondensedGNSQP`).
DENSE_JY_MAX = 50_000

#: SQP iterations after which the condensed SQPs check every QP's status. Before, only a
#: non-finite step is checked and the convergence test judges the iterates — and the QP
#: whose multipliers a converged solve returns is always checked (pr and du do not see
#: the multipliers' signs).
QP_STATS_AFTER = 3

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

    def __init__(self, fn: ca.Function, remake: Any = None) -> None:
        self.fn = fn
        #: builds an equal Function with fresh memories, for :meth:`renew` (QP solvers)
        self.remake = remake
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

    def renew(self) -> None:
        """A fresh CasADi memory on the same arrays (what a solver keeps between calls —
        qpOASES's working set, for one — is forgotten, so a reset run repeats bit for bit).
        """
        if self.remake is not None:
            # A new memory of the same Function is not enough: CasADi hands released
            # memories out again, so from the third run on qpOASES hot-started from an
            # earlier run's working set. A new Function has only fresh memories.
            self.fn = self.remake()
        elif "External" in self.fn.class_name():
            return  # compiled code keeps no solver state between calls; a second memory of
            # a loaded library is not supported by CasADi's buffer (it crashed)
        self.buf, self._call = self.fn.buffer()
        self.rebind()

    def __call__(self) -> None:
        """Evaluate: read ``arg``, write ``res``."""
        self._call()



    def stats(self) -> dict[str, Any]:
        """The statistics of the last call (solvers: ``return_status``, ...)."""
        return dict(self.buf.stats())


def _buffered_conic(name: str, plugin: str, sparsity: dict[str, Any],
                    opts: dict[str, Any]) -> Buffered:
    """A buffered ``ca.conic`` that :meth:`Buffered.renew` builds anew (fresh solver state)."""
    def make() -> ca.Function:
        return ca.conic(name, plugin, sparsity, opts)

    return Buffered(make(), remake=make)


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Silence output written by C/C++ code to the process's stdout (fd 1).

    qpOASES prints its licence banner whenever a solver memory is created (a build, a
    reset, a QP solver renewed after a failure); CasADi sends it through Python's
    ``sys.stdout``, which is redirected as well.

    C++ writes to file descriptor 1 whatever ``sys.stdout`` is (under ipykernel it is a
    stream on another descriptor, under pytest a capture), so fd 1 itself is redirected.
    The C library's own stdout buffer is flushed on the way in and out: when fd 1 is a
    file or a pipe, C buffers fully, and text written while silenced would otherwise
    reach the real stdout at the next flush (a banner showed up in captured output so).
    """
    fd = 1
    try:
        os.fstat(fd)
    except OSError:  # no fd 1 at all (a daemon): nothing to silence
        yield
        return
    for stream in (sys.stdout, sys.__stdout__):
        with contextlib.suppress(AttributeError, OSError, ValueError):
            stream.flush()
    _c_flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        # CasADi routes its own C++ output (and qpOASES's, through it) to Python's
        # sys.stdout, which under pytest or ipykernel is not fd 1: silence that too.
        with quiet_casadi_stdout():
            yield
    finally:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            sys.stdout.flush()
        _c_flush()
        os.dup2(saved, fd)
        os.close(saved)


class _Discard(io.TextIOBase):
    """A text stream that drops what is written to it."""

    def write(self, text: str) -> int:
        """Drop ``text``; report it written."""
        return len(text)


def quiet_casadi_stdout() -> contextlib.AbstractContextManager:
    """Drop what CasADi's plugins print through Python's ``sys.stdout`` (~1 µs).

    qpOASES's messages ("ERROR: Premature homotopy termination ..." on an infeasible
    QP, its banner) reach Python this way, whatever ``printLevel`` says; the back-ends
    wrap their own QP calls in this (the controller reports failures itself). NLP
    solvers (IPOPT's iteration output, when asked for) are not silenced.
    """
    return contextlib.redirect_stdout(_Discard())


def _c_flush() -> None:
    """``fflush(NULL)``: write out every C stdio buffer (no-op where libc is not found)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


def _renew_quietly(qp: Buffered) -> None:
    """Rebuild a QP solver after a failed solve, without its banner.

    A QP on NaN data (or a failed one) can leave qpOASES's hot-start state broken: later
    QPs then returned NaN multipliers with finite steps. A new qpOASES memory prints its
    licence banner, hence the silencing.
    """
    with quiet_c_stdout():
        qp.renew()


def reset_solver(solver: Any) -> None:
    """Forget what ``solver`` (a back-end of :func:`make_solver`) carries between calls.

    Renews the memory of every :class:`Buffered` function it holds, one level into the
    objects it delegates to (a cold-start IPOPT, a condensation); what a call computes from
    its arguments alone is unchanged. The controller calls this on ``reset()``.
    """
    seen: set[int] = set()

    def visit(obj: Any, depth: int) -> None:
        if id(obj) in seen or depth > 2:
            return
        seen.add(id(obj))
        if isinstance(obj, Buffered):
            obj.renew()
            return
        for value in getattr(obj, "__dict__", {}).values():
            if isinstance(value, Buffered) or type(value).__module__ == __name__:
                visit(value, depth + 1)

    visit(solver, 0)



class SingleThreadedBLAS:
    """A context manager that runs its block with every loaded OpenBLAS on one thread.

    The online problems are small (matrices of a few hundred rows): OpenBLAS's threads
    only add synchronization, and on a machine whose cores are busy (2 shared cores in
    ``benchmarks/bench_scale.py``) a 240 × 120 ``syrk`` took 11 ms instead of 0.1 ms
    and qpOASES's dense QP 5 ms instead of 0.3 ms. Both numpy's OpenBLAS and CasADi's
    (qpOASES, IPOPT's MUMPS) are found in ``/proc/self/maps`` once; entering sets their
    thread count to 1, leaving restores it (a few µs). A no-op where no OpenBLAS is
    found (other BLAS, other systems).
    """

    _setters: list[tuple[Any, Any]] | None = None

    @classmethod
    def _find(cls) -> list[tuple[Any, Any]]:
        if cls._setters is None:
            import ctypes

            found: list[tuple[Any, Any]] = []
            try:
                with open("/proc/self/maps") as fh:
                    paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()
                                    and ln.split()[-1].startswith("/")})
            except OSError:
                paths = []
            for path in paths:
                try:
                    lib = ctypes.CDLL(path)
                except OSError:
                    continue
                for pre, suf in (("openblas", ""), ("scipy_openblas", "64_"),
                                 ("openblas", "64_")):
                    get = getattr(lib, f"{pre}_get_num_threads{suf}", None)
                    put = getattr(lib, f"{pre}_set_num_threads{suf}", None)
                    if get is not None and put is not None:
                        get.restype = ctypes.c_int
                        put.argtypes = [ctypes.c_int]
                        found.append((get, put))
                        break
            cls._setters = found
        return cls._setters

    def __init__(self) -> None:
        self.setters = self._find()
        self.saved: list[int] = []

    def __enter__(self) -> SingleThreadedBLAS:
        self.saved = [get() for get, _ in self.setters]
        for (_, put), n in zip(self.setters, self.saved, strict=True):
            if n != 1:
                put(1)
        return self

    def __exit__(self, *exc: object) -> None:
        for (_, put), n in zip(self.setters, self.saved, strict=True):
            if n != 1:
                put(n)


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
        self.qp = _buffered_conic("ssqp_qp", plugin, {"h": fn.sparsity_out(0),
                                                     "a": fn.sparsity_out(2)}, qopts)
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
            with quiet_casadi_stdout():  # qpOASES's messages (see there)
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
        if status != "Solve_Succeeded" and it:
            _renew_quietly(self.qp)
        self._stats = {"return_status": status, "iter_count": it, "success":
                       status == "Solve_Succeeded", "pr_inf": pr, "du_inf": du}
        return {"x": w, "f": float(r[4][0]), "g": g.copy(), "lam_g": lam_g, "lam_x": lam_x}

    def stats(self) -> dict[str, Any]:
        return self._stats



class _CondensedGNSQP:
    """Gauss–Newton SQP on the condensed NLP (dense QPs in z), our own loop.

    ``condensing="numeric"`` (``"sqp-condensed"``) condenses with numpy at every iteration
    (steps 2–3 below); ``condensing="symbolic"`` (``"sqp"``) has steps 2–3 written out as
    one SX function once (:meth:`_symbolic_qp_data`) and sends the QPs straight to
    qpOASES.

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
       :func:`_working_set_qp` when that is optimal (checked), else by qpOASES, which
       CasADi *hot-starts* from its previous working set (the same conic object across
       iterations and steps; rebuilt after a failed solve).

    Both trajectories of the LBNMPC are functions of ``z``: the QP has the ``N nu``
    inputs and the slacks whatever the number of trajectories. Full steps from the warm
    start; converged when bound and row violation ≤ ``tol_pr``, the condensed
    Lagrangian gradient ≤ ``tol_du`` (``sqpmethod``'s test), everything finite, the
    multipliers complementary (:func:`_complementarity` ≤ ``tol_comp``) and the QP that
    gave them successful: the same KKT point as the full NLP. Cold starts (no
    multipliers) go to IPOPT.
    """

    def __init__(self, built: BuiltNLP, qp: str, fopts: dict[str, Any], tol_pr: float = 1e-8,
                 tol_du: float = 1e-6, max_iter: int = 50, slack_reg: float = 1e-8,
                 condensing: str = "numeric", working_set: bool | None = None) -> None:
        import scipy.sparse as sp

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
        #: multiplier to its side, at a converged point (see :func:`_complementarity`)
        self.tol_comp = 1e-6
        # ---- the linearization: SX functions of (z, p) and of w, linear in N
        fg = ca.Function("nc_fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]]).expand()
        # The constraint Jacobian at w(z), evaluated only when a QP follows (not on the
        # convergence test that ends a solve)
        # (symbolic condensing reads only its sparsity: not compiled then)
        self.jac = Buffered(_sx(ca.Function("nc_jac", [nlp["x"], nlp["p"]], [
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
            for blk_rows in _row_blocks(rows, rows_of, is_z):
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
            self.blocks.append((_as_slice(out_pos), _as_slice(prev_pos), slice(lo, hi),
                                _as_slice(zc), slice(e_off, e_off + ne), e_map.shape,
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
        for run in _batched_runs(self.blocks):
            self.steps.append(self._step_views(run))
        # ---- rows kept: all but the x0 and gap rows; finite bounds on y become rows
        drop = np.zeros(n_g, bool)
        drop[np.concatenate([built.idx_g_x0, *built.idx_g_gap]).astype(int)] = True
        self.rows = rows_kept = np.flatnonzero(~drop)
        self.sb = np.array([j for j in range(ny) if np.isfinite(built.lbx[y[j]])
                            or np.isfinite(built.ubx[y[j]])], int)
        nr, nsb = rows_kept.size, self.sb.size
        self.nc = nc = nr + nsb
        # The linearization gives what needs no condensing: the QP's bounds (its outputs
        # are the QP's lba/uba/lbx/ubx buffers), the condensed Lagrangian's gradient (one
        # reverse sweep through the simulation, a few rollouts' cost) and the convergence
        # test's residuals, so the test after a step needs no condensing.
        lam_c, lam_z = ca.SX.sym("lam_c", nc), ca.SX.sym("lam_z", nz)
        lbc, ubc = ca.SX.sym("lbc", nc), ca.SX.sym("ubc", nc)
        lbz, ubz = ca.SX.sym("lbz", nz), ca.SX.sym("ubz", nz)
        cz = ca.vertcat(lin_out[1][rows_kept.tolist()], w[y[self.sb].tolist()])
        lag = lin_out[0] + ca.dot(lam_c, cz)
        viol = ca.vertcat(lbc - cz, cz - ubc, lbz - z, z - ubz, 0)
        # One reverse sweep, of the Lagrangian: the QP's ∇f = ∇L − A_cᵀ λ_c is recovered
        # in :meth:`_qp_data` from the rows the QP needs anyway (a second sweep for ∇f
        # was a third of this function's instructions).
        grad_lag = ca.gradient(lag, z)
        self.lin = Buffered(_sx(ca.Function("nc_lin", [z, p, lam_c, lam_z, lbc, ubc, lbz, ubz], [
            w, *lin_out, grad_lag, lbc - cz, ubc - cz, lbz - z, ubz - z,
            ca.mmax(viol), ca.norm_inf(grad_lag + lam_z)]), fopts))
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
        L = _psd_factor(sp, H0[np.ix_(y, y)], drop_below=1e-7)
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
        self.Lt = _psd_factor(sp, Ht[np.ix_(y, y)], drop_below=0.0)
        # ---- the dense QP (qpOASES hot-starts from its previous working set)
        plugin, qopts = _qp_choice(built, qp, dense=True)
        self.qp = _buffered_conic("nc_qp", plugin, {"h": ca.Sparsity.dense(nz, nz),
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
            self._symbolic_qp_data(built, p, w, fopts)
        #: QPs solved from the previous working set (no qpOASES call), over the lifetime
        self.n_guessed = 0
        self.cold: Any = None
        self._stats: dict[str, Any] = {}

    def _step_views(self, run: list[tuple]) -> tuple:
        """``(E, S_prev, S_out, S_out[.., inputs], F)`` views for a run of blocks.

        One block gives 2-D views; a run of ``r`` stacked blocks (the nominal and the
        learned trajectory of a stage: same shapes, adjacent rows and buffers) gives 3-D
        views of shape ``(r, ...)``, so that one batched ``matmul`` does the run.
        """
        S, r = self.S, len(run)
        rows_, prev, cols, zc, e_sl, e_shape, f_sl, f_shape, _ = run[0]
        for b in run:
            if (b[5][1] and not isinstance(b[1], slice)) or (
                    b[7][1] and not isinstance(b[3], slice)):
                raise ValueError("a block's previous variables or inputs are not contiguous")
        if r == 1:
            out = S[rows_, cols]
            return (self.Ebuf[e_sl].reshape(e_shape) if e_shape[1] else None,
                    S[prev, cols] if e_shape[1] else None, out,
                    out[:, zc] if f_shape[1] else None,
                    self.Fbuf[f_sl].reshape(f_shape) if f_shape[1] else None)
        nb, ncols = e_shape[0], cols.stop - cols.start
        out = _split_rows(S[rows_.start:run[-1][0].stop, cols], r, nb, ncols, S)
        E = (self.Ebuf[e_sl.start:run[-1][4].stop].reshape(r, *e_shape)
             if e_shape[1] else None)
        Sp = (_split_rows(S[prev.start:run[-1][1].stop, cols], r, e_shape[1], ncols, S)
              if e_shape[1] else None)
        F = (self.Fbuf[f_sl.start:run[-1][6].stop].reshape(r, *f_shape)
             if f_shape[1] else None)
        return E, Sp, out, out[:, :, zc] if f_shape[1] else None, F

    def _symbolic_qp_data(self, built: BuiltNLP, p: Any, w: Any,
                          fopts: dict[str, Any]) -> None:
        """The QP's ``H`` and ``A`` as one SX function of ``(w, p, λ_T⁺)`` (``"sqp"``).

        The same arithmetic as :meth:`_condense` and :meth:`_hessian` — the forward
        substitution through the gap rows' Jacobian blocks, ``Hzz + (Lᵀ S)ᵀ(Lᵀ S) +
        λ_T⁺ (L_Tᵀ S)ᵀ(L_Tᵀ S)`` with only the lower triangle computed — written out
        symbolically once, so that an iteration costs one buffered call instead of tens
        of small numpy calls. The expression grows like N² nx² nu (sensitivities) and
        N³ nu² nx (the Gram): for small problems (:func:`auto_solver`). It reads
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
        if J.sparsity() != self.jac.fn.sparsity_out(0):
            raise ValueError("the constraint Jacobian's pattern changed under substitution")
        jpad = ca.vertcat(*[J.nz[i] for i in range(J.nnz())], ca.SX(0))
        Ev = jpad[self.e_map.tolist()] * ca.DM(self.e_sign)
        Fv = jpad[self.f_map.tolist()] * ca.DM(self.f_sign)
        ny, nz = self.ny, self.nz

        def idx(sl: Any, n: int) -> list[int]:
            return list(range(*sl.indices(n))) if isinstance(sl, slice) else [int(i) for i in sl]

        S = ca.SX(ny, nz)
        for rows_, prev, cols, zc, e_sl, e_shape, f_sl, f_shape, _ in self.blocks:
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
        rows, y = self.rows.tolist(), self.y.tolist()
        Jr = J[rows, :]
        A = ca.vertcat(Jr[:, self.idx_z.tolist()] + ca.mtimes(Jr[:, y], S), S[self.sb.tolist(), :])

        def gram(M: Any) -> Any:
            if M.shape[0] == 0:
                return ca.SX(nz, nz)
            F = ca.mtimes(ca.DM(sp.csc_matrix(M)), S)
            return ca.tril(ca.mtimes(F.T, F))  # only the lower triangle is evaluated

        lt = ca.SX.sym("lam_t")
        Hl = ca.tril(ca.DM(self.Hzz)) + gram(self.L) + lt * gram(self.Lt)
        H = Hl + ca.tril(Hl, False).T
        self.qpd = Buffered(_sx(ca.Function("sc_qp", [w_in, p, lt],
                                            [ca.densify(H), ca.densify(A)]), fopts))
        self.qpd.link_arg(0, self.lin.res[0])
        self.qpd.link_arg(1, self.lin.arg[1])
        qi = self.qp.i_in
        self.qp.link_arg(qi["h"], self.qpd.res[0])
        self.qp.link_arg(qi["a"], self.qpd.res[1])
        self.Hq = self.qpd.res[0].reshape(nz, nz)
        self.Aq = self.qpd.res[1].reshape(nz, self.nc).T

    def _qp_data(self, lam_a: NDArray) -> None:
        """The condensed QP's ``H``, ``A`` and ``g`` at the last linearization, into the QP.

        ``lam_a`` must be the row multipliers the linearization was evaluated with.
        """
        if self.qpd is None:
            self._condense()
            self._hessian(lam_a)
        else:
            lt = float(lam_a[self.i_row_term]) if self.i_row_term >= 0 else 0.0
            self.qpd.arg[2][0] = lt if lt > 0 else 0.0  # as _hessian: negative or NaN → 0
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
        A[nr:] = S[self.sb]

    def _hessian(self, lam_a: NDArray) -> None:
        """The condensed Gauss–Newton Hessian at the last :meth:`_condense`, into the QP."""
        S, H = self.S, self.Hq
        F = self.L @ S
        H[:] = self.Hzz
        for rows, m in self.chunks:
            Fc = F[rows, :m]
            H[:m, :m] += Fc.T @ Fc  # syrk: Fc.T is a view of Fc
        if self.i_row_term >= 0:
            # A negative multiplier estimate would make the Hessian indefinite (as in
            # builder._gauss_newton_hessian).
            lt = max(float(lam_a[self.i_row_term]), 0.0)
            if lt > 0:
                Ft = np.sqrt(lt) * (self.Lt @ S)
                H += Ft.T @ Ft

    def __call__(self, **args: Any) -> dict[str, Any]:
        if self.cold is not None and (args.get("lam_g0") is None or args.get("lam_x0") is None):
            sol = self.cold(**args)  # cold start: IPOPT's globalization, as for "sqp"
            self._stats = self.cold.stats()
            return sol
        n_w, n_g, nr = self.n_w, self.n_g, self.rows.size
        iz, y, sb = self.idx_z, self.y, self.sb
        w0 = _vec(args["x0"], n_w)
        p = _vec(args["p"], self.n_p)
        lbx, ubx = _vec(args["lbx"], n_w), _vec(args["ubx"], n_w)
        lbg, ubg = _vec(args["lbg"], n_g), _vec(args["ubg"], n_g)
        lbz, ubz = lbx[iz], ubx[iz]
        lbc = np.concatenate([lbg[self.rows], lbx[y[sb]]])
        ubc = np.concatenate([ubg[self.rows], ubx[y[sb]]])
        lg, lx = args.get("lam_g0"), args.get("lam_x0")
        lam_a = np.zeros(self.nc)
        lam_z = np.zeros(self.nz)
        if lg is not None and lx is not None:
            lg, lx = _vec(lg, n_g), _vec(lx, n_w)
            lam_a[:nr], lam_a[nr:] = lg[self.rows], lx[y[sb]]
            lam_z[:] = lx[iz]
        z = w0[iz].copy()
        la, r = self.lin.arg, self.lin.res
        la[1][:], la[4][:], la[5][:], la[6][:], la[7][:] = p, lbc, ubc, lbz, ubz
        guessed0 = self.n_guessed
        qr, qo = self.qp.res, self.qp.i_out
        it, status = 0, "Maximum_Iterations_Exceeded"
        pr = du = np.inf
        qp_unread = False  # whether the multipliers come from a QP whose status is unread
        while True:
            status = "Maximum_Iterations_Exceeded"  # what this iteration ends as, unless...
            la[0][:], la[2][:], la[3][:] = z, lam_a, lam_z
            self.lin()
            pr, du = float(r[8][0]), float(r[9][0])
            if pr <= self.tol_pr and du <= self.tol_du:
                # CasADi's mmax / norm_inf skip NaN entries (C fmax), so pr and du alone
                # would pass a point whose states, objective, rows or gradient are NaN.
                status = ("Solve_Succeeded" if np.isfinite(r[1][0]) and np.isfinite(r[0]).all()
                          and np.isfinite(r[2]).all() and np.isfinite(r[3]).all()
                          else "Invalid_Number_Detected")
                if status == "Solve_Succeeded" and qp_unread:
                    # pr and du do not see the multipliers' signs: the QP that gave them
                    # must have succeeded (read once per solve, the last QP only).
                    st = self.qp.buf.stats()
                    if not st.get("success", False):
                        status = f"QP_Failed ({st.get('return_status')})"
                comp = max(_complementarity(lam_a, r[4], r[5]),
                           _complementarity(lam_z, r[6], r[7]))
                if status != "Solve_Succeeded" or comp <= self.tol_comp:
                    break
                # Stationary and feasible, but a row with a nonzero multiplier is off the
                # side its sign says (a wrong working set): iterate on.
                status = "Multipliers_Not_Complementary"
            if not (np.isfinite(pr) and np.isfinite(du)):
                status = "Invalid_Number_Detected"
                break
            if it >= self.max_iter:
                break
            self._qp_data(lam_a)
            it += 1
            guess = _working_set_qp(self.Hq, self.grad, self.Aq, r[4], r[5], r[6], r[7],
                                    lam_a, lam_z) if self.working_set else None
            if guess is not None:  # the previous active set is optimal: no qpOASES call
                self.n_guessed += 1
                dz, lam_a[:], lam_z[:] = guess
                z = z + dz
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
            z = z + dz
            lam_a[:] = qla
            lam_z[:] = qlx
        if status != "Solve_Succeeded" and it:
            _renew_quietly(self.qp)
        self._stats = {"return_status": status, "iter_count": it,
                       "success": status == "Solve_Succeeded", "pr_inf": pr, "du_inf": du,
                       "qp_from_working_set": self.n_guessed - guessed0}
        lam_g = np.zeros(n_g)
        lam_g[self.rows] = lam_a[:nr]
        lam_x = np.zeros(n_w)
        lam_x[iz] = lam_z
        lam_x[y[sb]] = lam_a[nr:]
        return {"x": r[0].copy(), "f": float(r[1][0]), "g": r[2].copy(), "lam_g": lam_g,
                "lam_x": lam_x}

    def stats(self) -> dict[str, Any]:
        return self._stats


def _working_set_qp(H: NDArray, g: NDArray, A: NDArray, lba: NDArray, uba: NDArray,
                    lbx: NDArray, ubx: NDArray, lam_a: NDArray, lam_x: NDArray,
                    tol: float = 1e-9) -> tuple[NDArray, NDArray, NDArray] | None:
    """The QP's solution if the working set of ``lam_a``, ``lam_x`` is optimal, else None.

    ``min ½ xᵀHx + gᵀx`` s.t. ``lba ≤ Ax ≤ uba``, ``lbx ≤ x ≤ ubx``, with the rows and
    bounds whose multiplier is nonzero held at the side its sign says (CasADi's sign
    convention: positive at an upper bound). The equality-constrained problem is solved
    by a Cholesky factorization of the free variables' Hessian and the Schur complement
    of the active rows (LAPACK: tens of µs, against a few hundred for qpOASES's
    hot start, which refactorizes the new Hessian), and the result is accepted only if
    it satisfies the QP's KKT conditions — every row and bound within ``tol`` and every
    multiplier of the right sign — so it is the QP's unique minimizer (H ≻ 0 on the free
    variables); otherwise the caller runs the active-set solver.
    """
    at_up, at_lo = lam_x > 0, lam_x < 0
    fixed = np.flatnonzero(at_up | at_lo)
    x = np.zeros(g.size)
    x[at_up], x[at_lo] = ubx[at_up], lbx[at_lo]
    xb = x[fixed]
    act = np.flatnonzero(lam_a)
    bw = np.where(lam_a[act] > 0, uba[act], lba[act])
    if not (np.isfinite(xb).all() and np.isfinite(bw).all()):
        return None
    # Fixed variables: identity rows and columns (cheaper than extracting the free block).
    # LAPACK works in Fortran order: H is symmetric, so the transposed copy is the same
    # matrix already in that order, and the right-hand sides are built in it (f2py would
    # copy C-ordered arrays first).
    n = g.size
    Hm = H.copy().T
    Aw = A[act]
    B = np.empty((n, 1 + act.size), order="F")
    np.negative(g, out=B[:, 0])
    if fixed.size:
        B[:, 0] -= H[:, fixed] @ xb
        bw = bw - Aw[:, fixed] @ xb
        Hm[fixed, :] = 0.0
        Hm[:, fixed] = 0.0
        Hm[fixed, fixed] = 1.0
        B[fixed, 0] = xb
        Aw[:, fixed] = 0.0
    B[:, 1:] = Aw.T
    c, info = dpotrf(Hm, lower=1, overwrite_a=1)
    if info != 0:
        return None
    X, info = dpotrs(c, B, lower=1, overwrite_b=1)
    if info != 0:
        return None
    mu = np.zeros(0)
    if act.size:
        try:
            mu = np.linalg.solve(Aw @ X[:, 1:], Aw @ X[:, 0] - bw)
        except np.linalg.LinAlgError:
            return None
        x = X[:, 0] - X[:, 1:] @ mu
    else:
        x = X[:, 0]
    la = np.zeros(lam_a.size)
    la[act] = mu
    lx = np.zeros(g.size)
    if fixed.size:
        lx[fixed] = -(H[fixed] @ x + g[fixed] + A[:, fixed].T @ la)
    ax = A @ x
    ineq = lba[act] != uba[act]  # an equality row's multiplier may have either sign
    up = lam_a[act] > 0
    dual_ok = ((mu[up & ineq] >= -tol).all() and (mu[~up & ineq] <= tol).all()
               and (lx[at_up] >= -tol).all() and (lx[at_lo] <= tol).all())
    if not dual_ok:
        return None
    primal = max((lba - ax).max(initial=0.0), (ax - uba).max(initial=0.0),
                 (lbx - x).max(initial=0.0), (x - ubx).max(initial=0.0))
    # The working set must also hold: the Schur complement loses digits when H has tiny
    # entries (the slacks' 1e-8 against their O(1e3) linear cost made an active row end
    # 1.3e-5 inside its bound on the manipulator), and feasibility alone does not see it.
    side = np.where(up, uba[act], lba[act])
    held = np.abs(ax[act] - side).max(initial=0.0)
    if not (primal <= tol and held <= tol * (1.0 + np.abs(side).max(initial=0.0))
            and np.isfinite(x).all()):
        return None
    return x, la, lx


def _complementarity(lam: NDArray, lo_res: NDArray, up_res: NDArray) -> float:
    """How far the multipliers ``lam`` are from complementary to their rows or bounds.

    ``lo_res = lb − c`` and ``up_res = ub − c`` at the point; a positive multiplier
    belongs at the upper side, a negative one at the lower (CasADi's convention). Returns
    the largest ``min(|λ_i|, 1) · |distance of c_i to that side|`` over the nonzero
    multipliers: 0 at a KKT point, ``inf`` for a multiplier at an unbounded side.
    """
    nz = np.flatnonzero(lam)
    if nz.size == 0:
        return 0.0
    la = lam[nz]
    dist = np.where(la > 0, up_res[nz], -lo_res[nz])
    return float((np.minimum(np.abs(la), 1.0) * np.abs(dist)).max())


def _batched_runs(blocks: list[tuple]) -> list[list[tuple]]:
    """Consecutive substitution blocks grouped into runs one batched matmul can do.

    Blocks join a run when they have the same shapes, columns and input columns, no row
    signs, their output rows, previous rows and gathered buffers follow each other, and
    none reads what the run writes (a batched matmul computes all outputs from the inputs
    before the call, so a chain — stage k+1 from stage k — must stay sequential).
    """
    runs: list[list[tuple]] = []
    for b in blocks:
        if runs and _joins(runs[-1], b):
            runs[-1].append(b)
        else:
            runs.append([b])
    return runs


def _joins(run: list[tuple], b: tuple) -> bool:
    """Whether block ``b`` continues ``run`` (see :func:`_batched_runs`)."""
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


def _split_rows(view: NDArray, r: int, nrow: int, ncol: int, base: NDArray) -> NDArray:
    """``view`` (r·nrow × ncol, a strided view of ``base``) as an ``(r, nrow, ncol)`` view."""
    out = view.reshape(r, nrow, ncol)
    if not np.shares_memory(out, base):
        raise ValueError("a batched block is not a view of S")  # reshape copied
    return out


def _row_blocks(rows: NDArray, rows_of: list[list[int]], is_z: NDArray) -> list[list[int]]:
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


def _as_slice(idx: NDArray) -> NDArray | slice:
    """``idx`` as a slice when it is a contiguous increasing range (cheaper indexing)."""
    idx = np.asarray(idx, int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def _psd_factor(sp: Any, M: NDArray, drop_below: float) -> Any:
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
        self.qp = _buffered_conic("rti_qp", plugin, {"h": ca.Sparsity.dense(c.nz, c.nz),
                                                    "a": J.sparsity()}, qopts)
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
            with quiet_casadi_stdout():  # qpOASES's messages (see there)
                self.qp()
            st = self.qp.buf.stats()
            dz = r[ro["x"]]
            # qpOASES can report success on NaN data (a NaN θ̂): non-finite output fails
            finite = bool(np.isfinite(dz).all() and np.isfinite(r[ro["lam_a"]]).all()
                          and np.isfinite(r[ro["lam_x"]]).all())
            ok = bool(st.get("success", False)) and finite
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
        if not ok:
            _renew_quietly(self.qp)
        why = st.get("return_status") if finite else "non-finite output"
        self._stats = {"return_status": RTI_STATUS if ok else f"RTI_QP_Failed ({why})",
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
    """The back-end ``solver="auto"`` picks for ``built``: ``"sqp"`` or ``"sqp-condensed"``.

    ``"sqp"`` (symbolically condensed) while ``nx · N · nu <= AUTO_DENSE_MAX`` and
    ``N³ · nu² · nx <= AUTO_GRAM_MAX``, where ``nx`` is the plant's state dimension (the
    stage-0 state), ``N`` the horizon and ``nu`` the plant's input count (inputs without
    slacks); ``"sqp-condensed"`` (numerically condensed) otherwise.
    """
    N = len(built.stage_nu)
    nx = int(built.stage_nx[0]) if built.stage_nx else 0
    nu = int(built.idx_u.shape[1]) if built.idx_u.ndim == 2 else 0
    small = nx * N * nu <= AUTO_DENSE_MAX and N ** 3 * nu ** 2 * nx <= AUTO_GRAM_MAX
    return "sqp" if small else "sqp-condensed"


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
                      f"see lbnmpc.mpc.solvers); use 'auto', 'sqp', 'sqp-condensed', 'rti' "
                      f"or 'ipopt'", ExperimentalSolverWarning, stacklevel=3)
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
    condensed = name in ("sqp-qrqp", "rti", "rti-qrqp", "sqp-codegen")
    rti_tol = float(options.pop("rti_tol", 1e-5))
    cold_start = options.pop("cold_start", "ipopt")
    if cold_start not in ("ipopt", None):
        raise ValueError(f"cold_start must be 'ipopt' or None, got {cold_start!r}")
    rti_max_iter = int(options.pop("rti_max_iter", 3))
    rti_step_tol = float(options.pop("rti_step_tol", np.inf))
    qp = options.pop("qp", None) or {"sqp": "qpoases", "rti": "qpoases",
                                     "sqp-condensed": "qpoases",
                                     "sqp-hpipm": "hpipm"}.get(name, "qrqp")
    slack_given = "slack_reg" in options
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
    own_sqp = {"sqp": _CondensedGNSQP, "sqp-condensed": _CondensedGNSQP,
               "sqp-hpipm": _SparseSQP}
    if name in own_sqp:
        # Our own loops take their few options by name; anything else would be dropped
        # silently, so it is an error (CasADi's sqpmethod raised on unknown keys too).
        known = ("tol_pr", "tol_du", "max_iter") + (
            ("working_set",) if own_sqp[name] is _CondensedGNSQP else ())
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ValueError(f"solver {name!r} takes the options {list(known)} (and qp, "
                             f"cold_start{', slack_reg' if name != 'sqp-hpipm' else ''}); "
                             f"got {unknown}")
        kw: dict[str, Any] = {k: options.get(k, opts.get(k)) for k in known
                              if k in options or k in opts}
        if own_sqp[name] is _CondensedGNSQP:
            if slack_given:
                kw["slack_reg"] = slack_reg
            if name == "sqp":
                kw["condensing"] = "symbolic"
        elif slack_given:
            raise ValueError(f"solver {name!r} takes no slack_reg")
        sqp = own_sqp[name](built, qp, _jit_options(jit), **kw)
        if cold_start == "ipopt":
            sqp.cold = make_solver(built, "ipopt").function
        return SolverChoice(name, sqp, ok)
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
