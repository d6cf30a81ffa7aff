"""The recovery problem: what the controller solves when neither the main problem nor
Lemma 1's candidate gives a feasible plan.

The main OCP with ``soft="all"`` (state rows and terminal constraint softened by the same
L1 penalty, the terminal one weighted :data:`RECOVERY_TERMINAL_WEIGHT` lower) and the
inputs bounded by the plant's U instead of the tightened ``U ⊖ K C_k`` (the actuator's
limit, the most authority there is to get back). Always feasible when U is non-empty;
built on first need, solved by IPOPT.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .builder import BuiltNLP, ProblemData, build_nlp
from .problem import OCPSpec
from .solvers import Buffered, SolverChoice, make_solver, quiet_c_stdout
from .warmstart import fill_function, fill_guess, violation

#: Weight of the recovery problem's terminal slack relative to its state slacks: the
#: state constraints get priority over reaching Ω. With equal weights the solver trades
#: violations of X for progress towards Ω: from the paper's x0 with the hard terminal set
#: its plans used state slack 0.77 at once and q̇2 reached −1.40; with 1e-1 … 1e-5 the
#: state slack stayed 0 and q̇2 ≥ −0.43.
RECOVERY_TERMINAL_WEIGHT = 1e-3


class Recovery:
    """The recovery NLP of a controller's problem (module docstring), built on first need.

    Parameters
    ----------
    data : ProblemData
    spec : OCPSpec
        The main problem's (its penalty is kept).
    check_tol : float
        The residual a solution may have to be accepted.
    """

    def __init__(self, data: ProblemData, spec: OCPSpec, check_tol: float) -> None:
        self.data, self.spec, self.check_tol = data, spec, float(check_tol)
        self._parts: tuple[BuiltNLP, SolverChoice, Buffered] | None = None
        self._solved_once = False

    @property
    def solver(self) -> SolverChoice | None:
        """The IPOPT solver (None until first needed)."""
        return None if self._parts is None else self._parts[1]

    def parts(self) -> tuple[BuiltNLP, SolverChoice, Buffered]:
        """The NLP, its IPOPT solver and its start function, built once."""
        if self._parts is None:
            spec = dataclasses.replace(
                self.spec, soft="all",
                terminal_penalty=self.spec.penalty * RECOVERY_TERMINAL_WEIGHT)
            d = self.data
            built = build_nlp(dataclasses.replace(d, U_stages=(d.U,) * d.N), spec)
            assert built.need_fn is not None  # soft="all" has a slack at every stage
            with quiet_c_stdout():
                solver = make_solver(built, "ipopt", {"ipopt": {"max_iter": 500}})
            self._parts = (built, solver,
                           fill_function(built, d.plant.nx, d.plant.nu, d.N))
        return self._parts

    def solve(self, x: NDArray, U0: NDArray, Xn0: NDArray, Xl0: NDArray, par: NDArray
              ) -> tuple[bool, str, NDArray, Any, float]:
        """Solve from the candidate ``U0`` and its rollouts.

        Returns ``(accepted, status, w, solution, wall time)``; ``accepted`` means IPOPT
        converged and the point passes the residual check.
        """
        rb, rs, rfill = self.parts()
        w0 = fill_guess(rfill, x, U0, Xn0, Xl0, par)
        t0 = time.perf_counter()
        quiet = quiet_c_stdout() if not self._solved_once else contextlib.nullcontext()
        try:
            with quiet:
                sol = rs.function(x0=w0, p=par, lbx=rb.lbx, ubx=rb.ubx, lbg=rb.lbg,
                                  ubg=rb.ubg)
            self._solved_once = True
            status = str(rs.function.stats().get("return_status", "unknown"))
            w = np.asarray(sol["x"]).ravel()
            g = np.asarray(sol["g"]).ravel()
        except RuntimeError as exc:
            status, w, g, sol = f"exception: {exc}", w0 * np.nan, rb.lbg * np.nan, None
        elapsed = time.perf_counter() - t0
        ok = status in rs.ok_status and violation(w, g, rb) <= self.check_tol
        return ok, status, w, sol, elapsed
