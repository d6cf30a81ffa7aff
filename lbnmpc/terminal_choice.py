"""The design's terminal ingredients: the contraction metric's, the LQR ellipsoid, or the
robust polytope — and the check of Lemma 1's terminal step that says which.

* **contraction** (:func:`~lbnmpc.terminal.contraction_terminal`, with a contraction
  tube): ``Ω = {|x − x_e|_{P_δ} <= r}``, ``κ_f = u_e + K_δ (x − x_e)``,
  ``V_f = λ |x − x_e|²_{P_δ}``; robust invariance for the candidate's last step and the
  decrease (ii) certified by the tube's own Jacobian hull. Used whenever it exists
  (``terminal_set`` "auto" or "ellipsoid").
* **ellipsoid**: the paper's LQR ``K``, Lyapunov ``P`` and level α
  (:func:`~lbnmpc.terminal.design_terminal`), Lemma 1's terminal step checked by the
  contraction bound of :func:`~lbnmpc.terminal.robust_terminal` (α shrunk when that makes
  it hold and ``robust_alpha``).
* **polytope**: the maximal robust positively invariant polytope of the terminal step
  (:func:`~lbnmpc.terminal.robust_terminal_polytope`), tried when the ellipsoid's check
  fails (``terminal_set="auto"``, up to nx = :data:`AUTO_POLYTOPE_MAX_NX`) or always
  (``"polytope"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .checks import labelled_check as _check
from .plant import Plant
from .sets import HPolytope
from .terminal import (
    ContractionTerminal,
    TerminalSet,
    constraint_level,
    contraction_terminal,
    design_terminal,
    robust_terminal,
    robust_terminal_polytope,
)
from .terminal.level import OutsideConstraintError
from .tube_choice import TubeResult
from .tubes import Tightening
from .tubes.tightening import KNOBS, row_text

#: The choices of ``design(terminal_set=...)``.
TERMINAL_SETS = ("auto", "ellipsoid", "polytope")
#: Largest state dimension for which ``terminal_set="auto"`` tries the polytope (its LPs
#: grow with nx: the quadrotor, nx = 12, spends the 5 s budget and finds none).
AUTO_POLYTOPE_MAX_NX = 8


@dataclass(frozen=True, eq=False)
class TerminalChoice:
    """Result of :func:`choose_terminal`.

    Attributes
    ----------
    kind : {"contraction", "ellipsoid", "polytope"}
        Which terminal constraint the OCP gets.
    terminal : TerminalSet
        The terminal cost, feedback and (for "contraction"/"ellipsoid") set.
    polytope : PolytopicTerminal or None
        The robust polytope's report when one was computed.
    polytope_set : HPolytope or None
        The terminal constraint when ``kind == "polytope"``.
    checks : dict
        ``robust_terminal`` (and ``terminal_decrease_polytope``), labelled.
    report : dict
        What was tried (the contraction terminal's numbers).
    """

    kind: str
    terminal: TerminalSet
    polytope: Any = None
    polytope_set: HPolytope | None = None
    checks: dict[str, Any] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)


def choose_terminal(plant: Plant, tr: TubeResult, Q: NDArray[np.float64],
                    R: NDArray[np.float64], N: int, *, tau: float, method: str,
                    level_options: dict[str, Any] | None, seed: int, certify: bool,
                    robust_alpha: bool, terminal_set: str, single_gain: bool,
                    terminal_radius: float = 1.0, known: TerminalSet | None = None,
                    polytope_seconds: float = 5.0) -> TerminalChoice:
    """The terminal ingredients for the tube ``tr`` (module docstring).

    Parameters
    ----------
    plant : Plant
    tr : TubeResult
        The design's tube and tightening.
    Q, R : ndarray
        Stage weights.
    N : int
    tau, method, level_options, seed, certify, robust_alpha, terminal_set
        As in :func:`lbnmpc.design.design`.
    single_gain : bool
        ``tube_gain="terminal"``: the remainder tube's gain is the terminal LQR gain
        (the paper's single K), reused.
    terminal_radius : float
        Where the contraction terminal set's radius lies (see :func:`lbnmpc.design`).
    known : TerminalSet, optional
        For ``tr.kind == "rpi"``: a terminal set of the same weights and gain whose
        decrease (ii) was verified up to its α (the paper-tube design's). When the RPI
        tube's condition-(i) level is at most that α, it is the level — (ii) holds on
        every sublevel set; when that α was set by (ii) itself, the level is the smaller
        of the two. The level search is skipped then (the decrease is still re-checked
        at the final α).
    polytope_seconds : float
        Time budget of the robust terminal polytope's search.

    Returns
    -------
    TerminalChoice
    """
    if terminal_set not in TERMINAL_SETS:
        raise ValueError(f"terminal_set must be one of {', '.join(TERMINAL_SETS)}, got "
                         f"{terminal_set!r}")
    tg = tr.tightening
    report: dict[str, Any] = {}
    ct: ContractionTerminal | None = None
    if tr.metric is not None and terminal_set != "polytope":
        m = tr.metric
        A, B = _linearization(plant)
        ct = contraction_terminal(A, B, m.P, tr.K_tube, m.rho, m.wbar, N, Q, R,
                                  plant.x_e, plant.u_e, tg.X[N], tg.U[N], tg.X[N - 1],
                                  tg.U[N - 1], tau=tau, hull_label=m.hull.label,
                                  radius=terminal_radius)
        report["contraction"] = ct.to_dict()
        if ct.holds:
            check = _check(True, ct.label + "; terminal set: the ellipsoid of the contraction "
                           "metric", ct.margin, terminal_set="contraction",
                           alpha=ct.terminal.alpha,
                           **{k: v for k, v in ct.to_dict().items()
                              if k not in ("holds", "label", "margin")})
            return TerminalChoice("contraction", ct.terminal,
                                  checks={"robust_terminal": check}, report=report)
    K_term = tr.K_tube if (tr.kind == "remainder" and single_gain and method == "lqr") \
        else None
    if known is not None and tr.kind == "rpi":
        try:
            a_i = float(constraint_level(known.P, known.K, X=tg.X[N], U=tg.U[N],
                                         x_e=plant.x_e, u_e=plant.u_e)[0])
        except ValueError:  # x_e on or outside a tightened facet: the search says so
            a_i = np.inf
        # (ii) holds on every sublevel set of the known one; where the known level was
        # set by (ii) itself (not by its tube's constraints), no larger level has it
        by_decrease = known.level is not None and known.level.binding == "decrease"
        if a_i <= known.alpha or by_decrease:
            term = replace(known, alpha=min(a_i, known.alpha),
                           settings={**known.settings, "alpha_from_known_level": known.alpha})
            return _rpi_terminal(plant, tr, term, seed, certify)
    try:
        term = design_terminal(plant, Q, R, X=tg.X[N], U=tg.U[N], K=K_term, tau=tau,
                               method=method, **(level_options or {"seed": seed}))
    except OutsideConstraintError as exc:
        # The sets handed over are the stage-N tightened ones: say so, with the user's
        # own bound and what the tube took off it, instead of "relax X".
        raise OutsideConstraintError(_outside_tightened_message(exc, plant, tg, N),
                                     exc.set, exc.facet, exc.facet_name,
                                     exc.margin) from exc
    if tr.kind == "rpi":
        return _rpi_terminal(plant, tr, term, seed, certify)
    # Lemma 1 for every w ∈ W: the robust terminal conditions (iii)-(iv). When only (ii)
    # on the larger level β = (sqrt α + ε)² fails, the level sqrt α − ε (where (ii) was
    # verified) may still meet them: shrink α to it only if that makes them hold.
    rob = robust_terminal(plant, term, tr.gaps[-1], tg.X[N - 1], tg.U[N - 1], seed=seed,
                          certify=certify)
    alpha_shrunk_from = None
    if not rob.holds and robust_alpha and rob.epsilon < np.sqrt(term.alpha):
        a_new = float((np.sqrt(term.alpha) - rob.epsilon) ** 2)
        if rob.alpha_needed <= a_new and rob.input_margin >= 0 and rob.state_margin >= 0:
            cand = replace(term, alpha=a_new,
                           settings={**term.settings, "alpha_robust_from": term.alpha})
            rob2 = robust_terminal(plant, cand, tr.gaps[-1], tg.X[N - 1], tg.U[N - 1],
                                   seed=seed, certify=certify)
            if rob2.holds:
                alpha_shrunk_from, term, rob = term.alpha, cand, rob2
    poly = None
    skipped = (terminal_set == "auto" and not rob.holds and plant.nx > AUTO_POLYTOPE_MAX_NX)
    if terminal_set == "polytope" or (terminal_set == "auto" and not rob.holds
                                      and not skipped):
        poly = robust_terminal_polytope(plant, term, tr.gaps[-1], tg.X[N], tg.X[N - 1],
                                        tg.U[N - 1], seed=seed,
                                        max_seconds=polytope_seconds)
    ellipsoid = dict(alpha=rob.alpha, alpha_needed=rob.alpha_needed, epsilon=rob.epsilon,
                     beta=rob.beta, sampled_worst=rob.sampled_worst,
                     input_margin=rob.input_margin, alpha_shrunk_from=alpha_shrunk_from)
    not_ct = "" if ct is None else f"; the terminal set of the contraction metric {ct.label}"
    checks: dict[str, Any] = {}
    if poly is not None and poly.holds:
        checks["robust_terminal"] = _check(
            True, f"{poly.label}; terminal set: the polytope"
            + ("" if rob.holds else f" (the ellipsoid {rob.label})") + not_ct, poly.margin,
            terminal_set="polytope", ellipsoid_label=rob.label, **ellipsoid)
        checks["terminal_decrease_polytope"] = _check(
            poly.decrease_holds, f"sampled ({poly.decrease_samples} hit-and-run points of "
            f"the terminal polytope)", -poly.decrease_worst)
        return TerminalChoice("polytope", term, poly, poly.polytope(), checks, report)
    why = ("" if poly is None and not skipped else
           f"; the robust terminal polytope not tried (nx = {plant.nx} > "
           f"{AUTO_POLYTOPE_MAX_NX}: pass terminal_set='polytope' to try it)"
           if poly is None else f"; no robust terminal polytope: {poly.label}")
    checks["robust_terminal"] = _check(rob.holds, rob.label + why + not_ct, rob.margin,
                                       terminal_set="ellipsoid", **ellipsoid)
    return TerminalChoice("ellipsoid", term, poly, None, checks, report)


def _rpi_terminal(plant: Plant, tr: TubeResult, term: TerminalSet, seed: int,
                  certify: bool) -> TerminalChoice:
    """Lemma 1's terminal step under the tube-MPC initial constraint (:mod:`lbnmpc.tube_rpi`):
    ``E`` robust invariant (exact) and Ω nominally invariant inside the tightened sets —
    (i) by the level's construction, invariance by the decrease (ii) at the final α."""
    from .terminal import certify_decrease, check_decrease

    rs = tr.rpi
    vrel = 1e-14 if term.level is None else float(term.level.settings.get("vtol", 1e-14))
    ok, worst, _ = check_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                  plant.x_e, plant.u_e, n_samples=20000, seed=seed + 5,
                                  vtol=vrel)
    dec_margin, dec_label = vrel * term.alpha - worst, "sampled (20000 points + NLP starts)"
    if certify:
        cert = certify_decrease(plant, term.P, term.K, term.Q, term.R, term.alpha,
                                term.x_e, term.u_e)
        if cert.certified:
            ok, dec_margin, dec_label = True, cert.margin, cert.label
    holds = bool(ok and rs.margin >= 0)
    label = (f"tube-MPC initial constraint (Mayne et al. 2005): E robust invariant (exact, "
             f"closed-form supports, {rs.set.n_generators} generators, k = {rs.steps}), so "
             f"Lemma 1's terminal step needs Ω nominally invariant in X ⊖ E, U ⊖ K_tube E: "
             f"(i) exact, (ii) {dec_label}")
    check = _check(holds, label, float(min(rs.margin, dec_margin)), terminal_set="ellipsoid",
                   alpha=term.alpha, alpha_needed=None, rpi_margin=rs.margin,
                   decrease_margin=float(dec_margin))
    return TerminalChoice("ellipsoid", term, None, None, {"robust_terminal": check},
                          {"rpi": rs.to_dict()})


def _linearization(plant: Plant) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    from .terminal import linearize

    return linearize(plant)


def _outside_tightened_message(exc: OutsideConstraintError, plant: Plant, tg: Tightening,
                               N: int) -> str:
    """The message of an equilibrium outside a stage-N tightened set, in the user's terms:
    the tightened set, the state or input by name, the original bound, the tube's
    offset and the knobs that move it."""
    i = exc.facet
    if exc.set == "X":
        S, offs, names, where, center = tg.X[N], tg.offsets_x[N], plant.state_names, \
            "x_e", plant.x_e
        tight, orig_name, kind = f"X ⊖ C_{N}", "X", "state"
    else:
        S, offs, names, where, center = tg.U[N], tg.offsets_u[N], plant.input_names, \
            "u_e", plant.u_e
        tight, orig_name, kind = f"U ⊖ K_tube C_{N}", "U", "input"
    H_i, h_i, off = S.H[i], float(S.h[i]), float(offs[i])
    nz = np.flatnonzero(H_i)
    if nz.size == 1:  # a bound on one coordinate: say its value, not the row's (-x for >=)
        j = int(nz[0])
        who, value = f"{kind} {names[j]}", f"{names[j]} = {float(center[j]):.6g}"
    else:
        who, value = f"{kind} row {i}", f"{float(H_i @ center):.6g}"
    pos = "outside" if exc.margin < 0 else "on the boundary of"
    return (f"{where} lies {pos} the tightened set {tight} (stage N = {N}) at {who}: the "
            f"original bound {orig_name} says {row_text(H_i, h_i + off, names)}, the tube "
            f"takes {off:.6g} off it, so {tight} requires {row_text(H_i, h_i, names)}, and "
            f"{where} gives {value} there (room {exc.margin:.6g}): no terminal set fits "
            f"(α = 0). Knobs that shrink the tube's offset: " + "; ".join(KNOBS)
            + f"; or move {where} away from that bound, or relax {orig_name}.")
