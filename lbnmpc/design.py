"""The offline stage end to end; its frozen, serializable result :class:`Design` lives in
:mod:`lbnmpc.design_record` (importable from here).

``design(plant, Q, R, N)`` runs, in order:

1. the Jacobian linearization at ``(x_e, u_e)`` (eq. 7);
2. the tube (ancillary) gain ``K_tube`` — by default a gentle LQR, separate from the
   terminal gain ``K_terminal``, because ``U ⊖ K_tube C_k`` shrinks in proportion to
   ``|K_tube|`` (both gains in the sign convention ``u = u_e + K (x − x_e)``, see
   :mod:`lbnmpc.terminal`);
3. the model-error bound ``W ⊇ z(x,u)(θ − θ0) ⊕ D`` over the region the loop visits;
4. the bound ``remainder`` of the linearization remainder of the error dynamics (a fixed point, see
   :mod:`lbnmpc.tubes.remainder`) and the sound tube ``T_{k+1} = T_k ⊕ E_k`` with the
   gaps ``E_0 = W``, ``E_{j+1} = A_K E_j ⊕ remainder``, ``A_K = A + B K_tube`` (exact zonotopes;
   with the remainder off it is the paper's ``C_k = ⊕_{j<k} A_K^j W``);
5. the tightened sets ``X ⊖ T_k`` and ``U ⊖ K_tube T_k`` (exact, eq. 14);
6. the terminal ingredients ``K_terminal``, ``P`` (eq. 8) and ``α`` (eq. 9) inside the
   stage-N tightened sets ``X ⊖ C_N``, ``U ⊖ K_tube C_N``;
7. verification, every check labelled ``exact``, ``certified`` or ``sampled (n points)``:
   invariance of Ω under κ_f, W and ``W ⊕ remainder`` against fresh samples, the robust terminal
   conditions Lemma 1 needs (:mod:`lbnmpc.terminal.robust`).

The file format (``.lbn``, :mod:`lbnmpc.design_file`) is gzip-compressed JSON that is
data only: floats in Python's shortest round-trip repr, the plant's functions as
expression graphs, so ``load(save(d))`` reproduces every number bit for bit and loading
never runs code from the file; ``Design.load(..., check=True)`` (the default) recomputes
every derived quantity (:mod:`lbnmpc.integrity`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._validate import as_weight
from .checks import labelled_check as _check
from .design_file import (
    MAX_HORIZON,
)

# Re-exported: their home was this module before lbnmpc.design_file.
from .design_file import READABLE_VERSIONS as READABLE_VERSIONS
from .design_file import DesignFileError as DesignFileError
from .design_options import TerminalOptions, TubeOptions, VerifyOptions, WOptions
from .design_options import resolve as resolve_options
from .design_path import path_checks, tighten_path, with_terminal_rows
from .design_record import Design
from .feasibility import feasibility_report
from .plant import Plant
from .sets import (
    Box,
    HPolytope,
    as_set,
    intersect_box,
)
from .terminal import (
    constraint_level,
    linearize,
)
from .terminal.level import check_decrease
from .terminal.options import default_tau
from .terminal.stage_cost import as_stage_cost, check_decrease_with_cost

# Re-exported: their home was this module before lbnmpc.terminal_choice.
from .terminal_choice import AUTO_POLYTOPE_MAX_NX as AUTO_POLYTOPE_MAX_NX
from .terminal_choice import TERMINAL_SETS as TERMINAL_SETS
from .terminal_choice import choose_terminal
from .tube_choice import TubeResult, choose_tube, contraction_checks, tube_entry
from .tube_rpi import rpi_tube_result, shrunk_box
from .tubes import (
    bound_disturbance,
    sample_error_dynamics,
    sample_remainder,
)
from .tubes.ldi import LDI_MAX_NX


def design(plant: Plant, Q: ArrayLike, R: ArrayLike, N: int, *,
           W: Box | WOptions | None = None, tube: str | TubeOptions = "auto",
           terminal: TerminalOptions | None = None,
           verification: VerifyOptions | bool | None = None, seed: int = 0,
           spec: dict[str, Any] | None = None, progress: bool = False,
           stage_cost: Any = None, **legacy: Any) -> Design:
    """Run the whole offline stage and return a :class:`Design`.

    Parameters
    ----------
    plant : Plant
        Needs ``X``, ``U`` and ``theta_box`` (or an explicit ``W``).
    Q, R : array_like
        Stage weights (scalars and vectors become diagonals).
    N : int
        Horizon, ``1 <= N <= MAX_HORIZON`` (1000); a bool is refused.
    W : Box or WOptions, optional
        The model-error bound: given (a Box), or how to find it
        (:class:`~lbnmpc.design_options.WOptions`: region, margin, method, samples, the
        discretization error). Default ``WOptions()``.
    tube : {"auto", "remainder", "contraction"} or TubeOptions
        The tube and its settings (:class:`~lbnmpc.design_options.TubeOptions`: kind,
        gain, weights, the remainder bound's and the contraction metric's options); a
        string is the kind. Default ``"auto"``.
    terminal : TerminalOptions, optional
        The terminal ingredients (:class:`~lbnmpc.design_options.TerminalOptions`:
        method, τ, the level search, the robust α, the set's shape).
    verification : bool or VerifyOptions, optional
        The design-time checks (:class:`~lbnmpc.design_options.VerifyOptions`: on/off,
        samples, certificates); a bool switches them.
    seed : int
        Seed of every random step (reproducible designs).
    spec : dict, optional
        The user's settings, stored verbatim in the design.
    progress : bool
        Print one line per stage with its time.
    stage_cost : callable or casadi.Function, optional
        An extra stage cost ``ℓ(x, u)`` (CasADi expressions, ≥ 0, zero at the
        equilibrium) the controller adds to the quadratic one. Safety does not depend on
        the cost; condition (ii) with the whole cost is checked on Ω (sampled, check
        ``terminal_decrease_stage_cost``), and the controller solves with IPOPT
        (:mod:`lbnmpc.terminal.stage_cost`).
    **legacy
        The flat keywords of earlier releases (``W_margin=``, ``tube_gain=``,
        ``verify_samples=``, …; :data:`lbnmpc.design_options.LEGACY` maps each to its
        field): still accepted for one release, with a ``DeprecationWarning``.

    Returns
    -------
    Design
        Frozen; every check labelled in ``diagnostics["checks"]`` (exact, certified or
        sampled), :meth:`Design.summary` for a reader, :meth:`Design.save` for a file.

    Raises
    ------
    ValueError
        A bad argument (the message names it and what is allowed).
    lbnmpc.tubes.RemainderDivergenceError
        The remainder tube's fixed point diverges at every gain tried (the message names
        the knobs: W's region, the tube gain, N, Ts).
    lbnmpc.tubes.EmptyTighteningError
        A tightened set is empty at some stage (the message names the stage, the bound
        and how much is missing).
    lbnmpc.tubes.contraction.ContractionInfeasibleError
        ``tube="contraction"`` without a metric over the region (the knobs: the region,
        ρ, the uncertain directions).

    Notes
    -----
    The knobs in detail, by field of the option objects:

    TerminalOptions.tau (was ``tau=``)
        τ of eq. (8), > 0. Default :func:`~lbnmpc.terminal.default_tau` ``(Q)`` =
        ``0.01 λ_min(Q)`` (or 1e-6 for a singular Q), as in every terminal function: the
        decrease condition (ii) needs the slack τ|x|² to dominate the cubic remainder of
        the dynamics, so a τ near 0 (the paper's) shrinks α by orders of magnitude on the
        manipulator, where with the default the input constraint binds instead.
    TubeOptions.kind (``tube="..."`` is short for it)
        The tube (:mod:`lbnmpc.tube_choice`). ``"rpi"``: the tube-MPC initial constraint
        (:mod:`lbnmpc.tube_rpi`): the nominal plan starts anywhere with ``x − x̄(0) ∈ E``,
        E robust invariant, every stage tightened by E, Lemma 1's terminal step from the
        nominal invariance of Ω. ``"remainder"``: the linear error dynamics
        ``A + B K_tube`` with a certified or optimized bound of the linearization
        remainder (a fixed point; it diverges where the Jacobian varies much).
        ``"contraction"``: an incremental Lyapunov function ``|x − z|_{P_δ}`` contracting
        by ρ for every Jacobian of the certified hull over the region (LMIs at the
        hull's vertices, or the S-procedure over its interval box when they are too
        many; cvxpy + Clarabel); ``K_tube = K_δ`` from the LMIs, ``tube_gain`` and the
        tube weights unused. ``"auto"`` (default): both (the contraction tube's vertex
        LMIs up to 256 vertices, the S-procedure up to size 40), the one leaving more of
        the binding bound's room at stage N kept; ``diagnostics["tube"]`` says what was
        tried and why. With ``Q_tube``, ``R_tube`` or a ``tube_gain`` other than "lqr"
        given, "auto" is the remainder tube (they are its settings).
    TubeOptions.contraction (was ``contraction_options=``)
        Passed to :func:`~lbnmpc.tubes.contraction_tube` (``rho_grid``); ``form``
        (``"auto"``, ``"vertices"``, ``"interval"``) and the size limits
        ``max_vertices`` (of the Jacobian hull), ``max_cost`` (vertices × (2 nx)³, the
        vertex LMIs' size) and ``max_size`` (``2 nx + m``, the S-procedure LMI's);
        defaults 1024, 200 000 and 80, "auto" 64, 50 000 and 40. ``terminal_radius``
        in [0, 1] places the contraction terminal set's radius between the smallest
        robust one (0: the most room for a reference to move, see
        :meth:`Design.tracking_check`) and the largest (1, default).
    TubeOptions.gain (was ``tube_gain=``)
        ``K_tube`` of the remainder tube: "lqr" = dlqr with ``Q_tube``, ``R_tube``;
        "terminal" = the terminal gain (the paper's single K); "zero" = open-loop tube
        (valid only for a Schur-stable A); or a matrix.
    TubeOptions.Q_tube, TubeOptions.R_tube (were ``Q_tube=``, ``R_tube=``)
        Weights of the "lqr" tube gain. Default (both omitted): unit-free, from the
        constraint sets (:func:`lbnmpc.scaling.default_tube_weights`): Bryson's rule
        ``Q_B = diag(1/ρ_x²)``, ``R_B = diag(1/ρ_u²)`` with ``ρ`` the room between
        ``x_e``/``u_e`` and the nearer bound of X/U (W's region), and ``R_tube = r R_B``
        with r on a log grid balancing the state and the input tightening (the largest
        share of room any row loses to the linear tube at stage N, minimized; reported
        in ``diagnostics["tube_weights"]``). Only one given: the other is Bryson's.
        (Before: ``I`` and ``10 I``, unit-dependent; on the manipulator the new default
        gives α = 226.8 instead of 150.3, and the row that loses most room to the stage-N
        tube (q2_dot) loses 35 % instead of 57 %.)
    WOptions.bound (``W=Box`` is short for it)
        Use this model-error bound instead of computing it.
    WOptions.region_x, WOptions.region_u (were ``W_region_x=``, ``W_region_u=``)
        The region W is bounded over (default ``plant.X``, ``plant.U``). This is the main
        knob: the model error grows with the velocities the loop visits. The region is
        intersected with X (U) before tightening, so the controller keeps the true state
        inside the region where W is valid.
    WOptions.margin, WOptions.method, WOptions.samples (were ``W_margin=`` …)
        Passed to :func:`~lbnmpc.tubes.bound_disturbance`.
    TubeOptions.remainder (was ``remainder=``)
        Bound the linearization remainder of the error dynamics and build the sound
        tube (default). False gives the paper's ``⊕ A_K^j W``, sound only for a model
        linear in ``(x, u)``: for comparison and tests, not for a nonlinear plant.
    TubeOptions.remainder_method (was ``remainder_method=``)
        How the remainder is bounded; default "interval" (certified) when
        ``W_method="interval"``, else "optimize". ``W_margin`` is its safety margin too.
    TubeOptions.remainder_options (was ``remainder_options=``)
        Passed to :func:`~lbnmpc.tubes.error_tube` (rtol, max_iter, n_samples, ...).
    TerminalOptions.method (was ``terminal_method=``)
        LQR + Lyapunov (the paper) or the LMI design of K and P.
    TerminalOptions.level_options (was ``level_options=``)
        Passed to :func:`~lbnmpc.terminal.terminal_level` (samples, starts, ...).
    TerminalOptions.robust_alpha (was ``robust_alpha=``)
        When the robust terminal conditions of Lemma 1
        (:func:`~lbnmpc.terminal.robust_terminal`) fail only because (ii) is unknown on
        the level ``(sqrt α + ε)²``, shrink α to ``(sqrt α − ε)²`` if that makes them
        hold (reported in the ``robust_terminal`` check). They are always checked and
        reported.
    TerminalOptions.set (was ``terminal_set=``)
        The terminal constraint. ``"ellipsoid"``: the paper's ``Ω = {V_f <= α}``, its
        robust terminal step checked by the contraction bound. ``"polytope"``: the
        maximal robust positively invariant polytope of Lemma 1's terminal step
        (:func:`~lbnmpc.terminal.robust_terminal_polytope`: certified by construction,
        the decrease (ii) sampled on it), the ellipsoid kept when no such polytope
        exists. ``"auto"`` (default): the ellipsoid when its robust terminal check
        holds, else the polytope when one exists (tried up to nx = 8,
        ``AUTO_POLYTOPE_MAX_NX``); the ``robust_terminal`` check says which set was
        chosen and why.
    TerminalOptions.polytope_seconds
        Time budget of that polytope's search (5 s).
    VerifyOptions.verify (was ``verify=``)
        Run the invariance check and the W validation and store them.
    VerifyOptions.samples (was ``verify_samples=``)
        Samples for the sampled checks.
    VerifyOptions.certify (was ``certify=``)
        Also certify the decrease condition (ii) on Ω (and on the robust level β) by
        branch and bound on interval arithmetic (:func:`~lbnmpc.terminal.certify_decrease`).
    WOptions.discretization (was ``discretization=``)
        Also cover the error of the model's discretization against this integration of
        the continuous dynamics (``simulate``'s ``integrator``): it is bounded over the W
        region (:func:`lbnmpc.tubes.bound_discretization`, sampled/optimized,
        ``W_margin`` on top) and added to the plant's D, so W covers it. The design's
        plant carries the enlarged D. Default: the model is the plant (the paper's
        setting).
    WOptions.discretization_options (was ``discretization_options=``)
        Passed to :func:`~lbnmpc.tubes.bound_discretization` (substeps,
        n_samples, n_starts).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.design_options import VerifyOptions
    >>> d = design(pendulum(), np.eye(2), 0.1, 10, verification=VerifyOptions(verify=False))
    >>> d.N, d.diagnostics["tube"]["kind"] in ("remainder", "contraction")
    (10, True)
    >>> bool(d.X_tight[-1].contains(d.plant.x_e))    # room left at stage N
    True
    """
    from ._version import __version__

    opts = resolve_options(W, tube, terminal, verification, legacy)
    wo, to, te, vo = opts.W, opts.tube, opts.terminal, opts.verification
    W, W_region_x, W_region_u = wo.bound, wo.region_x, wo.region_u
    W_margin, W_method, W_samples = wo.margin, wo.method, wo.samples
    discretization, discretization_options = wo.discretization, wo.discretization_options
    tube, tube_gain, Q_tube, R_tube = to.kind, to.gain, to.Q_tube, to.R_tube
    remainder, remainder_method = to.remainder, to.remainder_method
    remainder_options, contraction_options = to.remainder_options, to.contraction
    terminal_method, tau, level_options = te.method, te.tau, te.level_options
    robust_alpha, terminal_set, polytope_seconds = te.robust_alpha, te.set, te.polytope_seconds
    verify, verify_samples, certify = vo.verify, vo.samples, vo.certify

    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be a lbnmpc.Plant, got {type(plant).__name__}")
    if isinstance(N, bool) or not isinstance(N, int | np.integer):
        raise ValueError(f"N must be an integer (the horizon; a bool is not one), got {N!r}")
    if not 1 <= N <= MAX_HORIZON:
        raise ValueError(f"N must be between 1 and {MAX_HORIZON} (the horizon; the tube and "
                         f"the NLP grow with it), got {N}")
    if plant.X is None or plant.U is None:
        raise ValueError("the plant needs state and input sets X and U for a design; build "
                         "it with X=..., U=...")
    nx, nu = plant.nx, plant.nu
    # tube, tube_gain, terminal_set: validated once, by the option objects
    Qm = as_weight(Q, "Q", nx, definite=False)
    Rm = as_weight(R, "R", nu, definite=True)
    if tau is None:
        tau = default_tau(Qm)
    times: dict[str, float] = {}
    t_all = time.perf_counter()

    def stage(name: str, t0: float) -> None:
        times[name] = time.perf_counter() - t0
        if progress:
            print(f"[design] {name:<22s} {times[name]:7.3f} s", flush=True)

    A, B = linearize(plant)
    t0 = time.perf_counter()
    w_diag: dict[str, Any] = {}
    if W is None:
        if plant.theta_box is None and plant.ntheta:
            raise ValueError("the plant has no theta_box: give one (where the true θ may lie) "
                             "or pass W explicitly")
        if discretization is not None:
            plant, w_diag["discretization"] = _with_discretization(
                plant, discretization, W_region_x, W_region_u, W_margin, seed,
                discretization_options)
        # bound_disturbance normalizes the regions (pairs, polytopes' interval hulls).
        # The parallelotope along the error's principal axes serves the contraction tube
        # where its difference-inclusion sets are computed (small nx): correlated error
        # components (the CSTR's both come from the one rate constant) make it far
        # smaller than the box in the directions the tube grows in.
        wb = bound_disturbance(plant, X=W_region_x, U=W_region_u, margin=W_margin,
                               method=W_method, n_samples=W_samples, seed=seed,
                               zonotope=tube in ("auto", "contraction")
                               and nx <= LDI_MAX_NX)
        Wset, W_poly = wb.W, wb.W_zonotope
        w_diag = {**w_diag, "method": wb.method, "margin": wb.margin,
                  "certified": bool(wb.certified),
                  "raw_lb": wb.raw_bound.lb, "raw_ub": wb.raw_bound.ub,
                  "sampled_max": wb.sampled_max, "n_samples": wb.n_samples,
                  "n_starts": wb.n_starts, "region_x": wb.X, "region_u": wb.U}
    else:
        if not isinstance(W, Box):
            raise TypeError("W must be a Box")
        if discretization is not None:
            raise ValueError("discretization= adds its bound to a computed W; with W given "
                             "explicitly, add lbnmpc.tubes.bound_discretization(...)"
                             ".D to it yourself")
        Wset, wb, W_poly = W, None, None
        w_diag = {"method": "given"}
        # A given W still holds only where its author bounded it: the region, if named,
        # joins the constraints as for a computed W.
        if W_region_x is not None or W_region_u is not None:
            w_diag["region_x"] = _hull(as_set(plant.X if W_region_x is None
                                              else W_region_x, "W_region_x", nx))
            w_diag["region_u"] = _hull(as_set(plant.U if W_region_u is None
                                              else W_region_u, "W_region_u", nu))
    stage("disturbance bound W", t0)
    # W holds only on the region it was bounded over; making that region part of the
    # constraints lets the tube keep the true state there, so the guarantee's premise is
    # enforced rather than assumed.
    X_con = intersect_box(plant.X, w_diag.get("region_x"))
    U_con = intersect_box(plant.U, w_diag.get("region_u"))
    t0 = time.perf_counter()
    contraction_options = dict(contraction_options or {})
    # Not the tube's: where the contraction terminal set's radius lies in [r_min, r_max].
    terminal_radius = float(contraction_options.pop("terminal_radius", 1.0))
    rm = remainder_method or ("interval" if W_method == "interval" else "optimize")
    tr, tube_report = choose_tube(
        tube, plant, A, B, Wset, int(N), X_con, U_con,
        remainder_args=dict(tube_gain=tube_gain, Q_tube=Q_tube, R_tube=R_tube, Q=Qm, R=Rm,
                            remainder=remainder, method=rm, margin=W_margin, seed=seed,
                            options=remainder_options),
        contraction_options=contraction_options, W_poly=W_poly)
    Kt, tg = tr.K_tube, tr.tightening
    A_K = A + B @ Kt
    stage(f"tube ({tr.kind}) + tightening", t0)
    # The nonlinear path constraints: certified offsets over the tube's gaps, and the
    # rows that imply them on the terminal set (the terminal design sees those).
    pt = tighten_path(plant, tr, _hull(X_con), _hull(U_con))
    tr_term = with_terminal_rows(plant, tr, pt)
    feasibility = feasibility_report(plant, A, B, Kt, Wset, tg, int(N), tr.Q_tube,
                                     tr.R_tube, path=pt)

    t0 = time.perf_counter()
    terminal_kw = dict(tau=tau, method=terminal_method, level_options=level_options,
                       seed=seed, certify=certify, robust_alpha=robust_alpha,
                       terminal_set=terminal_set,
                       single_gain=(isinstance(tube_gain, str) and tube_gain == "terminal"),
                       terminal_radius=terminal_radius, polytope_seconds=polytope_seconds)
    tc = choose_terminal(plant, tr_term, Qm, Rm, int(N), **terminal_kw)
    default_gain = (isinstance(tube_gain, str) and tube_gain == "lqr" and Q_tube is None
                    and R_tube is None)
    rob = tc.checks["robust_terminal"]
    if tube == "auto" and default_gain and remainder and not rob["holds"]:
        # Lemma 1's terminal step fails with the paper's re-initialization. The tube-MPC
        # initial constraint needs only Ω's nominal invariance (lbnmpc.tube_rpi), but it
        # tightens every stage by E — a smaller feasible set from the start — so it is
        # not taken silently: the re-design's outcome is the knob the check names.
        alt = _rpi_alternative(plant, A, B, Wset, int(N), X_con, U_con, Qm, Rm,
                               dict(remainder=remainder, method=rm, margin=W_margin,
                                    seed=seed, options=remainder_options),
                               {**terminal_kw, "known": (None if tc.kind == "contraction"
                                                         else tc.terminal)}, tube_report)
        rob["label"] += f"; {alt}"
    term, poly = tc.terminal, tc.polytope
    stage(f"terminal ({tc.kind})", t0)
    checks: dict[str, Any] = {}
    if verify:
        t0 = time.perf_counter()
        checks = _verify(plant, term, wb, tr_term, A_K, X_con, U_con, int(N), verify_samples,
                         seed, certify)
        if pt is not None:
            checks.update(path_checks(plant, pt, tr, verify_samples, seed + 5))
        stage("verification", t0)
    checks.update(tc.checks)
    ell = None if stage_cost is None else as_stage_cost(stage_cost, nx, nu)
    if ell is not None:
        dec = check_decrease_with_cost(plant, term.P, term.K, term.Q, term.R, term.alpha, ell,
                                       n=min(verify_samples, 20000), seed=seed + 6)
        checks["terminal_decrease_stage_cost"] = _check(
            dec["holds"], dec["label"], dec["margin"],
            meaning="vtol·α − max of (ii) with the whole stage cost on Ω")
    times["total"] = time.perf_counter() - t_all
    diagnostics = {"W": w_diag, **tr.diagnostics, "tube": tube_report, "checks": checks,
                   "seconds": times, "tube_weights": tr.tube_weights,
                   "feasibility": feasibility.to_dict(),
                   "level": None if term.level is None else term.level.to_dict(),
                   "terminal_polytope": None if poly is None else poly.to_dict(),
                   "terminal": tc.report, "options": opts.to_dict(),
                   "options_summary": opts.summary_lines()}
    return Design(plant=plant, Q=Qm, R=Rm, N=int(N), terminal=term, K_tube=np.asarray(Kt),
                  W=Wset, tube=tr.tube, tightening=tg, diagnostics=diagnostics,
                  spec=dict(spec or {}), package_version=__version__,
                  remainder=tr.remainder, gaps=tr.gaps,
                  terminal_polytope=tc.polytope_set,
                  contraction=tr.metric,
                  initial_set=None if tr.rpi is None else tr.rpi.set,
                  path_tightening=pt, stage_cost=ell)


def _rpi_alternative(plant: Plant, A, B, W: Box, N: int, X_con, U_con, Q, R,
                     remainder_args: dict[str, Any], terminal_kw: dict[str, Any],
                     report: dict[str, Any]) -> str:
    """Re-design with ``tube="rpi"``: whether it makes Lemma 1's terminal step hold, as
    a sentence for the robust check's label; the attempt goes into ``report`` (the tube
    choice's candidates)."""
    t0 = time.perf_counter()
    try:
        tr = TubeResult(**rpi_tube_result(plant, A, B, W, N, X_con, U_con, tube_gain="lqr",
                                          Q_tube=None, R_tube=None, Q=Q, R=R,
                                          **remainder_args))
        tc = choose_terminal(plant, tr, Q, R, N, **terminal_kw)
    except ValueError as exc:  # no invariant E, divergence, empty tightening, no Ω
        why = " ".join(str(exc).split())
        report["candidates"]["rpi"] = {"exists": False, "seconds": time.perf_counter() - t0,
                                       "error": why[:300]}
        why = why.removeprefix("design: ").removeprefix("tube='rpi': ")
        return f"not with tube='rpi' (re-designed: {why[:200]})"
    entry = tube_entry(plant, tr)
    holds = bool(tc.checks["robust_terminal"]["holds"])
    entry["robust_terminal"] = holds
    entry["alpha"] = float(tc.terminal.alpha)
    report["candidates"]["rpi"] = entry
    if not holds:
        return "not with tube='rpi' (re-designed: its terminal step fails too)"
    return (f"holds with tube='rpi' (re-designed: the tube-MPC initial constraint, E robust "
            f"invariant; {100 * entry['left_share']:.1f} % of the binding bound's room "
            f"left at every stage, against the whole room at stage 0 here)")


def _with_discretization(plant: Plant, integrator: str, region_x, region_u, margin: float,
                         seed: int, options: dict[str, Any] | None
                         ) -> tuple[Plant, dict[str, Any]]:
    """The plant with the discretization error bound added to its D, and the report."""
    from .tubes import bound_discretization

    db = bound_discretization(plant, region_x, region_u, integrator=integrator,
                              margin=margin, seed=seed, **(options or {}))
    D = db.D if plant.D is None else Box(plant.D.lb + db.D.lb, plant.D.ub + db.D.ub)
    return plant.replace(D=D), db.to_dict()


def _hull(S: Box | HPolytope) -> Box:
    """The interval hull (exact for a box, outer for a polytope: a larger region keeps
    the remainder bound valid)."""
    return S if isinstance(S, Box) else S.interval_hull()


def _verify(plant: Plant, term, wb, tr: TubeResult, A_K, X_con, U_con, N: int, n: int,
            seed: int, certify: bool) -> dict[str, Any]:
    """Every check of the design, each labelled exact / certified / sampled."""
    checks: dict[str, Any] = {}
    tg, Kt = tr.tightening, tr.K_tube
    inv = term.verify_invariance(plant, n_samples=n, seed=seed, U=tg.U[N])
    checks["terminal_invariance"] = _check(
        inv.passed, f"sampled ({inv.n_samples} points, {inv.n_starts} starts)",
        -inv.worst_margin, meaning="1 − max V_f(x+)/α")
    # (i) and (ii) at the final α, with fresh samples: whatever changed α after the level
    # search (the robust shrink, an edit) is checked, not the search's own record.
    try:
        a_i = float(constraint_level(term.P, term.K, X=tg.X[N], U=tg.U[N], x_e=plant.x_e,
                                     u_e=plant.u_e)[0])
    except ValueError:  # x_e on or outside a tightened facet
        a_i = 0.0
    checks["terminal_constraints"] = _check(
        term.alpha <= a_i, "exact (closed form per facet)", a_i - term.alpha,
        meaning="(i): largest level inside X ⊖ T_N, U ⊖ K_tube T_N, minus α")
    lvl = term.level
    vrel = 1e-14 if lvl is None else float(lvl.settings.get("vtol", 1e-14))
    n_dec = min(n, 20000)
    ok, worst, _ = check_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                  plant.x_e, plant.u_e, n_samples=n_dec, seed=seed + 3,
                                  vtol=vrel)
    # the search's tolerance vtol·α (rounding of V_f(x+) − V_f(x)) is where the margin is
    # measured from, so "holds" and "margin >= 0" say the same thing
    checks["terminal_decrease"] = _check(
        ok, f"sampled ({n_dec} points + NLP starts, at the final α)",
        vrel * term.alpha - worst,
        meaning="vtol·α − max of the decrease function (ii) on Ω")
    if certify:
        from .terminal import certify_decrease

        cert = certify_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                term.x_e, term.u_e)
        checks["terminal_decrease_certificate"] = _check(
            cert.certified, cert.label, cert.margin, seconds=cert.seconds,
            meaning="tol − (largest bound of the decrease function on Ω)")
    if wb is not None:
        val = wb.validate(plant, n=n, seed=seed + 1)
        # The contraction tube over W_poly needs every sample in it too.
        poly = (tr.metric is not None and tr.metric.W_poly is not None
                and wb.W_zonotope is not None)
        checks["W_covers_samples"] = _check(
            val.all_inside and (not poly or bool(val.all_inside_zonotope)),
            f"sampled ({val.n} points{', in W and in W_poly' if poly else ''})",
            0.0 - val.worst_excess, meaning="−(largest excess of a sample over W)")
        checks["W_bound"] = _check(
            True, "certified (interval arithmetic, outward rounding)" if wb.certified
            else f"sampled/optimized ({wb.n_samples} samples, {wb.n_starts} starts)")
    if tr.metric is not None:
        checks.update(contraction_checks(plant, tr.metric, Kt, _hull(X_con), _hull(U_con),
                                         wb.W if wb else None, n, seed + 2))
    else:
        Xr, Ur = X_con, U_con
        if tr.rpi is not None:  # the RPI tube bounds r where the plan may be: X ⊖ E, U ⊖ K E
            Xr = shrunk_box(_hull(X_con), tr.rpi.set)
            Ur = shrunk_box(_hull(U_con), Kt @ tr.rpi.set)
        checks.update(_remainder_checks(plant, tr.error_tube, A_K, Kt, Xr, Ur, n, seed))
    margins = np.asarray(tg.margins)
    checks["tightened_nonempty"] = _check(bool(np.all(margins >= 0)), "exact",
                                          float(margins.min()),
                                          meaning="smallest room left in a tightened set")
    return checks


def _remainder_checks(plant: Plant, et, A_K, Kt, X_con, U_con, n: int, seed: int
                      ) -> dict[str, Any]:
    """The sampled premises of the remainder tube."""
    checks: dict[str, Any] = {}
    # The premise of the sound tube: one-step errors of the error dynamics (model error
    # plus remainder) with the gap at the vertices of its hull lie in W ⊕ remainder.
    Wt = et.W_total
    w = sample_error_dynamics(plant, A_K, Kt, _hull(X_con), _hull(U_con), et.gap_hull, n,
                              seed + 2)
    excess = float(max(np.max(np.maximum(w - Wt.ub, Wt.lb - w)), 0.0))
    # Affine rows (r ≡ 0 in real arithmetic) evaluate to ±1e-16: rounding, not excess.
    tol = 1e-12 * max(1.0, float(np.abs(Wt.ub).max()))
    excess = excess if excess > tol else 0.0
    checks["error_dynamics_in_W_plus_R"] = _check(
        excess == 0.0, f"sampled ({n} points, gaps at vertices)", 0.0 - excess,
        meaning="−(largest excess of a sample over W ⊕ remainder)")
    if et.remainder is not None and np.any(et.remainder.ub > et.remainder.lb):
        # The proof uses r ∈ R on its own; W's margin must not hide an R that is too small.
        r = sample_remainder(plant, A_K, Kt, _hull(X_con), _hull(U_con), et.gap_hull, n,
                             seed + 4)
        R = et.remainder
        ex = float(max(np.max(np.maximum(r - R.ub, R.lb - r)), 0.0))
        ex = ex if ex > 1e-12 * max(1.0, float(np.abs(R.ub).max())) else 0.0
        checks["remainder_in_R"] = _check(
            ex == 0.0, f"sampled ({n} points, gaps at vertices)", 0.0 - ex,
            meaning="−(largest excess of a remainder sample over R)")
    return checks
