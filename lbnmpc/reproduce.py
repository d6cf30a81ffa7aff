"""Every experiment of the paper's Section 4, as figures plus a table of its claims."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import plotting
from .simulation import SimulationResult
from .spec import default_spec_path, design_from_spec, load_spec, simulate_from_spec
from .terminal import reference_decrease


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and whether our run supports it."""

    figure: str
    claim: str
    holds: bool
    evidence: str


def reproduce(out: str | Path, spec_path: str | Path | None = None, steps: int | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run the paper's experiments; write PNG figures, ``claims.md`` and ``summary.json``.

    Returns the summary (metrics per run, claims, timings).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_spec(spec_path or default_spec_path())
    t0 = time.perf_counter()
    design = design_from_spec(spec, progress=progress)
    design.save(out / "design.lbn")
    (out / "design.md").write_text(design.summary() + "\n")
    plotting.save(plotting.plot_tightened(design), out / "tightened_sets.png")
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
    # Fig. 8: stabilization to the origin, with the terminal region.
    plant = design.plant
    Tst = min(int(steps or spec["simulation"].get("steps", 1500)), 300)
    t = time.perf_counter()
    runs["stabilize"] = simulate_from_spec(design, "stabilize", steps=Tst,
                                           label="LBNMPC stabilization")
    say(f"[reproduce] {'stabilization':<24s} {time.perf_counter() - t:6.1f} s")

    R = runs
    figs = {
        "fig2_tracking.png": plotting.plot_tracking([R["nolearn"], R["lbnmpc"]],
                                                    "Fig. 2: tracking with/without learning"),
        "fig3_errors.png": plotting.plot_tracking([R["nolearn"], R["lbnmpc"]],
                                                  "Fig. 3: tracking errors", errors=True),
        "fig4_estimates.png": plotting.plot_estimates([R["lbnmpc"]], plant.theta_names,
                                                      "Fig. 4: estimates of p5, p7"),
        "fig5_inputs.png": plotting.plot_inputs([R["lbnmpc"]], 5.0, "Fig. 5: inputs"),
        "fig6_cost.png": plotting.plot_cost([R["lbnmpc"]], "Fig. 6: optimal cost"),
        "fig7_noise.png": plotting.plot_tracking([R["noise1"], R["noise3"]],
                                                 "Fig. 7: velocity noise", errors=True),
        "fig8_stabilization.png": plotting.plot_terminal_region(
            design, R["stabilize"], (0, 2), "Fig. 8: stabilization and Ω (q1, q3)"),
        "fig9_comparison.png": plotting.plot_tracking([R["lbnmpc"], R["ampc"], R["nmpc"]],
                                                      "Fig. 9: LBNMPC vs AMPC vs NMPC",
                                                      errors=True),
        "fig10_cost.png": plotting.plot_cost([R["lbnmpc"], R["ampc"], R["nmpc"]],
                                             "Fig. 10: realized stage cost", optimal=False),
    }
    for name, fig in figs.items():
        plotting.save(fig, out / name)
    metrics = {k: r.metrics() for k, r in R.items()}
    claims = _claims(design, R, metrics)
    summary = {
        "design_seconds": t_design,
        "total_seconds": time.perf_counter() - t0,
        "design": {"alpha": design.alpha, "W_halfwidths": design.W.radius.tolist(),
                   "checks": design.diagnostics.get("checks", {})},
        "metrics": metrics,
        "claims": [c.__dict__ for c in claims],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    (out / "claims.md").write_text(claims_markdown(claims, metrics))
    say(claims_markdown(claims, metrics))
    return summary


def _after(r: SimulationResult, frac: float = 0.5) -> np.ndarray:
    k = int(frac * r.n_steps)
    return r.x[k:r.n_steps] - r.x_ref[k:r.n_steps]


def _claims(design, R: dict[str, SimulationResult], m: dict[str, dict[str, Any]]
            ) -> list[Claim]:
    cost = {k: v["total_cost"] for k, v in m.items()}
    late = {k: float(np.sqrt(np.mean(_after(r) ** 2))) for k, r in R.items()}
    th = R["lbnmpc"].theta_hat
    err = np.abs(th[-1] - R["lbnmpc"].theta_true) / np.abs(R["lbnmpc"].theta_true)
    err_half = np.abs(th[len(th) // 2] - R["lbnmpc"].theta_true) / np.abs(
        R["lbnmpc"].theta_true)
    err0 = np.abs(th[0] - R["lbnmpc"].theta_true) / np.abs(R["lbnmpc"].theta_true)
    st = R["stabilize"]
    V = np.einsum("ki,ij,kj->k", st.x - design.plant.x_e, design.P, st.x - design.plant.x_e)
    J = st.optimal_cost[np.isfinite(st.optimal_cost)]
    pos_rmse = {k: float(np.sqrt(np.mean(_after(R[k])[:, :2] ** 2)))
                for k in ("lbnmpc", "noise1", "noise3")}
    c = []
    c.append(Claim("Figs. 2-3", "Learning improves tracking: LBNMPC with learning has a lower "
                   "cost than without", cost["lbnmpc"] < cost["nolearn"],
                   f"total cost {cost['lbnmpc']:.6g} vs {cost['nolearn']:.6g} "
                   f"({100 * (cost['lbnmpc'] / cost['nolearn'] - 1):+.2f} %)"))
    c.append(Claim("Fig. 4", "The estimates of p5, p7 converge to the true values (we ask: "
                   "within 1 % by the end of the run)", bool(np.all(err < 0.01)),
                   f"relative errors {np.round(err0, 4).tolist()} at the start, "
                   f"{np.round(err_half, 4).tolist()} half-way, {np.round(err, 4).tolist()} "
                   "at the end"))
    c.append(Claim("Fig. 5", "The inputs satisfy |u| <= 5", m["lbnmpc"]["input_violations"] == 0,
                   f"{m['lbnmpc']['input_violations']} violations, smallest margin "
                   f"{m['lbnmpc']['min_input_margin']:.3g}"))
    Jt = R["lbnmpc"].optimal_cost
    decreasing = float(np.mean(np.diff(Jt[np.isfinite(Jt)]) <= 0))
    c.append(Claim("Fig. 6", "The optimal cost decreases and converges to (near) zero",
                   bool(Jt[-1] < 1e-2 * Jt[0]),
                   f"V_N from {R['lbnmpc'].optimal_cost[0]:.4g} to "
                   f"{R['lbnmpc'].optimal_cost[-1]:.4g}; it decreases in {100 * decreasing:.0f} % "
                   "of the steps (a moving reference: V_N is not a Lyapunov function here)"))
    c.append(Claim("Fig. 7", "Position tracking stays good under velocity noise "
                   "σ = 1e-3 and 3e-3", bool(max(pos_rmse["noise1"], pos_rmse["noise3"])
                                            < 2 * pos_rmse["lbnmpc"] + 5e-3),
                   f"position RMSE over the second half: noise-free {pos_rmse['lbnmpc']:.2e}, "
                   f"1e-3: {pos_rmse['noise1']:.2e}, 3e-3: {pos_rmse['noise3']:.2e}"))
    entered = bool(np.any(V <= design.alpha))
    c.append(Claim("Fig. 8", "Stabilization: the state enters Ω and converges to the origin",
                   entered and bool(V[-1] < 1e-2 * V[0]),
                   f"V_f/α from {V[0] / design.alpha:.3g} to {V[-1] / design.alpha:.3g}; "
                   f"optimal cost monotone: {bool(np.all(np.diff(J) <= 1e-6 * J[0]))}"))
    c.append(Claim("Fig. 9", "NMPC tracks worse than LBNMPC and AMPC",
                   late["nmpc"] > max(late["lbnmpc"], late["ampc"]),
                   f"RMSE over the second half: LBNMPC {late['lbnmpc']:.3e}, AMPC "
                   f"{late['ampc']:.3e}, NMPC {late['nmpc']:.3e}"))
    c.append(Claim("Fig. 10", "LBNMPC has a lower cost than AMPC and NMPC",
                   cost["lbnmpc"] < min(cost["ampc"], cost["nmpc"]),
                   f"total cost LBNMPC {cost['lbnmpc']:.6g}, AMPC {cost['ampc']:.6g}, NMPC "
                   f"{cost['nmpc']:.6g}"))
    ml = m["lbnmpc"]
    c.append(Claim("(ours)", "LBNMPC keeps the true state in X and the input in U, with the "
                   "guarantee's premise (model error in W, state in W's region) checked",
                   ml["state_violations"] == 0 and ml["input_violations"] == 0
                   and ml["model_error_outside_W"] == 0 and ml["steps_outside_W_region"] == 0,
                   f"state violations {ml['state_violations']}, smallest state margin "
                   f"{ml['min_state_margin']:.3g}; model errors outside W "
                   f"{ml['model_error_outside_W']}, steps outside W's region "
                   f"{ml['steps_outside_W_region']}"))
    c.append(Claim("(ours)", "AMPC (constraints on the learned model) violates X",
                   m["ampc"]["state_violations"] > 0,
                   f"AMPC state violations {m['ampc']['state_violations']}, smallest margin "
                   f"{m['ampc']['min_state_margin']:.3g}"))
    rob = design.diagnostics.get("checks", {}).get("robust_terminal")
    if isinstance(rob, dict):
        c.append(Claim("(ours)", "Lemma 1's terminal step holds for every model error in W "
                       "(robust terminal conditions (iii)-(iv))", bool(rob["holds"]),
                       f"{rob['label']}"))
    trk = R["lbnmpc"]
    ref = reference_decrease(design.plant, design.terminal, trk.x_ref, trk.u_ref,
                             n_samples=200)
    c.append(Claim("(ours)", "The tracking terminal set (Ω translated to x_r(k)) satisfies "
                   "the decrease condition (ii) along the reference at every step",
                   ref["first_failure"] is None,
                   f"holds at {100 * ref['fraction']:.1f} % of {ref['steps']} steps "
                   f"({ref['label']}); first failure at step {ref['first_failure']}; a "
                   "heuristic either way: the proof covers a fixed equilibrium"))
    c.append(Claim("(ours)", "The hard terminal constraint is feasible from the first step",
                   m["lbnmpc"]["first_hard_feasible_step"] == 0,
                   f"hard problem feasible from step {m['lbnmpc']['first_hard_feasible_step']} "
                   f"(soft terminal slack before that, max {m['lbnmpc']['max_slack']:.3g})"))
    return c


def claims_markdown(claims: list[Claim], metrics: dict[str, dict[str, Any]]) -> str:
    """The claims table and a metrics table, in markdown."""
    lines = ["| figure | claim of the paper | holds in our run | evidence |",
             "|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c.figure} | {c.claim} | {'yes' if c.holds else '**no**'} | "
                     f"{c.evidence} |")
    lines += ["", "| run | total cost | state viol. | input viol. | fallbacks | "
              "hard-feasible from | median solve [ms] |", "|---|---|---|---|---|---|---|"]
    for v in metrics.values():
        lines.append(f"| {v['label']} | {v['total_cost']:.6g} | {v['state_violations']} | "
                     f"{v['input_violations']} | {v['fallbacks']} | "
                     f"{v['first_hard_feasible_step']} | {v['solve_time_median_ms']:.2f} |")
    return "\n".join(lines) + "\n"
