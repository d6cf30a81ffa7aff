"""IPOPT on the full multiple-shooting NLP (the robust reference and the cold start)."""

from __future__ import annotations

from typing import Any

import casadi as ca

from ..builder import BuiltNLP
from .buffered import Buffered, vec
from .options import merge_options

#: Statuses of a usable IPOPT solution.
IPOPT_OK: tuple[str, ...] = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


class FullNLP:
    """A buffered ``nlpsol`` on the full (multiple-shooting) NLP."""

    def __init__(self, fn: ca.Function, built: BuiltNLP) -> None:
        self.b = Buffered(fn)
        self.n_w, self.n_p, self.n_g = built.n_w, built.n_p, int(built.lbg.size)

    def __call__(self, **args: Any) -> dict[str, Any]:
        b = self.b
        a = b.arg
        a[0][:] = vec(args["x0"], self.n_w)
        a[1][:] = vec(args["p"], self.n_p)
        a[2][:], a[3][:] = vec(args["lbx"], self.n_w), vec(args["ubx"], self.n_w)
        a[4][:], a[5][:] = vec(args["lbg"], self.n_g), vec(args["ubg"], self.n_g)
        lx, lg = args.get("lam_x0"), args.get("lam_g0")
        a[6][:] = 0.0 if lx is None else vec(lx, self.n_w)
        a[7][:] = 0.0 if lg is None else vec(lg, self.n_g)
        b()
        r = b.res
        return {"x": r[0].copy(), "f": float(r[1][0]), "g": r[2].copy(),
                "lam_x": r[3].copy(), "lam_g": r[4].copy()}

    def stats(self) -> dict[str, Any]:
        """IPOPT's statistics of the last call."""
        return self.b.stats()


def ipopt_solver(built: BuiltNLP, base: dict[str, Any], options: dict[str, Any]) -> FullNLP:
    """The buffered IPOPT of ``built`` (``base``: the function options, ``options``: the
    user's, merged over the defaults)."""
    # bound_relax_factor 0: IPOPT relaxes every bound by 1e-8 relative by default, which
    # for a heat input of 2e4 W (or a temperature bound of 360 K) is more than the
    # absolute residual the controller accepts (check_tol): its solutions at an active
    # bound were refused.
    opts = dict(base, ipopt={"print_level": 0, "sb": "yes", "tol": 1e-8,
                             "acceptable_tol": 1e-6, "max_iter": 200,
                             "warm_start_init_point": "yes", "mu_init": 1e-3,
                             "bound_relax_factor": 0.0})
    fn = ca.nlpsol("lbnmpc_ipopt", "ipopt", built.nlp, merge_options(opts, options))
    return FullNLP(fn, built)
