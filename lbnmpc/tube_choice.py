"""The design's tube: the remainder tube, the contraction tube, or both and the roomier.

Two sound tubes bound where the true state may be around the nominal plan:

* **remainder** (:mod:`lbnmpc.tubes.remainder`): the linear error dynamics
  ``A_K = A + B K_tube`` with the model error W and a box bound of the linearization
  remainder over the gaps, found by a fixed point. Tight where the Jacobian varies
  little; the fixed point diverges where it varies much. Its default gain (the LQR of
  :func:`lbnmpc.scaling.default_tube_weights`) is made stiffer and retried when it does.
* **contraction** (:mod:`lbnmpc.tubes.contraction`): one incremental Lyapunov function
  ``|x − z|_{P_δ}`` that contracts by ρ for every Jacobian of the certified hull over
  the region; the tube is ``|e|_{P_δ} <= s_k``, ``s_{k+1} = ρ s_k + w̄`` (Köhler,
  Soloperto, Müller & Allgöwer, IEEE TAC 2021). Its gain ``K_δ`` comes from the LMIs.

``"auto"`` designs both (the remainder at the default gain, without the retries; the
contraction tube when its hull has at most :data:`AUTO_CONTRACTION_MAX_VERTICES`
vertices and its LMIs are small, :data:`AUTO_CONTRACTION_MAX_COST`) and keeps the one
that leaves the larger share of the binding bound's room at stage N; when neither
exists it falls back to the remainder's retries. Given tube weights (``Q_tube``,
``R_tube``) or a tube gain other than the default make ``"auto"`` the remainder tube
(the contraction tube would ignore them). What was tried, each one's share and
time, and why one was picked go to ``diagnostics["tube"]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .checks import labelled_check
from .gains import as_gain
from .plant import Plant
from .scaling import default_tube_weights
from .sets import Box, HPolytope, Zonotope
from .terminal import lqr_gain
from .tube_rpi import rpi_tube_result
from .tubes import (
    EmptyTighteningError,
    RemainderDivergenceError,
    Tightening,
    error_tube,
    tighten,
)
from .tubes.contraction import (
    ContractionMetric,
    contraction_tube,
    metric_size,
    recertify_rate,
    sample_contraction,
)
from .tubes.jacobian_hull import (
    MAX_VERTICES,
    ContractionInfeasibleError,
    interval_hull,
    jacobian_hull,
)

#: The choices of ``design(tube=...)``.
TUBES = ("auto", "remainder", "contraction", "rpi")
#: Most Jacobian-hull vertices for which ``tube="auto"`` tries the contraction tube (its
#: LMIs grow with them; :data:`AUTO_CONTRACTION_MAX_COST` is the binding limit beyond the
#: plane: the cart-pole's 256 at nx = 4 are refused by it). The CSTR's cell cover has 158
#: vertices at nx = 2 (cost 10 112): with 64 here "auto" fell back to the 16 corners of
#: the entrywise box, a looser hull (20.6 % of the heater's room left at ±10 K against
#: 16.6 %).
AUTO_CONTRACTION_MAX_VERTICES = 256
#: Largest LMI size ``vertices × (2 nx)³`` for which ``tube="auto"`` tries the contraction
#: tube: a chain of 6 pendula (nx = 12, 64 vertices: 884 736) takes 30–45 s per ρ in
#: Clarabel; the CSTR (16 vertices, nx = 2: 1 024) 0.03 s.
AUTO_CONTRACTION_MAX_COST = 50_000
#: The same limit for ``tube="contraction"`` (raise it with
#: ``contraction_options={"max_cost": ...}``): the two-link manipulator's 1024 vertices
#: (524 288) take minutes per ρ; the cart-pole's 256 (131 072) 5 s.
MAX_COST = 200_000
#: Largest S-procedure LMI (``2 nx + m`` for m varying Jacobian entries) ``tube="auto"``
#: solves: the chain of 6 pendula (nx = 12, m = 6: 30) takes 0.2 s per ρ in Clarabel.
AUTO_INTERVAL_MAX_SIZE = 40
#: The same limit for ``tube="contraction"`` (``contraction_options={"max_size": ...}``):
#: the chain of 12 pendula (nx = 24, m = 12: 60) takes 4 s per ρ.
INTERVAL_MAX_SIZE = 80
#: ``contraction_options={"form": ...}``: ``"auto"`` the vertex LMIs within the size
#: limits, else the S-procedure over the hull's interval box (one LMI of size
#: ``2 nx + m``); or either one forced.
HULL_FORMS = ("auto", "vertices", "interval")
#: The tube gains ``design(tube_gain=...)`` names.
TUBE_GAINS = ("lqr", "terminal", "zero")


@dataclass(frozen=True, eq=False)
class TubeResult:
    """One tube, ready for the design.

    Attributes
    ----------
    kind : {"remainder", "contraction", "rpi"}
        ``"rpi"``: the tube-MPC initial constraint with the invariant error set
        :attr:`rpi` (:mod:`lbnmpc.tube_rpi`).
    K_tube : ndarray, shape (nu, nx)
        The tube (ancillary) gain, ``u = ū + K_tube (x − x̄)``.
    tube : tuple of sets
        ``T_0 .. T_N`` (zonotopes for the remainder tube; ellipsoids for the contraction
        tube, ``T_0 = {0}``).
    gaps : tuple of Zonotope
        ``E_0 .. E_{N−1}``: where Lemma 1's candidate may deviate from the shifted plan
        (for the contraction tube: boxes around the exact ellipsoids, outer).
    tightening : Tightening
    remainder : Box or None
        The remainder bound (remainder tube only).
    metric : ContractionMetric or None
        The contraction tube's primary data.
    diagnostics : dict
        ``"remainder"`` (the remainder tube's report, or why it is not used) and
        ``"contraction"`` (the metric's report) entries.
    tube_weights : dict or None
        The default tube weights used (remainder tube with the default gain).
    Q_tube, R_tube : ndarray or None
        The LQR weights of the gain (for the feasibility report's knobs).
    error_tube : object or None
        The remainder tube's :class:`~lbnmpc.tubes.ErrorTube` (its premise is sampled
        by the design's checks).
    seconds : float
    """

    kind: str
    K_tube: NDArray[np.float64]
    tube: tuple[Any, ...]
    gaps: tuple[Any, ...]
    tightening: Tightening
    remainder: Box | None = None
    metric: ContractionMetric | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    tube_weights: dict[str, Any] | None = None
    Q_tube: NDArray[np.float64] | None = None
    R_tube: NDArray[np.float64] | None = None
    error_tube: Any = None
    seconds: float = 0.0
    #: The invariant error set of ``kind="rpi"`` (:class:`~lbnmpc.tubes.rpi.RPISet`).
    rpi: Any = None


def left_share(plant: Plant, tg: Tightening) -> float:
    """The smallest share of a bound's room (from ``x_e``, ``u_e``) left at stage N
    (exact; the rooms are the tightening's stage-0 rows).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.tubes import tighten
    >>> from lbnmpc.sets import Box
    >>> p = pendulum()
    >>> T0, TN = Box(np.zeros(2), np.zeros(2)), Box(-0.1 * np.ones(2), 0.1 * np.ones(2))
    >>> tg = tighten(p.X, p.U, np.zeros((1, 2)), [T0, TN])
    >>> round(left_share(p, tg), 4)   # |q| <= 2.5: the angle rows keep 1 − 0.1 / 2.5
    0.96
    """
    rows = []
    for S0, SN, c in ((tg.X[0], tg.X[-1], plant.x_e), (tg.U[0], tg.U[-1], plant.u_e)):
        room = S0.h - S0.H @ c
        rows.append((SN.h - SN.H @ c) / room)
    return float(np.min(np.concatenate(rows)))


def remainder_tube(plant: Plant, A: NDArray[np.float64], B: NDArray[np.float64], W: Box,
                   N: int, X_con: Box | HPolytope, U_con: Box | HPolytope, *,
                   tube_gain: Any, Q_tube: Any, R_tube: Any, Q: NDArray[np.float64],
                   R: NDArray[np.float64], remainder: bool, method: str, margin: float,
                   seed: int, options: dict[str, Any] | None, retry: bool = True
                   ) -> TubeResult:
    """The remainder tube with its gain (the default LQR retried stiffer when the fixed
    point diverges and ``retry``), and its tightening.

    Raises
    ------
    RemainderDivergenceError, EmptyTighteningError
    """
    t0 = time.perf_counter()
    nx, nu = plant.nx, plant.nu
    tube_weights: dict[str, Any] | None = None
    stiffer: list[float] = []
    tw = None
    lqr = isinstance(tube_gain, str) and tube_gain == "lqr"
    if isinstance(tube_gain, str):
        if tube_gain == "lqr":
            if Q_tube is None or R_tube is None:
                # Unit-free defaults: Bryson's rule on the room around (x_e, u_e), the
                # input weight balanced so neither the state nor the input rows lose
                # most of their room (see lbnmpc.scaling).
                tw = default_tube_weights(A, B, W, int(N), _hull(X_con), _hull(U_con),
                                          plant.x_e, plant.u_e, plant.state_names,
                                          plant.input_names)
                both = Q_tube is None and R_tube is None
                if both:
                    stiffer = tw.stiffer()
                tube_weights = tw.to_dict()
                Q_tube = tw.Q_tube if Q_tube is None else Q_tube
                R_tube = (tw.R_tube if both else tw.R_tube / tw.r) if R_tube is None \
                    else R_tube
            Kt = lqr_gain(A, B, Q_tube, R_tube)
        elif tube_gain == "terminal":
            Kt = lqr_gain(A, B, Q, R)
        elif tube_gain == "zero":
            Kt = np.zeros((nu, nx))
            rho = float(np.max(np.abs(np.linalg.eigvals(A))))
            if rho >= 1:
                raise ValueError(f"tube_gain='zero' needs a Schur-stable A (spectral radius "
                                 f"{rho:.4g} >= 1); use 'lqr'")
        else:
            raise ValueError(f"tube_gain must be one of {', '.join(TUBE_GAINS)} or a "
                             f"matrix, got {tube_gain!r}")
    else:
        Kt = as_gain(tube_gain, "tube_gain", A, B)
    if not retry:
        stiffer = []
    retried: list[dict[str, Any]] = []
    while True:
        try:
            et = error_tube(plant, A + B @ Kt, Kt, W, int(N), _hull(X_con), _hull(U_con),
                            remainder=remainder, method=method, margin=margin, seed=seed,
                            **(options or {}))
            break
        except RemainderDivergenceError as exc:
            # The default weights prefer the gentlest gain that balances the linear tube;
            # a slow A_K can make the remainder's fixed point diverge where a stiffer
            # (still default) gain converges, so try those before giving up — a user's
            # own weights are never changed.
            if not stiffer:
                raise
            r = stiffer.pop(0)
            retried.append({"r": tube_weights["r"] if not retried else retried[-1]["next_r"],
                            "error": str(exc).split("\n")[0][:200], "next_r": r})
            R_tube = tw.R_at(r)
            Kt = lqr_gain(A, B, Q_tube, R_tube)
    if retried:
        tube_weights = {**tube_weights, "r": retried[-1]["next_r"],
                        "retried_after_divergence": retried}
    hull = et.gap_hull
    rem_diag = {"enabled": bool(remainder), "method": method if remainder else None,
                "certified": bool(et.certified), "iterations": et.iterations,
                "share": et.remainder_share, "history": list(et.history),
                "gap_hull_lb": hull.lb, "gap_hull_ub": hull.ub, "seconds": et.seconds,
                "label": ("switched off" if not remainder else
                          "certified (interval, mean-value form)" if et.certified else
                          f"sampled/optimized ({et.settings['n_samples']} samples, "
                          f"{et.settings['n_starts']} starts)")}
    try:
        tg = tighten(X_con, U_con, Kt, et.tube, state_names=plant.state_names,
                     input_names=plant.input_names)
    except EmptyTighteningError as exc:
        if retried:  # say why the gain is stiffer than the default's first choice
            exc.args = (f"{exc.args[0]} (The default tube weights were made stiffer, r = "
                        f"{retried[0]['r']:.3g} -> {retried[-1]['next_r']:.3g}, because the "
                        f"remainder fixed point diverged with the gentler gains: the region "
                        f"of W or N are the knobs that serve both.)", *exc.args[1:])
        raise
    return TubeResult("remainder", np.asarray(Kt, float), et.tube, et.gaps, tg,
                      remainder=et.remainder if remainder else None,
                      diagnostics={"remainder": rem_diag}, tube_weights=tube_weights,
                      Q_tube=np.asarray(Q_tube, float) if lqr else None,
                      R_tube=np.asarray(R_tube, float) if lqr else None, error_tube=et,
                      seconds=time.perf_counter() - t0)


def contraction_tube_result(plant: Plant, W: Box, N: int, X_con: Box | HPolytope,
                            U_con: Box | HPolytope, *, max_vertices: int = MAX_VERTICES,
                            max_cost: float = MAX_COST, max_size: int = INTERVAL_MAX_SIZE,
                            options: dict[str, Any] | None = None,
                            W_poly: Zonotope | None = None) -> TubeResult:
    """The contraction tube over ``X_con × U_con`` (their interval hulls: a larger region
    keeps the hull valid) and its tightening ``X ⊖ T_k``, ``U ⊖ K_δ T_k`` (exact per
    facet: the support values of the ellipsoids, or of the difference inclusion's vertex
    sets, :mod:`lbnmpc.tubes.ldi`). ``W_poly``: a tighter set of the model error than the
    box W (correlated components), used by the LMIs, w̄ and the difference inclusion.

    Raises
    ------
    ContractionInfeasibleError, EmptyTighteningError
    """
    t0 = time.perf_counter()
    options = dict(options or {})
    # The size limits may come with the options (design(contraction_options=...)).
    max_vertices = int(options.pop("max_vertices", max_vertices))
    max_cost = float(options.pop("max_cost", max_cost))
    max_size = int(options.pop("max_size", max_size))
    form = options.pop("form", "auto")
    if form not in HULL_FORMS:
        raise ValueError(f"contraction_options['form'] must be one of "
                         f"{', '.join(HULL_FORMS)}, got {form!r}")
    Xb, Ub = _hull(X_con), _hull(U_con)
    hull = jacobian_hull(plant, Xb, Ub, max_vertices=max_vertices,
                         interval=form != "vertices")
    cost = hull.n_vertices * (2 * plant.nx) ** 3
    if form == "interval" or (hull.form == "vertices" and cost > max_cost
                              and form == "auto"):
        # Too many vertex LMIs: the one S-procedure LMI over the hull's interval box.
        hull = interval_hull(hull.A_lo, hull.A_hi, hull.B_lo, hull.B_hi,
                             hull.label.split(";")[0] + "; the box of its {varying} "
                             "varying entries)")
    if hull.form == "interval" and 2 * plant.nx + hull.varying > max_size:
        raise ContractionInfeasibleError(
            f"not tried: the S-procedure LMI's size 2 nx + {hull.varying} varying entries = "
            f"{2 * plant.nx + hull.varying} exceeds {max_size} "
            f"(design(contraction_options={{'max_size': ...}}) solves it anyway; shrink "
            f"the region to make fewer Jacobian entries vary)")
    if hull.form == "vertices" and cost > max_cost:
        raise ContractionInfeasibleError(
            f"not tried: the LMIs' size {hull.n_vertices} vertices × (2 nx)³ = {cost} "
            f"exceeds {max_cost:.0f} (design(contraction_options={{'max_cost': ...}}) "
            f"solves them anyway, {{'form': 'interval'}} uses the S-procedure over the "
            f"hull's box; shrink the region to need fewer vertices)")
    ct = contraction_tube(plant, W, int(N), Xb, Ub, hull=hull, W_poly=W_poly, **options)
    metric = ct.metric
    tube, gaps = ct.sets if ct.sets is not None else metric.stage_sets(int(N), ct.K)
    tg = tighten(X_con, U_con, ct.K, tube, state_names=plant.state_names,
                 input_names=plant.input_names)
    diag = {"rho": ct.rho, "rho_lmi": ct.rho_lmi, "wbar": ct.wbar, "share": ct.share,
            "tried": ct.tried, "hull_label": hull.label, "hull_vertices": hull.n_vertices,
            "hull_form": hull.form, "seconds": ct.seconds, "ldi": bool(ct.ldi),
            "W_poly": ct.W_poly is not None,
            "label": (f"contraction metric: LMIs at the vertices of a {hull.label} hull, "
                      f"ρ recomputed from P and K at every vertex"
                      + ("; the tube the difference inclusion's reachable sets over those "
                         "vertices (vertex sets, certified by the hull)" if ct.ldi else "")
                      if hull.form == "vertices" else
                      f"contraction metric: the S-procedure over a {hull.label} hull "
                      f"(diagonal multipliers), ρ recomputed from P, K and the multipliers")}
    return TubeResult("contraction", np.asarray(ct.K, float), tube, gaps, tg, metric=metric,
                      diagnostics={"remainder": {"enabled": False, "label":
                                                 "not used (contraction tube)"},
                                   "contraction": diag},
                      seconds=time.perf_counter() - t0)


def choose_tube(kind: str, plant: Plant, A: NDArray[np.float64], B: NDArray[np.float64],
                W: Box, N: int, X_con: Box | HPolytope, U_con: Box | HPolytope, *,
                remainder_args: dict[str, Any],
                contraction_options: dict[str, Any] | None = None,
                W_poly: Zonotope | None = None) -> tuple[TubeResult, dict[str, Any]]:
    """The tube ``design(tube=kind)`` uses and the report of the choice.

    Parameters
    ----------
    kind : {"auto", "remainder", "contraction"}
    plant, A, B, W, N, X_con, U_con
        The design's plant, linearization, model-error bound, horizon and constraint
        sets (the plant's ∩ W's region).
    remainder_args : dict
        Keywords of :func:`remainder_tube` (gain, weights, remainder settings).
    contraction_options : dict, optional
        Passed to :func:`~lbnmpc.tubes.contraction_tube` (``rho_grid``, ``ldi``).
    W_poly : Zonotope, optional
        The model error's parallelotope (correlated components) for the contraction tube.

    Returns
    -------
    TubeResult, dict
        The tube and ``{"kind", "requested", "candidates", "reason"}``.
    """
    if kind not in TUBES:
        raise ValueError(f"tube must be one of {', '.join(TUBES)}, got {kind!r}")
    report: dict[str, Any] = {"requested": kind, "candidates": {}}
    if kind == "remainder":
        res = remainder_tube(plant, A, B, W, N, X_con, U_con, **remainder_args)
        report["candidates"]["remainder"] = _entry(plant, res)
        report.update(kind="remainder", reason="requested")
        return res, report
    gain = remainder_args.get("tube_gain", "lqr")
    if kind == "auto" and (remainder_args.get("Q_tube") is not None
                           or remainder_args.get("R_tube") is not None
                           or not (isinstance(gain, str) and gain == "lqr")):
        # Tube weights or a tube gain belong to the remainder tube: "auto" does not
        # silently drop them for a contraction tube that would ignore them.
        res = remainder_tube(plant, A, B, W, N, X_con, U_con, **remainder_args)
        report["candidates"]["remainder"] = _entry(plant, res)
        report.update(kind="remainder", reason="tube weights or a tube gain were given: "
                      "they are the remainder tube's (pass tube='contraction' for the "
                      "other)")
        return res, report
    if kind == "rpi":
        # RPIInfeasibleError (a ValueError) names the knobs itself.
        res = TubeResult(**rpi_tube_result(plant, A, B, W, N, X_con, U_con,
                                           **remainder_args))
        report["candidates"]["rpi"] = _entry(plant, res)
        report.update(kind="rpi", reason="requested")
        return res, report
    if kind == "contraction":
        res = contraction_tube_result(plant, W, N, X_con, U_con,
                                      options=contraction_options, W_poly=W_poly)
        report["candidates"]["contraction"] = _entry(plant, res)
        report.update(kind="contraction", reason="requested")
        return res, report
    found: dict[str, TubeResult] = {}
    for name in ("remainder", "contraction"):
        t0 = time.perf_counter()
        try:
            if name == "remainder":
                res = remainder_tube(plant, A, B, W, N, X_con, U_con,
                                     **{**remainder_args, "retry": False})
            else:
                res = contraction_tube_result(plant, W, N, X_con, U_con,
                                              max_vertices=AUTO_CONTRACTION_MAX_VERTICES,
                                              max_cost=AUTO_CONTRACTION_MAX_COST,
                                              max_size=AUTO_INTERVAL_MAX_SIZE,
                                              options=contraction_options, W_poly=W_poly)
            found[name] = res
            report["candidates"][name] = _entry(plant, res)
        except (RemainderDivergenceError, ContractionInfeasibleError,
                EmptyTighteningError) as exc:
            report["candidates"][name] = {
                "exists": False, "seconds": time.perf_counter() - t0,
                "error": " ".join(str(exc).split())[:300]}
    if found:
        best = max(found, key=lambda n: report["candidates"][n]["left_share"])
        others = [n for n in found if n != best]
        reason = (f"leaves {100 * report['candidates'][best]['left_share']:.1f} % of the "
                  f"binding bound's room at stage N"
                  + (f" (the {others[0]} tube "
                     f"{100 * report['candidates'][others[0]]['left_share']:.1f} %)"
                     if others else " (the only one of the two that exists)"))
        report.update(kind=best, reason=reason)
        return found[best], report
    # Neither at the first attempt: the remainder tube's stiffer default gains.
    res = remainder_tube(plant, A, B, W, N, X_con, U_con, **remainder_args)
    report["candidates"]["remainder"] = {**_entry(plant, res),
                                         "first_attempt": report["candidates"]["remainder"]}
    report.update(kind="remainder", reason="neither tube existed at the first attempt; the "
                  "remainder tube's stiffer default gains")
    return res, report


def contraction_checks(plant: Plant, metric: ContractionMetric, K: NDArray[np.float64],
                       X: Box, U: Box, W: Box | None, n: int, seed: int
                       ) -> dict[str, dict[str, Any]]:
    """The contraction tube's premises, each labelled.

    * ``contraction_rate`` (certified): the hull recomputed from the plant over
      ``X × U`` encloses the stored one, and ``max_i |A_i + B_i K|_P <= ρ`` at its
      vertices;
    * ``contraction_sampled`` (sampled): ``|f(x, u_x) − f(z, u_z)|_P <= ρ |x − z|_P`` on
      ``n`` pairs of the region, independent of the hull and the LMIs;
    * ``W_in_metric`` (exact): ``max_{w ∈ W} |w|_P <= w̄`` at W's vertices (W_poly's when
      the metric has one).

    Parameters
    ----------
    plant : Plant
    metric : ContractionMetric
    K : ndarray
        The tube gain ``K_δ``.
    X, U : Box
        The region (the plant's sets ∩ W's region, interval hulls).
    W : Box or None
        The model-error bound (None: not checked here).
    n : int
        Sampled pairs.
    seed : int

    Returns
    -------
    dict
    """
    out: dict[str, dict[str, Any]] = {}
    try:
        inside, rate, detail, _ = recertify_rate(plant, metric, K, X, U)
        out["contraction_rate"] = labelled_check(
            inside, detail, metric.rho - rate, meaning="ρ − the certified rate of P, K")
    except ContractionInfeasibleError as exc:
        out["contraction_rate"] = labelled_check(False, f"certified: cannot recompute the "
                                                 f"hull ({exc})", None)
    ratio = sample_contraction(plant, metric, X, U, n_samples=n, seed=seed, K=K)
    out["contraction_sampled"] = labelled_check(
        ratio <= 1.0, f"sampled ({n} pairs of the region, half of them close)", 1.0 - ratio,
        meaning="1 − max |f(x,u_x) − f(z,u_z)|_P / (ρ |x − z|_P)")
    if W is not None or metric.W_poly is not None:
        poly = metric.W_poly is not None
        size = metric_size(metric.W_poly if poly else W, metric.P)
        out["W_in_metric"] = labelled_check(
            size <= metric.wbar, "exact (the vertices of W_poly, the model error's "
            "parallelotope)" if poly else "exact (the vertices of W)", metric.wbar - size,
            meaning="w̄ − max_{w ∈ W} |w|_P")
    return out


def tube_entry(plant: Plant, res: TubeResult) -> dict[str, Any]:
    """The tube choice's record of one candidate: exists, its share of the binding
    bound's room left (exact), its seconds."""
    return _entry(plant, res)


def _entry(plant: Plant, res: TubeResult) -> dict[str, Any]:
    # the RPI tube tightens stage 0 too: its share is measured against X, U themselves
    share = (1.0 - res.rpi.lost) if res.rpi is not None else left_share(plant,
                                                                         res.tightening)
    return {"exists": True, "left_share": share, "seconds": res.seconds}


def _hull(S: Box | HPolytope) -> Box:
    """The interval hull (exact for a box, outer for a polytope: a larger region keeps
    the remainder bound and the Jacobian hull valid)."""
    return S if isinstance(S, Box) else S.interval_hull()
