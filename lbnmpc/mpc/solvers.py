"""Solver back-ends selectable by name, each built once from a :class:`BuiltNLP`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca

from .builder import BuiltNLP

#: Solver names accepted by :class:`~lbnmpc.mpc.LBNMPC`.
SOLVERS: tuple[str, ...] = ("ipopt", "sqp", "rti", "sqp-exact")


@dataclass(frozen=True)
class SolverChoice:
    """A built solver and how to read its status."""

    name: str
    function: ca.Function
    ok_status: tuple[str, ...]
    #: Real-time iteration: one QP per step, judged by our own residual check.
    single_iteration: bool = False


def _quiet_qp() -> dict[str, Any]:
    return {"print_iter": False, "print_header": False, "print_info": False,
            "error_on_fail": False}


def make_solver(built: BuiltNLP, name: str = "ipopt", options: dict[str, Any] | None = None,
                jit: bool = False) -> SolverChoice:
    """Build the named solver for ``built``.

    Parameters
    ----------
    name : {"ipopt", "sqp", "rti", "sqp-exact"}
        ``"ipopt"``: interior point, exact Hessian (robust default).
        ``"sqp"``: CasADi ``sqpmethod`` + ``qrqp`` active-set QPs with the Gauss–Newton
        Hessian of :func:`~lbnmpc.mpc.builder._gauss_newton_hessian`, iterated to
        convergence. ``"rti"``: the same, one QP per sample (real-time iteration).
        ``"sqp-exact"``: sqpmethod with the exact Hessian.
    options : dict, optional
        Extra CasADi options merged over the defaults.
    jit : bool
        Generate C code for the NLP functions and compile it (needs a C compiler).
    """
    if name not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {name!r}")
    base: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if jit:
        base.update({"jit": True, "compiler": "shell",
                     "jit_options": {"flags": ["-O2"], "verbose": False}})
    if name == "ipopt":
        opts = dict(base, ipopt={"print_level": 0, "sb": "yes", "tol": 1e-8,
                                 "acceptable_tol": 1e-6, "max_iter": 200,
                                 "warm_start_init_point": "yes",
                                 "mu_init": 1e-3})
        ok = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    else:
        opts = dict(base, qpsol="qrqp", qpsol_options=_quiet_qp(), print_header=False,
                    print_iteration=False, print_status=False, tol_pr=1e-8, tol_du=1e-6,
                    max_iter=1 if name == "rti" else 50, min_step_size=1e-12)
        if name in ("sqp", "rti"):
            opts["hess_lag"] = built.hess_gn
        # A step below min_step_size at a point that passes the controller's own
        # residual check is converged in practice (objective scales reach 1e8 when the
        # soft terminal slack is large).
        ok = ("Solve_Succeeded", "Search_Direction_Becomes_Too_Small")
        if name == "rti":
            ok = ok + ("Maximum_Iterations_Exceeded",)
    plugin = "ipopt" if name == "ipopt" else "sqpmethod"
    if options:
        for key, val in options.items():
            # Plugin option dicts merge; a replaced QP solver takes its own options whole.
            if key == "ipopt" and isinstance(val, dict):
                opts[key] = dict(opts[key], **val)
            else:
                opts[key] = val
    fn = ca.nlpsol(f"lbnmpc_{name.replace('-', '_')}", plugin, built.nlp, opts)
    return SolverChoice(name=name, function=fn, ok_status=ok, single_iteration=name == "rti")
