"""The online LBNMPC controller (paper eqs. 10–15) and its NMPC / AMPC variants."""

from __future__ import annotations

import contextlib
import time
import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector
from ..design import Design
from ..reference import Reference, checked_reference
from .builder import BuiltNLP, build_nlp, nlp_parameters, problem_data
from .problem import VARIANTS, Estimator, GuaranteeLostWarning, OCPSpec, StepInfo
from .readout import Readout
from .recovery import RECOVERY_TERMINAL_WEIGHT as RECOVERY_TERMINAL_WEIGHT
from .recovery import Recovery
from .solvers import (
    Buffered,
    SingleThreadedBLAS,
    SolverChoice,
    make_solver,
    quiet_c_stdout,
    reset_solver,
)
from .solvers.compile import resolve_jit
from .target import LearnedTarget
from .warmstart import (
    Candidate,
    fill_function,
    fill_guess,
    tube_starts,
)

#: How many solves after a build or reset run with C stdout silenced (the cold start,
#: the first warm solve that creates the QP memories, one spare).
QUIET_SOLVES = 3


class LBNMPC:
    """Learning-based NMPC on a :class:`~lbnmpc.Design`, built once, re-solved warm.

    Parameters
    ----------
    design : Design
        The offline results (plant, Q, R, N, P, α, K_terminal, K_tube, tightened sets),
        from :func:`lbnmpc.design`, :meth:`lbnmpc.Design.load` or
        :meth:`lbnmpc.Design.without_tube`; anything else is refused with a TypeError
        (a missing ``K_tube`` would silently break Lemma 1's candidate).
    estimator : Estimator, optional
        Supplies θ̂: each :meth:`step` calls ``estimator.update(x, u_prev)``, then uses
        ``estimator.theta_hat``. Without one, θ̂ = θ0 ("LBNMPC without learning").
    variant : {"lbnmpc", "nmpc", "ampc"}
        See :class:`~lbnmpc.mpc.problem.OCPSpec`.
    solver : str
        One of :data:`lbnmpc.mpc.SOLVERS`: "auto" (default,
        :func:`~lbnmpc.mpc.solvers.auto_solver`), "ipopt", "sqp", "sqp-condensed", "rti".
    reference : Reference, optional
        ``x_r(k)``, ``u_r(k)``; defaults to the equilibrium.
    tightened : bool, optional
        Stage-wise tightened constraints; default True for "lbnmpc", False otherwise.
    soft : bool or {"terminal", "all"}
        Exact-penalty slacks on the terminal constraint only, or also on the state
        constraints (reported every step); see :class:`~lbnmpc.mpc.problem.OCPSpec`.
    penalty : float
        L1 penalty weight of the slacks.
    input_cost : {"deviation", "absolute"}
        ``||ũ − u_r||_R`` or the paper's ``||ũ||_R``.
    terminal : bool
        Impose the terminal constraint (15).
    learning : bool
        Pass θ̂ from the estimator; False freezes θ̂ = θ0 even with an estimator.
    solver_options : dict, optional
        Extra CasADi options.
    jit : bool, optional
        Compile the solver core's functions as generated C, cached on disk
        (:func:`~lbnmpc.mpc.solvers.cache_dir`). None (default): ``$LBNMPC_JIT`` if set,
        else whenever a C compiler is found (:func:`~lbnmpc.mpc.solvers.compile.resolve_jit`),
        except for a plant read from a file (:attr:`lbnmpc.Plant.from_data`); a failed
        build falls back with one :class:`~lbnmpc.mpc.solvers.compile.CompileFallbackWarning`.
        IPOPT is not compiled unless ``jit=True``.
    check_tol : float
        Largest constraint residual accepted in a returned solution; solutions beyond it
        are treated as failures whatever the solver says.
    constraint_backoff : float, optional
        How far the tightened state bounds of stages k >= 1 move inward, so an accepted
        residual cannot become a violation of X. Default ``check_tol`` (x100 for "rti").
    recovery : bool
        Solve the recovery problem (see Notes) when neither a solution nor Lemma 1's
        candidate is accepted; False applies the candidate clipped to U (as before).
    target : LearnedTarget, optional
        Offset-free learning (:class:`lbnmpc.mpc.LearnedTarget`): the set point's
        equilibrium recomputed on the learned model whenever θ̂ moves, used as the
        reference of the cost; the constraints stay on the nominal model. Excludes
        ``reference``.

    Notes
    -----
    Without an accepted solution a step applies Lemma 1's candidate (checked), else solves
    the *recovery* problem (every state row and Ω softened, IPOPT): :meth:`step`'s Notes.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design
    >>> from lbnmpc.design_options import VerifyOptions
    >>> from lbnmpc.plants import pendulum
    >>> d = design(pendulum(), np.eye(2), 0.1, 8, verification=VerifyOptions(verify=False))
    >>> ctrl = LBNMPC(d, solver="sqp", jit=False)
    >>> u = ctrl.step(np.array([0.2, 0.0]))
    >>> u.shape, ctrl.last.guaranteed, len(ctrl.history)
    ((1,), True, 1)
    >>> ctrl.reset(); len(ctrl.history)               # a new run: plan and history forgotten
    0
    """

    def __init__(self, design: Design, estimator: Estimator | None = None,
                 variant: str = "lbnmpc", solver: str = "auto", *,
                 reference: Reference | None = None, tightened: bool | None = None,
                 soft: bool | str = False, penalty: float = 1e3, input_cost: str = "deviation",
                 terminal: bool = True, learning: bool = True,
                 solver_options: dict[str, Any] | None = None, jit: bool | None = None,
                 check_tol: float = 1e-6, recovery: bool = True,
                 constraint_backoff: float | None = None, target: LearnedTarget | None = None
                 ) -> None:
        if not isinstance(design, Design):
            raise TypeError(
                f"LBNMPC needs a lbnmpc.Design, got {type(design).__module__}."
                f"{type(design).__qualname__}: make one with lbnmpc.design(plant, Q, R, N) "
                f"(or `lbnmpc design spec.toml` and lbnmpc.Design.load(path)); for a plain "
                f"NMPC without a tube, lbnmpc.Design.without_tube(plant, Q, R, N, P, "
                f"K_terminal)")
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        self.design = design
        # The accepted residual of a solution (check_tol, x100 for one-iteration solvers)
        # is taken off the tightened state bounds, so it cannot become a violation of X.
        single = "rti" in str(solver)
        self.backoff = (float(check_tol) * (100.0 if single else 1.0)
                        if constraint_backoff is None else float(constraint_backoff))
        if not (np.isfinite(self.backoff) and self.backoff >= 0):
            raise ValueError(f"constraint_backoff must be finite and >= 0, got "
                             f"{constraint_backoff!r}")
        self.data = problem_data(design, backoff=self.backoff if tightened is not False
                                 and variant == "lbnmpc" else 0.0)
        # X ∩ W region: where the tube's premise holds (stage 0 of the tightening).
        self._X0 = design.X_tight[0]
        if getattr(design, "initial_set", None) is not None and self._X0 is not None:
            # every T_k is E, stage 0 included: the premise is on X ∩ W region itself
            self._X0 = type(self._X0)(self._X0.H, self._X0.h
                                      + np.asarray(design.tightening.offsets_x[0], float))
        # the rows read on every step (the set's H/h may be computed properties)
        self._X0_H = np.asarray(self._X0.H, float) if self._X0 is not None else None
        self._X0_h = np.asarray(self._X0.h, float) if self._X0 is not None else None
        self._K_tube = np.asarray(design.K_tube, float)
        # The tube-MPC initial constraint (design(tube="rpi")): x − x̄(0) ∈ E.
        self._E = getattr(design, "initial_set", None)
        self._zero_in_E = (self._E is not None
                           and bool(self._E.contains(np.zeros(self._E.dim), tol=1e-12)))
        plant = self.data.plant
        if len(self.data.X_stages) < self.data.N + 1 or len(self.data.U_stages) < self.data.N:
            raise ValueError(
                f"design has {len(self.data.X_stages)} tightened state sets and "
                f"{len(self.data.U_stages)} input sets; N = {self.data.N} needs N + 1 and N")
        self.spec = OCPSpec(variant=variant,  # type: ignore[arg-type]
                            tightened=(variant == "lbnmpc") if tightened is None else tightened,
                            soft=soft, penalty=penalty,
                            input_cost=input_cost,  # type: ignore[arg-type]
                            terminal=terminal)
        if estimator is not None and not (hasattr(estimator, "update")
                                          and hasattr(estimator, "theta_hat")):
            raise TypeError("estimator must have update(x, u) and theta_hat (e.g. a "
                            "lbnmpc.estimator.ConcurrentLearningEstimator)")
        self.estimator = estimator
        self.learning = learning
        self.target = target
        if target is not None:
            if reference is not None:
                raise ValueError("give either reference= or target= (a LearnedTarget makes "
                                 "the reference), not both")
            reference = target.reference
        if reference is None:
            reference = Reference.constant(plant.x_e, plant.u_e)
        self.reference = checked_reference(reference, plant.nx, plant.nu)
        self.check_tol = float(check_tol)
        self.use_recovery = bool(recovery)
        self.built: BuiltNLP = build_nlp(self.data, self.spec)
        # A plant read from a file is compiled only when asked: data files are data.
        auto = resolve_jit(jit) and not (jit is None and design.plant.from_data)
        self._jit = auto if solver != "ipopt" else bool(jit)
        self._build_helpers()
        self._fill = fill_function(self.built, self.data.plant.nx, self.data.plant.nu,
                                   self.data.N)
        # Index maps read on every step, flattened once (fancy indexing with the 2-D
        # index arrays costs µs a call); the plant's box hull of U for the fallback clip.
        b = self.built
        self._iu = b.idx_u.ravel()
        self._u_shape = b.idx_u.shape
        Ub = self.data.plant.U
        self._u_lo = np.asarray(Ub.lb if hasattr(Ub, "lb") else -np.inf, float)
        self._u_hi = np.asarray(Ub.ub if hasattr(Ub, "ub") else np.inf, float)
        with quiet_c_stdout():  # qpOASES prints its licence banner from C++
            self.solver: SolverChoice = make_solver(self.built, solver, solver_options,
                                                    jit=self._jit)
        self.solver_name = solver
        self._fail_next = 0
        #: solves left with C stdout silenced: a back-end creates its QP memories (and
        #: qpOASES prints its banner) on its first warm call, after the cold start
        self._quiet_solves = QUIET_SOLVES
        # Built on first need: the NLP's constraint function (to check Lemma 1's
        # candidate) and the recovery problem with its solver.
        self._recovery = Recovery(self.data, self.spec, self.check_tol)
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the previous plan, multipliers and step history; reset the estimator.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc import LBNMPC, design
        >>> from lbnmpc.plants import pendulum
        >>> ctrl = LBNMPC(design(pendulum(), np.eye(2), 0.1, 5, verification=False), jit=False)
        >>> _ = ctrl.step(np.array([0.2, 0.0])); ctrl.reset(); ctrl.history, ctrl.last
        ([], None)
        """
        self._lam_g: NDArray[np.float64] | None = None
        self._lam_x: NDArray[np.float64] | None = None
        if getattr(self, "history", None):  # a solver that has solved: forget its state
            with quiet_c_stdout():  # a fresh qpOASES memory prints the banner again
                reset_solver(self.solver.function)
            self._quiet_solves = QUIET_SOLVES
        self._plan: NDArray[np.float64] | None = None
        self._xbar_plan: NDArray[np.float64] | None = None
        if self.estimator is not None and hasattr(self.estimator, "reset"):
            self.estimator.reset()
        if getattr(self, "target", None) is not None:
            self.target.reset()
            self.reference = self.target.reference
        self._u_prev: NDArray[np.float64] | None = None
        self._k = 0
        self._guarantee_warned = False
        self.history: list[StepInfo] = []

    def set_reference(self, reference: Reference) -> None:
        """Replace the reference (keeps the warm start).

        Parameters
        ----------
        reference : Reference
            Of the plant's dimensions.

        Raises
        ------
        TypeError, ValueError
            Not a :class:`~lbnmpc.Reference`, or of other dimensions.
        """
        self.reference = checked_reference(reference, self.data.plant.nx,
                                           self.data.plant.nu)

    def inject_failure(self, n: int = 1) -> None:
        """Treat the next ``n`` solves as failed (for testing the fallback path).

        Parameters
        ----------
        n : int
        """
        self._fail_next = int(n)

    @property
    def theta_hat(self) -> NDArray[np.float64]:
        """The θ̂ used in the learned model."""
        plant = self.data.plant
        if self.estimator is None or not self.learning:
            return plant.theta_nominal
        return np.asarray(self.estimator.theta_hat, float)

    @property
    def last(self) -> StepInfo | None:
        """Diagnostics of the latest step."""
        return self.history[-1] if self.history else None

    @property
    def recovery_solver(self) -> SolverChoice | None:
        """The IPOPT solver of the recovery problem (None until a step first needed it)."""
        return self._recovery.solver

    # ---------------------------------------------------------------- helpers
    def _build_helpers(self) -> None:
        """The rollouts and Lemma 1's candidate as CasADi functions, built once
        (:class:`~lbnmpc.mpc.warmstart.Candidate`)."""
        self._cand = Candidate(self.built, self.data.plant, self.data.N, self._K_tube,
                               self.data.K, jit=self._jit)
        self._readout = Readout(self.built, self.data.plant.nx, self._X0_H, self._X0_h,
                                jit=self._jit)

    def _center_window(self, k: int) -> tuple[NDArray, NDArray]:
        """The terminal set's centers and feedback inputs over the horizon: the
        reference's, or with a learned target and the terminal constraint the target's
        nominal-model center (:attr:`LearnedTarget.center`): the nominal plan settles at
        the nominal equilibrium of the target's input, not at the target itself."""
        if self.target is not None and self.spec.terminal:
            return self.target.center.window(k, self.data.N)
        return self.reference.window(k, self.data.N)

    parameters = staticmethod(nlp_parameters)

    def _initial_guess(self, x: NDArray, xr: NDArray, ur: NDArray, theta: NDArray,
                       par: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The solver's start and its pieces ``(w0, U, X̄, X̂)``.

        With a previous plan, ``U`` is Lemma 1's candidate clipped to the input bounds
        and doubles as the fallback plan; without one it is the feed-forward.
        """
        lo, hi = self._input_box()
        if self._plan is not None:
            U, Xn, Xl, w0 = self._guess(x, xr, ur, theta, par, lo, hi)
            return w0, U, Xn, Xl
        U = self._cand.feedback(x, xr, ur, lo, hi)
        Xn, Xl = self._cand.rollouts(x, U, theta)
        return fill_guess(self._fill, x, U, Xn, Xl, par), U, Xn, Xl

    def _guess(self, x: NDArray, xr: NDArray, ur: NDArray, theta: NDArray, par: NDArray,
               lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Lemma 1's candidate from the previous plan, clipped to ``[lo, hi]``
        (:meth:`Candidate.guess`)."""
        N = self.data.N
        return self._cand.guess(x, self._plan, self._xbar_plan, xr[N - 1], ur[N - 1], theta,
                                par, lo, hi)

    def _candidate_violation(self, w0: NDArray, par: NDArray) -> float:
        """How far Lemma 1's candidate (the warm start ``w0``) is from being feasible
        (:meth:`Candidate.violation`)."""
        return self._cand.violation(self.built, w0, par)

    def _recovery_parts(self) -> tuple[BuiltNLP, SolverChoice, Buffered]:
        """The recovery NLP, its IPOPT solver and its start function, built once
        (:class:`~lbnmpc.mpc.recovery.Recovery`)."""
        return self._recovery.parts()

    def _solve_recovery(self, x: NDArray, U0: NDArray, Xn0: NDArray, Xl0: NDArray,
                        par: NDArray) -> tuple[bool, str, NDArray, Any, float]:
        return self._recovery.solve(x, U0, Xn0, Xl0, par)

    # ---------------------------------------------------------------- the step
    def step(self, x: ArrayLike, k: int | None = None) -> NDArray[np.float64]:
        """Compute the input for the measured state ``x`` at time index ``k``.

        Parameters
        ----------
        x : array_like, shape (nx,)
            The measured state; it initializes both predicted trajectories (eq. 11).
        k : int, optional
            Time index into the reference (default: one past the previous call).

        Returns
        -------
        ndarray, shape (nu,)
            The input to apply, ``ũ*(0)``. Diagnostics are in :attr:`last`.

        Raises
        ------
        ValueError
            For a measurement of the wrong shape or with NaN/inf entries, or a negative
            ``k`` (the estimator and the warm start are left untouched).

        Warns
        -----
        GuaranteeLostWarning
            The first time after :meth:`reset` that a step has ``guaranteed=False``.

        Notes
        -----
        Never raises on a solver failure. It applies Lemma 1's candidate (the shifted plan
        with the tube-gain correction and a terminal-feedback tail) when the candidate
        satisfies the tightened constraints (``guaranteed`` stays True); otherwise the
        recovery problem's plan — the same OCP with every state row and Ω softened by the
        L1 exact penalty and the inputs in U, by IPOPT (``guaranteed=False``; the first
        such step after :meth:`reset` warns) — and if even that fails the candidate
        clipped to U (or, without a previous plan, the local feedback
        ``u_r + K (x − x_r)``). All of these record ``fallback=True`` in :attr:`last`.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc import LBNMPC, design
        >>> from lbnmpc.plants import pendulum
        >>> ctrl = LBNMPC(design(pendulum(), np.eye(2), 0.1, 5, verification=False), jit=False)
        >>> u = ctrl.step(np.array([0.2, 0.0]))
        >>> u.shape, ctrl.last.guaranteed, ctrl.last.k
        ((1,), True, 0)
        """
        plant = self.data.plant
        b = self.built
        N = self.data.N
        x = as_vector(x, "measured state x", plant.nx, finite=False)
        if not np.isfinite(x).all():
            raise ValueError(f"measured state x has non-finite entries {x}; a NaN "
                             f"measurement cannot be controlled on — filter or hold it")
        k = self._k if k is None else int(k)
        if k < 0:
            raise ValueError(f"time index k must be >= 0, got {k}")
        if self.estimator is not None and self.learning:
            # The estimator's convention: update(x(0)) first, then update(x(k), u(k-1)).
            if self._u_prev is None:
                self.estimator.update(x)
            else:
                self.estimator.update(x, self._u_prev)
        theta = self.theta_hat
        if self.target is not None:  # offset-free: the set point's learned equilibrium
            self.reference = self.target.update(theta)
        xr, ur = self.reference.window(k, N)
        xc, uc = (xr, ur) if self.target is None else self._center_window(k)
        x_meas = x
        reasons: list[str] = []
        # lazily: x − x̄*(1) ∈ E (an LP) is asked only when the start at x fails
        starts = self._start_iter(x_meas, reasons)
        solve_time = 0.0
        tol = self.check_tol * (100.0 if self.solver.single_iteration else 1.0)
        for x in starts:
            par = self.parameters(x, theta, xr, ur, xc[N])
            w0, U0, Xn0, Xl0 = self._initial_guess(x, xc, uc, theta, par)
            args: dict[str, Any] = {"x0": w0, "p": par, "lbx": b.lbx, "ubx": b.ubx,
                                    "lbg": b.lbg, "ubg": b.ubg}
            if self._lam_g is not None:
                args["lam_g0"] = self._lam_g
                args["lam_x0"] = self._lam_x
            t0 = time.perf_counter()
            quiet = quiet_c_stdout() if self._quiet_solves > 0 else contextlib.nullcontext()
            try:
                # one BLAS thread: the problems are small, and threads on busy cores cost ms
                with quiet, SingleThreadedBLAS():
                    sol = self.solver.function(**args)
                self._quiet_solves = max(self._quiet_solves - 1, 0)
                stats = self.solver.function.stats()
                status = str(stats.get("return_status", "unknown"))
                iters = int(stats.get("iter_count", -1))
                w = np.asarray(sol["x"]).ravel()
                g = np.asarray(sol["g"]).ravel()
            except RuntimeError as exc:  # CasADi raises on evaluation errors (NaN in model)
                status, iters, w, g, sol = (f"exception: {exc}", -1, w0 * np.nan,
                                            b.lbg * np.nan, None)
            solve_time += time.perf_counter() - t0
            # the residual check, the slacks and the plan, in one compiled call
            ro = self._readout(w, g, float(sol["f"]) if sol is not None else np.nan, x,
                               x_meas if self._E is not None else x)
            viol = ro["violation"]
            success = (status in self.solver.ok_status) and viol <= tol
            if self._fail_next > 0:
                self._fail_next -= 1
                success, status = False, f"injected failure ({status})"
            slack = ro["slack"] if success else 0.0
            s_state = ro["state_slack"] if success else 0.0
            if success and s_state <= tol:
                break
        if x is not x_meas:
            status = f"{status} (tube-MPC start: the previous plan's x̄(1))"
        recovery = False
        if self._X0 is not None and self.spec.variant == "lbnmpc" and self.spec.tightened:
            out = ro["X0_excess"]
            if out > 1e-9:
                # The premise of the tube: the true state starts in X ∩ (W's region).
                reasons.append(f"measured state outside X ∩ W region by {out:.3g} (the "
                               f"tube premise fails)")
        if success:
            # Interior-point solutions sit up to ~1e-8 outside their bounds; the actuator
            # gets the plan projected onto the (tightened) input bounds.
            U = ro["U"]
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            # The tracking cost (10): the solver's objective without the slack penalty,
            # unscaled.
            cost, xn, xl = ro["cost"], ro["x_nominal"], ro["x_learned"]
            fallback = False
            if s_state > tol:
                reasons.append(f"state slack {s_state:.3g} used (the tightened X is "
                               f"violated)")
        else:
            self._lam_g = self._lam_x = None
            cost = float("nan")
            fallback = True
            # The warm start already is Lemma 1's candidate; keep it only if it is
            # feasible (Lemma 1 assumes a feasible previous plan and W's premise).
            cand = np.inf if self._plan is None else self._candidate_violation(w0, par)
            if cand > tol and x is not x_meas:
                # no plan from the tube-MPC start either: recover from the measurement
                x = x_meas
                par = self.parameters(x, theta, xr, ur, xc[N])
                w0, U0, Xn0, Xl0 = self._initial_guess(x, xc, uc, theta, par)
                cand = self._candidate_violation(w0, par)
            if cand <= tol:
                U, xn, xl = U0, Xn0, Xl0
                status = f"fallback: shifted plan ({status})"
            else:
                why = ("no previous plan" if self._plan is None
                       else f"Lemma 1 candidate infeasible by {cand:.3g}")
                ok, r_status = False, "disabled"
                if self.use_recovery:
                    recovery = True
                    ok, r_status, wr, solr, r_time = self._solve_recovery(x, U0, Xn0, Xl0,
                                                                          par)
                    solve_time += r_time
                if ok:
                    rb = self._recovery_parts()[0]
                    U = np.clip(wr[rb.idx_u], rb.lbx[rb.idx_u], rb.ubx[rb.idx_u])
                    xn = np.vstack([x, wr[rb.idx_xn]]) if rb.idx_xn is not None else None
                    xl = np.vstack([x, wr[rb.idx_xl]]) if rb.idx_xl is not None else None
                    slack = float(np.max(wr[rb.idx_s], initial=0.0))
                    s_state = float(np.max(wr[rb.idx_s_state], initial=0.0))
                    cost = (float(solr["f"]) - float(rb.slack_weights @ wr[rb.idx_s])) / rb.scale
                    status = (f"recovery ({why}): exact-penalty problem {r_status}, state "
                              f"slack {s_state:.3g}, largest slack {slack:.3g} (main: {status})")
                    reasons.append(f"{why}; recovery problem used (state slack "
                                   f"{s_state:.3g})")
                else:
                    if self._plan is not None:
                        U, xn, xl = U0, Xn0, Xl0  # already clipped to U
                        what = "Lemma 1 candidate clipped to U"
                    else:
                        U = self._clip_to_U(np.tile(uc[0] + self.data.K @ (x - xc[0]),
                                                    (N, 1)))
                        xn, xl = self._cand.rollouts(x, U, theta)
                        what = "local feedback"
                    status = (f"fallback: {why}, no feasible plan, {what} (main: {status}; "
                              f"recovery: {r_status})")
                    reasons.append(f"{why}; no feasible plan (recovery problem: {r_status})")
        reason = "; ".join(reasons)
        # A variant that lacks one trajectory reports the other in its place.
        if not self.spec.uses_nominal:
            xn = xl
        if not self.spec.uses_learned:
            xl = xn
        self._plan = U
        self._xbar_plan = xl if self.spec.constrained_trajectory == "learned" else xn
        u = U[0].copy()
        if x is not x_meas:  # tube-MPC start: the ancillary feedback on x − x̄(0) ∈ E
            u = u + self._K_tube @ (x_meas - x)
        self._u_prev = u
        self._k = k + 1
        self.history.append(StepInfo(
            k=k, success=success, status=status, iterations=iters, solve_time=solve_time,
            cost=cost, u=u, u_plan=U.copy(), x_nominal=xn, x_learned=xl, fallback=fallback,
            slack=slack, constraint_violation=viol, guaranteed=not reason,
            guarantee_reason=reason, recovery=recovery))
        if reason and not self._guarantee_warned:
            self._guarantee_warned = True
            warnings.warn(f"LBNMPC: the tube guarantee does not hold at step k = {k}: "
                          f"{reason}. Later steps are not warned about again; see "
                          "StepInfo.guaranteed.", GuaranteeLostWarning, stacklevel=2)
        return u

    def _starts(self, x: NDArray, reasons: list[str]) -> list[NDArray]:
        """Where the nominal plan may start (:func:`~lbnmpc.mpc.warmstart.tube_starts`),
        all of them at once."""
        return list(self._start_iter(x, reasons))

    def _start_iter(self, x: NDArray, reasons: list[str]):
        on = self._E is not None and self.spec.variant == "lbnmpc" and self.spec.tightened
        prev = None if self._xbar_plan is None else self._xbar_plan[1]
        return tube_starts(x, self._E if on else None, self._zero_in_E, prev, reasons)

    def _input_box(self) -> tuple[NDArray, NDArray]:
        """The problem's input bounds intersected with the box hull of U, (N, nu) each.

        Box bounds only: for a polytopic U (no ``lb``/``ub``) the problem's bounds on the
        inputs. Read every call: bounds edited in place must reach the start and the
        fallback as they reach the solver.
        """
        b, iu = self.built, self._iu
        return (np.maximum(b.lbx[iu].reshape(self._u_shape), self._u_lo),
                np.minimum(b.ubx[iu].reshape(self._u_shape), self._u_hi))

    def _clip_to_U(self, U: NDArray) -> NDArray:
        """Clip a fallback plan into :meth:`_input_box` (not a projection onto a
        polytopic U)."""
        lo, hi = self._input_box()
        return np.minimum(np.maximum(U, lo), hi)
