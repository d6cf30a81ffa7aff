"""Every experiment of the paper's Section 4, as figures plus a table of its claims."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import plotting
from ._atomic import atomic_dir, atomic_path, check_output_dir, write_text
from .plant_factory import SpecError
from .reference import PAPER_REFERENCE_PLANTS, paper_reference_problem
from .simulation import SimulationResult
from .spec import (
    default_spec_path,
    design_from_spec,
    load_spec,
    plant_from_spec,
    simulate_from_spec,
)
from .terminal import reference_decrease

#: The transient: the first 2 s of a run (the paper's x0 is far from the reference; the
#: short horizon needs about that long to reach it, see the feasibility map).
TRANSIENT_S = 2.0


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, the criterion we judge it by, and the verdict.

    Attributes
    ----------
    figure : str
        The paper's figure (or "(ours)" for a claim we add).
    claim : str
        The paper's statement.
    criterion : str
        Our test, with its threshold and why that threshold — fixed in the code before
        the run.
    steps : str
        The samples evaluated (e.g. "k = 200..2999, steady state").
    value : str
        The measured value(s).
    holds : bool or None
        The verdict; None when the run is too short to judge ("not evaluated").
    """

    figure: str
    claim: str
    criterion: str
    steps: str
    value: str
    holds: bool | None

    @property
    def verdict(self) -> str:
        """``"yes"``, ``"**no**"`` or ``"not evaluated"``."""
        return "not evaluated" if self.holds is None else ("yes" if self.holds else "**no**")


def reproduce(out: str | Path, spec_path: str | Path | None = None, steps: int | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run the paper's experiments; write PNG figures, ``claims.md`` and ``summary.json``.

    Parameters
    ----------
    out : str or Path
        Output folder (created if missing).
    spec_path : str or Path, optional
        The spec; default the built-in ``two_link.toml``.
    steps : int, optional
        Samples per tracking run (>= 1); default the spec's ``simulation.steps``.
    progress : bool
        Print a line per stage.

    Returns
    -------
    dict
        The summary (metrics per run, claims, timings).

    Raises
    ------
    ValueError
        When ``steps`` is not an integer >= 1 (checked before anything is computed or
        written).
    OutputPathError
        When ``out`` cannot be a writable folder (checked before any work).
    SpecError
        When the spec is refused, or its plant is not the paper's manipulator (or X does
        not hold the paper's reference).

    Notes
    -----
    Every file is written to a temporary folder next to ``out`` and moved into ``out``
    at the end (:func:`lbnmpc._atomic.atomic_dir`), so an interrupted run (Ctrl-C)
    leaves ``out`` as it was: no figures of one run beside the claims of another.
    """
    if steps is not None and (isinstance(steps, bool)
                              or not isinstance(steps, int | np.integer) or steps < 1):
        raise ValueError(f"steps must be an integer >= 1 (samples per run), got {steps!r}")
    out = check_output_dir(out)
    spec = load_spec(spec_path or default_spec_path())
    _check_paper_spec(spec)
    # Everything goes to a temporary folder next to ``out``, moved in at the end: an
    # interrupted run leaves ``out`` as it was (no figures without their claims).
    with atomic_dir(out) as tmp:
        return _experiments(tmp, spec, steps, progress)


def _experiments(out: Path, spec: dict[str, Any], steps: int | None,
                 progress: bool) -> dict[str, Any]:
    """The body of :func:`reproduce`, writing into the (temporary) folder ``out``."""
    t0 = time.perf_counter()
    design = design_from_spec(spec, progress=progress)
    design.save(out / "design.lbn")
    write_text(out / "design.md", design.summary() + "\n")
    _save_figure(plotting.plot_tightened(design, title="Tightened state sets and tube "
                                         "sections"), out / "tightened_sets.png")
    t_design = time.perf_counter() - t0
    say = print if progress else (lambda *a, **k: None)
    runs: dict[str, SimulationResult] = {}
    plan = [
        ("lbnmpc", dict(label="LBNMPC (learning)")),
        ("nolearn", dict(label="LBNMPC (no learning)", learning=False)),
        ("noise1", dict(label="LBNMPC, noise 1e-3", noise=1e-3)),
        ("noise3", dict(label="LBNMPC, noise 3e-3", noise=3e-3)),
        ("ampc", dict(label="AMPC", variant="ampc")),
        ("nmpc", dict(label="NMPC", variant="nmpc")),
    ]
    for key, kw in plan:
        t = time.perf_counter()
        runs[key] = simulate_from_spec(design, "tracking", steps=steps, progress=progress,
                                       **kw)
        say(f"[reproduce] {kw['label']:<24s} {time.perf_counter() - t:6.1f} s")
    # Fig. 8: stabilization to the origin from the paper's x0, with the same soft-terminal
    # rule as tracking (the hard terminal constraint is infeasible from there with N = 7).
    plant = design.plant
    Tst = min(int(steps or spec["simulation"].get("steps", 1500)), 300)
    t = time.perf_counter()
    runs["stabilize"] = _stabilize(design, spec, Tst)
    say(f"[reproduce] {'stabilization':<24s} {time.perf_counter() - t:6.1f} s")

    R = runs
    # The zoom and the cost after the transient, for a run that outlasts it (a short test
    # run has no steady state to show).
    after = TRANSIENT_S if R["lbnmpc"].t[-1] > TRANSIENT_S else None
    figs = {
        "fig2_tracking.png": plotting.plot_tracking(
            [R["nolearn"], R["lbnmpc"]], "Fig. 2: tracking with/without learning", plant=plant,
            cost_after=after),
        "fig3_errors.png": plotting.plot_tracking(
            [R["nolearn"], R["lbnmpc"]], "Fig. 3: tracking errors", errors=True, plant=plant,
            zoom_after=after),
        "fig4_estimates.png": plotting.plot_estimates(
            [R["lbnmpc"]], title="Fig. 4: estimates of p5, p7", plant=plant),
        "fig5_inputs.png": plotting.plot_inputs([R["lbnmpc"]], title="Fig. 5: inputs",
                                                plant=plant),
        "fig6_cost.png": plotting.plot_cost([R["lbnmpc"]], "Fig. 6: optimal cost",
                                            plant=plant),
        "fig7_noise.png": plotting.plot_tracking(
            [R["noise1"], R["noise3"]], "Fig. 7: tracking errors under velocity noise",
            errors=True, plant=plant, baseline=R["lbnmpc"], zoom_after=after),
        "fig8_stabilization.png": plotting.plot_terminal_region(
            design, R["stabilize"], (0, 2),
            "Fig. 8: stabilization from the paper's x0 and Ω (q1, q̇1)"),
        "fig9_comparison.png": plotting.plot_tracking(
            [R["lbnmpc"], R["ampc"], R["nmpc"]], "Fig. 9: LBNMPC vs AMPC vs NMPC",
            errors=True, plant=plant, zoom_after=after),
        "fig10_cost.png": plotting.plot_cost(
            [R["lbnmpc"], R["ampc"], R["nmpc"]], "Fig. 10: realized stage cost",
            optimal=False, plant=plant),
    }
    for name, fig in figs.items():
        _save_figure(fig, out / name)
    metrics = {k: r.metrics() for k, r in R.items()}
    claims = _claims(design, R, metrics)
    summary = {
        "design_seconds": t_design,
        "total_seconds": time.perf_counter() - t0,
        "design": {"alpha": design.alpha, "W_halfwidths": design.W.radius.tolist(),
                   "remainder_halfwidths": (None if design.remainder is None
                                            else design.remainder.radius.tolist()),
                   "binding": None if design.terminal.level is None
                   else design.terminal.level.binding,
                   "binding_facet": None if design.terminal.level is None
                   else design.terminal.level.binding_facet,
                   "tau": design.terminal.tau,
                   "checks": design.diagnostics.get("checks", {})},
        "metrics": metrics,
        "claims": [dict(c.__dict__, verdict=c.verdict) for c in claims],
    }
    write_text(out / "summary.json", json.dumps(summary, indent=2, default=float))
    write_text(out / "claims.md", claims_markdown(claims, metrics))
    say(claims_markdown(claims, metrics))
    return summary


def _check_paper_spec(spec: dict[str, Any]) -> None:
    """Refuse a spec the paper's experiments (:func:`reproduce`) do not
    apply to: its plant must be a built-in one of
    :data:`lbnmpc.reference.PAPER_REFERENCE_PLANTS` whose X holds the reference.

    Raises
    ------
    SpecError
        Naming ``plant.name`` (or ``plant.factory``) and the reason.
    """
    name = spec["plant"].get("name")
    want = ", ".join(sorted(PAPER_REFERENCE_PLANTS))
    if name not in PAPER_REFERENCE_PLANTS:
        what = (f"plant.name = {name!r}" if name is not None else
                f"plant.factory = {spec['plant'].get('factory')!r}")
        raise SpecError(f"{what}: the paper's experiments and claims (Section 4) are about "
                        f"the two-link manipulator; use a spec with [plant] name = "
                        f"{want!r} (the default spec, or examples/two_link.toml)")
    problem = paper_reference_problem(plant_from_spec(spec))
    if problem is not None:
        raise SpecError(f"plant: {problem}; the paper's experiments track it (widen "
                        f"plant.position_limit / plant.velocity_limit)")


def _save_figure(fig, path: Path) -> None:
    """:func:`lbnmpc.plotting.save` to a temporary name, then moved onto ``path``."""
    with atomic_path(path) as tmp:
        plotting.save(fig, tmp)


def _stabilize(design, spec: dict[str, Any], T: int) -> SimulationResult:
    """Stabilization to x_e from the paper's x0 (the spec's ``x0``), soft terminal as in
    tracking, without an estimator."""
    sim = spec.get("simulation", {})
    return simulate_from_spec(design, "stabilize", steps=T, learning=False,
                              x0=sim.get("x0", design.plant.x_e),
                              soft=sim.get("soft", "terminal"), label="LBNMPC stabilization")


def _rmse(r: SimulationResult, a: int, b: int, cols=slice(None)) -> float:
    e = (r.x[a:b] - r.x_ref[a:b])[:, cols]
    return float(np.sqrt(np.mean(e ** 2)))


def _claims(design, R: dict[str, SimulationResult], m: dict[str, dict[str, Any]]
            ) -> list[Claim]:
    """The claims table. Every criterion and threshold is fixed here, before any run;
    a run too short for a criterion gives "not evaluated"."""
    trk = R["lbnmpc"]
    T = trk.n_steps
    Ts = float(design.plant.Ts or 1.0)
    k1 = int(round(TRANSIENT_S / Ts))  # end of the transient
    # A claim about the transient needs the whole transient; one about the steady state
    # needs at least as many samples after it.
    has_tr, has_ss = T >= k1, T >= 2 * k1
    tr, ss = f"k = 0..{k1 - 1} (transient, first {TRANSIENT_S:g} s)", \
        f"k = {k1}..{T - 1} (steady state, after {TRANSIENT_S:g} s)"

    def cost(r, a, b):
        return float(np.sum(r.stage_cost[a:b]))

    c: list[Claim] = []

    def add(fig, claim, criterion, steps, value, holds, ok, need=None):
        if not ok:
            need = need or (2 * k1 if "steady" in steps else k1)
            steps = f"needs >= {need} samples; the run has {T}"
        c.append(Claim(fig, claim, criterion, steps, value if ok else "—",
                       bool(holds) if ok else None))

    # Figs. 2-3: learning improves tracking (cost), transient and steady state apart.
    imp = "LBNMPC with learning has at least 1 % lower realized cost Σ ℓ than without " \
          "(1 %: well above solver tolerance, a difference a user would notice)"
    for steps, a, b, ok in ((tr, 0, k1, has_tr), (ss, k1, T, has_ss)):
        cl, cn = (cost(trk, a, b), cost(R["nolearn"], a, b)) if ok else (1.0, 1.0)
        add("Figs. 2-3", "Learning improves tracking", imp, steps,
            f"{cl:.6g} vs {cn:.6g} ({100 * (cl / cn - 1):+.2f} %)", cl <= 0.99 * cn, ok)
    # Fig. 4: estimates converge.
    th, tt = trk.theta_hat, trk.theta_true
    ok4 = T >= 10 * k1
    if ok4:
        rel = np.abs(th - tt) / np.abs(tt)
        val4 = (f"relative errors {np.round(rel[0], 4).tolist()} at k = 0, "
                f"{np.round(rel[1], 4).tolist()} at k = 1, {np.round(rel[T // 2], 4).tolist()} "
                f"half-way, {np.round(rel[-1], 4).tolist()} at the end")
        hold4 = bool(np.all(rel[-1] < 0.01))
    else:
        val4, hold4 = "", False
    add("Fig. 4", "The estimates of p5, p7 converge to the true values",
        "both relative errors below 1 % at the end of the run (needs >= 20 s: the paper "
        "shows 30 s)", f"k = 0..{T - 1}", val4, hold4, ok4, need=10 * k1)
    # Fig. 5: inputs within bounds.
    ml = m["lbnmpc"]
    add("Fig. 5", "The inputs satisfy |u| <= 5",
        "no input sample outside U (exact check on every sample; needs the transient)",
        f"k = 0..{T - 1}", f"{ml['input_violations']} violations, smallest margin "
        f"{ml['min_input_margin']:.3g}", ml["input_violations"] == 0, has_tr)
    # Fig. 6: the optimal cost decreases (transient) and converges to near zero (steady).
    J = trk.optimal_cost
    N = design.N
    near0 = float(N * np.trace(design.Q) * 1e-6)
    if has_ss:
        J0 = float(J[0])
        Jtr_end = float(J[k1 - 1])
        Jss = J[k1:][np.isfinite(J[k1:])]
        val6a = f"V_N from {J0:.4g} to {Jtr_end:.4g}"
        val6b = (f"V_N between {Jss.min():.3g} and {Jss.max():.3g}; it decreases in "
                 f"{100 * np.mean(np.diff(Jss) <= 0):.0f} % of the steps")
    else:
        J0 = Jtr_end = 0.0
        Jss = np.zeros(1)
        val6a = val6b = ""
    add("Fig. 6", "The optimal cost decreases",
        "V_N at the end of the transient at most 1 % of V_N(0)", tr, val6a,
        Jtr_end <= 0.01 * J0, has_ss)
    add("Fig. 6", "The optimal cost converges to (near) zero",
        f"max V_N over the steady state at most {near0:.3g} = the cost of a 1 mrad error "
        f"in every state over the horizon (N · tr Q · 1e-6)", ss, val6b,
        float(Jss.max()) <= near0, has_ss)
    # Fig. 7: position tracking under velocity noise, and what the estimates do.
    if has_ss:
        pr = {k: _rmse(R[k], k1, T, slice(0, 2)) for k in ("lbnmpc", "noise1", "noise3")}
        val7 = (f"position RMSE: noise-free {pr['lbnmpc']:.2e}, σ = 1e-3: "
                f"{pr['noise1']:.2e}, σ = 3e-3: {pr['noise3']:.2e}")
        hold7 = max(pr["noise1"], pr["noise3"]) <= 2 * pr["lbnmpc"]
        val7b, hold7b = _estimates_under_noise(R, tt)
    else:
        val7 = val7b = ""
        hold7 = hold7b = False
    add("Fig. 7", "Position tracking stays good under velocity noise σ = 1e-3, 3e-3",
        "position RMSE with noise at most 2x the noise-free RMSE (a factor 2: 'stays good' "
        "but not 'unchanged')", ss, val7, hold7, has_ss)
    add("(ours)", "The estimates stay near the true values under velocity noise",
        "relative errors below 10 % at the end at every noise level of Fig. 7 (σ = 1e-3 "
        "and σ = 3e-3)", ss, val7b, hold7b, has_ss)
    # Fig. 8: stabilization from the paper's x0 with the soft terminal rule.
    st = R["stabilize"]
    ms = m["stabilize"]
    kf = st.first_hard_feasible_step()
    V = np.einsum("ki,ij,kj->k", st.x - design.plant.x_e, design.P, st.x - design.plant.x_e)
    ok8 = st.n_steps >= 100
    if ok8 and kf is not None:
        Jst = st.optimal_cost[kf:]
        mono = bool(np.all(np.diff(Jst) <= 1e-6 * max(float(Jst[0]), 1e-12)))
        val8 = (f"hard problem feasible from k = {kf} ({kf * Ts:.2f} s); from there V_N "
                f"monotone: {mono}; V_f/α from {V[0] / design.alpha:.3g} to "
                f"{V[-1] / design.alpha:.3g}; {ms['state_violations']} state violations")
        hold8 = mono and V[-1] <= design.alpha and ms["state_violations"] == 0
    else:
        val8 = f"never hard-feasible in {st.n_steps} steps" if ok8 else ""
        hold8 = False
    add("Fig. 8", "Stabilization: the state enters Ω, converges to the origin, and the "
        "optimal cost decreases (Theorem 1)",
        "from the paper's x0, soft terminal as in tracking: no state violation, the state "
        "ends inside Ω, and from the first hard-feasible step on V_N never increases "
        "(relative tolerance 1e-6: solver accuracy)", f"k = 0..{st.n_steps - 1}", val8,
        hold8, ok8, need=100)
    # Fig. 9: NMPC tracks worse than LBNMPC and AMPC (steady state).
    if has_ss:
        late = {k: _rmse(R[k], k1, T) for k in ("lbnmpc", "ampc", "nmpc")}
        val9 = (f"RMSE LBNMPC {late['lbnmpc']:.3e}, AMPC {late['ampc']:.3e}, NMPC "
                f"{late['nmpc']:.3e}")
        hold9 = late["nmpc"] >= 1.1 * max(late["lbnmpc"], late["ampc"])
    else:
        val9, hold9 = "", False
    add("Fig. 9", "NMPC tracks worse than LBNMPC and AMPC",
        "NMPC's tracking RMSE at least 10 % above both (10 %: beyond run-to-run noise)",
        ss, val9, hold9, has_ss)
    # Fig. 10: LBNMPC cheaper than AMPC and NMPC, transient and steady state apart.
    for steps, a, b, ok in ((tr, 0, k1, has_tr), (ss, k1, T, has_ss)):
        if ok:
            cs = {k: cost(R[k], a, b) for k in ("lbnmpc", "ampc", "nmpc")}
            val10 = (f"LBNMPC {cs['lbnmpc']:.6g}, AMPC {cs['ampc']:.6g}, NMPC "
                     f"{cs['nmpc']:.6g}")
            hold10 = cs["lbnmpc"] <= 0.99 * min(cs["ampc"], cs["nmpc"])
        else:
            val10, hold10 = "", False
        add("Fig. 10", "LBNMPC has a lower cost than AMPC and NMPC",
            "LBNMPC's realized cost at least 1 % below both", steps, val10, hold10, ok)
    # Ours: the guarantee and its premises, AMPC's violations, feasibility, terminal set.
    add("(ours)", "LBNMPC keeps the true state in X and the input in U",
        "no state or input sample outside X, U; the premises (model error in W, state in "
        "W's region) counted on every step", f"k = 0..{T - 1}",
        f"state violations {ml['state_violations']}, smallest state margin "
        f"{ml['min_state_margin']:.3g}; model errors outside W "
        f"{ml['model_error_outside_W']}, steps outside W's region "
        f"{ml['steps_outside_W_region']}, steps without the guarantee "
        f"{ml.get('steps_without_guarantee', 0)}",
        ml["state_violations"] == 0 and ml["input_violations"] == 0
        and ml["model_error_outside_W"] == 0 and ml["steps_outside_W_region"] == 0, has_tr)
    add("(ours)", "AMPC (constraints on the learned model) violates X",
        "at least one state sample of AMPC outside X", f"k = 0..{T - 1}",
        f"AMPC state violations {m['ampc']['state_violations']}, smallest margin "
        f"{m['ampc']['min_state_margin']:.3g}", m["ampc"]["state_violations"] > 0, has_tr)
    add("(ours)", "The hard terminal constraint is feasible from the first step",
        "no terminal slack at any step", f"k = 0..{T - 1}",
        f"hard problem feasible from step {ml['first_hard_feasible_step']} (soft terminal "
        f"slack before that, max {ml['max_slack']:.3g})",
        ml["first_hard_feasible_step"] == 0, has_tr)
    rob = design.diagnostics.get("checks", {}).get("robust_terminal")
    if isinstance(rob, dict):
        add("(ours)", "Lemma 1's terminal step holds for every model error in W",
            "the robust terminal conditions (iii)-(iv) of lbnmpc.terminal.robust (a "
            "property of the design, judged with the run's claims)", "design",
            rob["label"], rob["holds"], has_tr)
    ok_ref = has_tr
    if ok_ref:
        ref = reference_decrease(design.plant, design.terminal, trk.x_ref, trk.u_ref,
                                 n_samples=200)
        val_ref = (f"holds at {100 * ref['fraction']:.1f} % of {ref['steps']} steps "
                   f"({ref['label']}); worst value {ref['worst']:.3g} α")
    else:
        ref, val_ref = {"first_failure": 0}, ""
    add("(ours)", "The tracking terminal set (Ω translated to x_r(k)) satisfies (ii) along "
        "the reference", "(ii) with κ_f(x, k) = u_r(k) + K (x − x_r(k)) at every reference "
        "sample (a heuristic either way: the proof covers a fixed equilibrium)",
        f"k = 0..{T - 1}", val_ref, ref["first_failure"] is None, ok_ref)
    return c


#: The noisy runs of Fig. 7 and their σ: the estimates claim is judged at each.
NOISE_RUNS = (("noise1", "1e-3"), ("noise3", "3e-3"))


def _estimates_under_noise(R: dict[str, SimulationResult], theta_true: np.ndarray
                           ) -> tuple[str, bool]:
    """``(value, holds)``: every noisy run of :data:`NOISE_RUNS` ends with all relative
    estimation errors below 10 %."""
    parts, holds = [], True
    for key, sigma in NOISE_RUNS:
        th = R[key].theta_hat[-1]
        rel = np.abs(th - theta_true) / np.abs(theta_true)
        holds = holds and bool(np.all(rel < 0.1))
        parts.append(f"σ = {sigma}: θ̂ = {np.round(th, 3).tolist()}, relative errors "
                     f"{np.round(rel, 3).tolist()}")
    return (f"at the end, {'; '.join(parts)} (true {np.round(theta_true, 3).tolist()})",
            holds)


def claims_markdown(claims: list[Claim], metrics: dict[str, dict[str, Any]]) -> str:
    """The claims table (claim, criterion, steps, value, verdict) and a metrics table."""
    lines = ["| figure | claim of the paper | our criterion | steps | measured | holds |",
             "|---|---|---|---|---|---|"]
    for c in claims:
        cells = (c.figure, c.claim, c.criterion, c.steps, c.value, c.verdict)
        lines.append("| " + " | ".join(plotting.md_escape(v) for v in cells) + " |")
    lines += ["", "| run | total cost | state viol. | input viol. | fallbacks | "
              "hard-feasible from | median solve [ms] |", "|---|---|---|---|---|---|---|"]
    for v in metrics.values():
        lines.append(f"| {plotting.md_escape(v['label'])} | {v['total_cost']:.6g} | "
                     f"{v['state_violations']} | {v['input_violations']} | {v['fallbacks']} | "
                     f"{v['first_hard_feasible_step']} | {v['solve_time_median_ms']:.2f} |")
    return "\n".join(lines) + "\n"
