"""Solver back-ends selectable by name, each built once from a :class:`BuiltNLP`.

Every back-end is returned as a :class:`SolverChoice` whose ``function`` is called like
a CasADi ``nlpsol`` (keyword arguments ``x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0``;
result dict with ``x, f, g, lam_x, lam_g``) and has ``stats()`` with ``return_status``
and ``iter_count``. All of them take the initial guess as given, evaluate the NLP in SX
(``expand``) and call CasADi through its buffer interface
(:mod:`lbnmpc.mpc.solvers.buffered`).

The package (issue 28: one core instead of twelve names):

* :mod:`lbnmpc.mpc.solvers.core` — ``GaussNewtonSQP``, the one Gauss–Newton SQP:
  linearization, condensing (symbolic or numeric), the dense QP
  (:mod:`lbnmpc.mpc.solvers.qp`), full steps, convergence and residual checks;
  ``"sqp"``, ``"sqp-condensed"`` and ``"rti"`` are its three settings;
* :mod:`lbnmpc.mpc.solvers.fused` — the symbolic core's iteration (QP data, QP, step,
  linearization) as one CasADi call;
* :mod:`lbnmpc.mpc.solvers.ipopt` — IPOPT on the full NLP (the reference and the cold
  start);
* :mod:`lbnmpc.mpc.solvers.process` (C stdout silencing, single-threaded BLAS),
  :mod:`lbnmpc.mpc.solvers.buffered`, :mod:`lbnmpc.mpc.solvers.compile` (generated C,
  cached on disk), :mod:`lbnmpc.mpc.solvers.condensing`,
  :mod:`lbnmpc.mpc.solvers.options`.

Names (:data:`SOLVERS`)
-----------------------
``"auto"`` (the controller's default)
    ``"sqp"`` on small problems (``nx · N · nu <= AUTO_DENSE_MAX`` and
    ``N³ · nu² · nx <= AUTO_GRAM_MAX``), else ``"sqp-condensed"`` (:func:`auto_solver`;
    the crossover is measured by ``benchmarks/bench_scale.py``).
``"ipopt"``
    Interior point, exact Hessian (robust reference).
``"sqp"``
    The core with ``condensing="symbolic"``: the states simulated from the inputs
    (builder's ``w_of_z``), the QP data of the condensed problem written out once as one
    SX function, the dense QPs solved by qpOASES hot-started. Iterated to convergence
    (``tol_pr`` 1e-8; ``tol_du`` 1e-6 on the scaled objective); same minimizer as the
    full NLP. Cold starts (no multipliers) go to IPOPT.
``"sqp-condensed"``
    The core with ``condensing="numeric"``: the sensitivities by forward substitution
    through the gap rows' Jacobian blocks at every iteration, the condensed Hessian as a
    ``syrk``, the QP first solved on the previous working set. Builds in well under a
    second at any size, where the symbolic expression grows like N³ nu² nx.
``"rti"``
    The real-time iteration on the same core: one QP from the shifted previous solution,
    another (up to ``rti_max_iter`` = 3) only while the new point violates a row or bound
    by more than ``rti_tol`` = 1e-5 (``rti_step_tol``, default off, also iterates while
    an input moves more than that). Cold calls are solved to convergence (IPOPT).

``jit=True`` compiles the core's SX functions (linearization, QP data, Jacobian) as C
through :func:`compile_cached` (seconds once, milliseconds on later builds).
:data:`REMOVED` names the seven back-ends removed in issue 28 and the numbers that
removed them; asking for one raises ValueError with that sentence.

The controller runs every solve with OpenBLAS on one thread (:class:`SingleThreadedBLAS`):
on these small matrices its threads only synchronize, and on busy shared cores that
made a 240 × 120 product 100× slower and qpOASES's hot start 15× slower.

Known traps (issue 6): osqp is not offered (its ADMM accuracy, ~1e-4, is too low for
the SQP to converge); the nominal trajectory and the slacks carry no curvature, so the
Gauss–Newton Hessian gets a 1e-8 diagonal there; ``qrqp`` (``options={"qp": "qrqp"}``)
cycles between "dropped/enforced for regularity" on its default 1e-8 dual tolerance when
the multipliers are O(1e3) (soft constraints), so it gets 1e-4 on the dense QPs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..builder import BuiltNLP
from .buffered import Buffered, reset_solver
from .compile import cache_dir, compile_cached, jit_options
from .core import DENSE_JY_MAX, QP_STATS_AFTER, RTI_STATUS, GaussNewtonSQP
from .ipopt import IPOPT_OK, ipopt_solver
from .process import SingleThreadedBLAS, quiet_c_stdout, quiet_casadi_stdout

__all__ = ["AUTO_DENSE_MAX", "AUTO_GRAM_MAX", "COLD_MAX_ITER", "COLD_START", "DENSE_JY_MAX",
           "QP_STATS_AFTER", "REMOVED", "RTI_STATUS", "SOLVERS", "Buffered",
           "SingleThreadedBLAS", "SolverChoice",
           "auto_solver", "cache_dir", "compile_cached", "make_solver", "quiet_c_stdout",
           "quiet_casadi_stdout", "reset_solver"]

#: Solver names accepted by :class:`~lbnmpc.mpc.LBNMPC`.
SOLVERS: tuple[str, ...] = ("auto", "ipopt", "sqp", "sqp-condensed", "rti")

#: The back-ends removed in issue 28, each with the measurement that removed it
#: (``docs/results/bench_mpc.json`` of 2026-12-15: whole controller step on the
#: manipulator's soft-terminal LBNMPC and on do-mpc's nominal NMPC, 300 steps, against
#: ``"sqp"``'s 0.343 / 0.193 ms median and ``"sqp"`` + ``jit``'s 0.249 / 0.149 ms).
REMOVED: dict[str, str] = {
    "fatrop": "11 fallbacks on the LBNMPC run, median step 1.36 ms (p95 4.5, max 18.9); "
              "0.396 ms on the NMPC",
    "sqp-hpipm": "2 fallbacks on the LBNMPC run, median step 0.894 ms; 0.308 ms on the "
                 "NMPC",
    "sqp-qrqp": "median step 0.509 ms on the LBNMPC (max 8.3), 0.298 ms on the NMPC "
                "(max 21.5)",
    "rti-qrqp": "1 fallback on the LBNMPC, 5 on the NMPC (max step 22 ms); median 0.434 / "
                "0.205 ms against 'rti''s 0.381 / 0.173",
    "sqp-ms": "median step 0.442 ms on the LBNMPC (max 4.9); 0.156 ms on the NMPC, slower "
              "than 'sqp' with jit (0.149); its one win, the cold first step (0.71 ms on "
              "the NMPC against 2.8), comes from skipping IPOPT's cold start",
    "sqp-codegen": "median step 0.344 ms on the LBNMPC (max 8.9), 0.248 ms on the NMPC, "
                   "slower than 'sqp' with jit (0.249 / 0.149); its one win, the cold first "
                   "step (1.44 ms against 5.0), comes from skipping IPOPT's cold start",
    "sqp-exact": "diagnostic only: the exact Hessian is strongly indefinite on the "
                 "manipulator and it did not converge",
}

#: How the core's cold calls (no multipliers: the first step, after a fallback) start:
#: ``"core"`` runs the core itself from the warm start for at most :data:`COLD_MAX_ITER`
#: full steps and hands over to IPOPT when that does not converge; ``"ipopt"`` goes to
#: IPOPT at once; None never does.
COLD_START = "ipopt"
#: Full Gauss–Newton steps a ``cold_start="core"`` call takes before IPOPT.
COLD_MAX_ITER = 20

#: ``solver="auto"`` takes the symbolically condensed SQP (``"sqp"``: one SX function for
#: the QP data, the least overhead per iteration) while ``nx · N · nu`` is at most this
#: and ``N³ · nu² · nx`` at most :data:`AUTO_GRAM_MAX`, else the numerically condensed
#: one (``"sqp-condensed"``: tens of small numpy calls per iteration, but its cost grows
#: like the dense QP, not like the symbolic expression). Measured by
#: ``benchmarks/bench_scale.py`` (whole controller step, chain plant, both in the same
#: run): ``"sqp"`` faster at 2·50·1 = 100 (0.51 vs 0.59 ms), 4·20·2 = 160 (0.37 vs 0.43)
#: and 6·10·3 = 180 (0.30 vs 0.39), even at 8·10·4 = 320 (0.42 vs 0.43);
#: ``"sqp-condensed"`` faster at 4·30·2 = 240 (0.54 vs 0.72), 8·20·4 = 640 (0.67 vs 1.18)
#: and at 2·100·1 = 200 (0.86 vs 1.78: the Gram, N³ nu² nx = 2e6); the manipulator is
#: 4·7·2 = 56.
AUTO_DENSE_MAX = 200
#: The second bound of ``solver="auto"``'s rule, on ``N³ · nu² · nx`` (the symbolic Gram's
#: size): 2.5e5 is the 2·50·1 chain, measured faster with ``"sqp"``; 2e6 (2·100·1) was not.
AUTO_GRAM_MAX = 250_000


@dataclass(frozen=True)
class SolverChoice:
    """A built solver and how to read its status.

    Attributes
    ----------
    name : str
        The back-end's name.
    function : object
        The built solver.
    ok_status : tuple of str
        The return statuses that count as solved.
    single_iteration : bool
        Real-time iteration: one QP per step, judged by our own residual check.
    """

    name: str
    function: Any
    ok_status: tuple[str, ...]
    #: Real-time iteration: one QP per step, judged by our own residual check.
    single_iteration: bool = False


def auto_solver(built: BuiltNLP) -> str:
    """The back-end ``solver="auto"`` picks for ``built``: ``"sqp"`` or ``"sqp-condensed"``.

    ``"sqp"`` (symbolically condensed) while ``nx · N · nu <= AUTO_DENSE_MAX`` and
    ``N³ · nu² · nx <= AUTO_GRAM_MAX``, where ``nx`` is the plant's state dimension (the
    stage-0 state), ``N`` the horizon and ``nu`` the plant's input count (inputs without
    slacks); ``"sqp-condensed"`` (numerically condensed) otherwise.

    Parameters
    ----------
    built : BuiltNLP
        The built problem.

    Returns
    -------
    str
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
    built : BuiltNLP
        The NLP (:func:`lbnmpc.mpc.builder.build_nlp`).
    name : str
        One of :data:`SOLVERS`; see the module docstring.
    options : dict, optional
        For ``"ipopt"``: CasADi nlpsol options merged over the defaults. For the core
        (``"sqp"``, ``"sqp-condensed"``, ``"rti"``): ``tol_pr``, ``tol_du``, ``max_iter``,
        ``working_set``, ``slack_reg``, ``adjoint_hessian`` (the numeric condensing's
        Hessian by the adjoint substitution, :mod:`~lbnmpc.mpc.solvers.adjoint_hessian`;
        None: by its rule), ``qp`` ("qpoases" or "qrqp"), ``cold_start``
        ("core", "ipopt" or None: :data:`COLD_START`), ``cold_max_iter``, and for
        ``"rti"`` ``rti_tol``, ``rti_max_iter``, ``rti_step_tol``.
    jit : bool
        Generate C code for the core's functions and compile it (needs a C compiler).

    Returns
    -------
    SolverChoice

    Raises
    ------
    ValueError
        An unknown or removed name (the message says why it was removed), or an option
        the back-end does not take.

    Examples
    --------
    >>> from lbnmpc.mpc.solvers import SOLVERS, REMOVED
    >>> SOLVERS
    ('auto', 'ipopt', 'sqp', 'sqp-condensed', 'rti')
    >>> "fatrop" in REMOVED
    True
    """
    if name in REMOVED:
        raise ValueError(f"solver {name!r} was removed (issue 28: {REMOVED[name]}); use one "
                         f"of {SOLVERS}")
    if name not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {name!r}")
    if not built.quadratic_cost:  # an extra stage cost ℓ: the cores' Hessian is constant
        if name not in ("auto", "ipopt"):
            raise ValueError(f"solver {name!r} assumes a quadratic cost (its Gauss–Newton "
                             f"Hessian is constant); the design has an extra stage cost: use "
                             f"solver='ipopt' (or 'auto', which picks it)")
        name = "ipopt"
    if name == "auto":
        name = auto_solver(built)
    options = dict(options or {})
    base: dict[str, Any] = {"print_time": False, "error_on_fail": False, "expand": True}
    if name == "ipopt":
        if jit:
            base.update({"jit": True, "compiler": "shell",
                         "jit_options": {"flags": ["-O2"], "verbose": False}})
        return SolverChoice(name, ipopt_solver(built, base, options), IPOPT_OK)
    cold_start = options.pop("cold_start", COLD_START)
    if cold_start not in ("core", "ipopt", None):
        raise ValueError(f"cold_start must be 'core', 'ipopt' or None, got {cold_start!r}")
    cold_max_iter = int(options.pop("cold_max_iter", COLD_MAX_ITER))
    qp = options.pop("qp", "qpoases")
    if qp not in ("qpoases", "qrqp"):
        raise ValueError(f"qp must be 'qpoases' or 'qrqp' (the core's QPs are dense), got "
                         f"{qp!r}")
    known = ["tol_pr", "tol_du", "max_iter", "working_set", "slack_reg", "adjoint_hessian"]
    if name == "rti":
        known += ["rti_tol", "rti_max_iter", "rti_step_tol"]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"solver {name!r} takes the options {known} (and qp, cold_start, "
                         f"cold_max_iter); "
                         f"got {unknown}")
    kw: dict[str, Any] = {"tol_pr": 1e-8, "tol_du": 1e-6, "max_iter": 50, **options}
    if name == "rti":
        kw["rti"] = True
        condensing = "symbolic" if auto_solver(built) == "sqp" else "numeric"
    else:
        condensing = "symbolic" if name == "sqp" else "numeric"
    sqp = GaussNewtonSQP(built, qp, jit_options(jit), condensing=condensing,
                         cold_max_iter=cold_max_iter if cold_start == "core" else 0, **kw)
    if cold_start in ("core", "ipopt"):
        sqp.cold = make_solver(built, "ipopt").function
    # A step below min_step_size at a point that passes the controller's own residual
    # check is converged in practice.
    ok = ("Solve_Succeeded", "Search_Direction_Becomes_Too_Small")
    if name == "rti":
        return SolverChoice(name, sqp, ok + (RTI_STATUS,), single_iteration=True)
    return SolverChoice(name, sqp, ok)
