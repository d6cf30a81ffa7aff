"""A campaign in which the constraints bind: the tube, not luck, keeps the state in X.

Run: ``python examples/campaign_binding.py [--runs 1000] [--mutated-runs 200] [--jobs 2]
[--out campaign_binding] [--results docs/results/campaign_binding.json]``.

The plant is the large-angle pendulum (:func:`lbnmpc.plants.pendulum` with |q| <= 1.5 rad,
|q̇| <= 3 rad/s, θ ∈ [0.1, 0.6]), designed with the defaults (``Q = I``, ``R = 0.1``,
``N = 10``, ``R_tube = 1``; W and the remainder R over all of X). The reference
(:func:`lbnmpc.plants.boundary_reference`) swings beyond X in both angle and rate, so the
plan sits on the tightened bounds at every swing. Each run draws θ uniformly in Θ and
``x0`` in ``±(0.3, 0.5)`` around the origin, then the disturbance is *adversarial*: every
step the total model error is the vertex of W that pushes the state towards its nearest
facet of X (:func:`lbnmpc.simulation.adversarial_disturbance`) — the worst case inside
the guarantee's premise. 150 samples (7.5 s) per run, LBNMPC with the concurrent-learning
estimator, ``sqp`` solver, soft terminal constraint (X and U hard).

Criteria, fixed before the run: the guarantee holds if no run leaves X or U; the scenario
binds if the smallest state margin of at least half of the runs is below 0.01. As a
mutation check, the same scenario on a design whose W is 10 % too small (disturbances
still from the true W) must violate X in some run.

Writes the campaign folder (``runs.jsonl``, ``summary.md``, histograms) and the numbers the
README quotes to ``--results`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
import warnings
from pathlib import Path

import numpy as np

from lbnmpc.campaign import campaign
from lbnmpc.design import design
from lbnmpc.design_options import TubeOptions, VerifyOptions, WOptions
from lbnmpc.mpc import LBNMPC, GuaranteeLostWarning
from lbnmpc.plants import boundary_reference, pendulum
from lbnmpc.sets import Box
from lbnmpc.simulation import adversarial_disturbance, simulate

STEPS = 150
SPREAD = (0.3, 0.5)
BINDING = 0.01


def make_design(W: Box | None = None):
    """The scenario's plant and design (``W`` to override the model-error bound)."""
    plant = pendulum(angle_limit=1.5)
    w = WOptions() if W is None else WOptions(bound=W, region_x=(plant.X.lb, plant.X.ub))
    return plant, design(plant, np.eye(2), 0.1, 10, W=w, tube=TubeOptions(R_tube=1.0),
                         verification=VerifyOptions(samples=5000))


def mutated_runs(d_true, n: int, seed: int = 1) -> dict:
    """Closed loops on a design with W shrunk by 10 %, disturbed from the true W."""
    plant = d_true.plant
    Wt = d_true.W
    _, dm = make_design(Box(0.9 * Wt.lb, 0.9 * Wt.ub))
    ref = boundary_reference(plant, STEPS, dm.N)
    ctrl = LBNMPC(dm, solver="sqp", reference=ref, soft="terminal")
    rng = np.random.default_rng(seed)
    viol, margins = 0, []
    for _ in range(n):
        th = rng.uniform(plant.theta_box.lb, plant.theta_box.ub)
        x0 = ref.x[0] + rng.uniform(-np.asarray(SPREAD), SPREAD)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuaranteeLostWarning)
            r = simulate(ctrl, x0, STEPS, plant=plant.replace(theta_true=th),
                         disturbance=adversarial_disturbance(d_true, theta=th))
        m = r.metrics()
        viol += int(m["state_violations"] > 0)
        margins.append(m["min_state_margin"])
    return {"runs": n, "runs_with_state_violation": viol,
            "min_state_margin": float(np.min(margins))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--mutated-runs", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="results/campaign_binding",
                    help="the campaign's folder (runs.jsonl, figures); results/ is not tracked")
    ap.add_argument("--results", default="docs/results/campaign_binding.json")
    ap.add_argument("--figure", default="docs/figures/campaign_binding_worst.png",
                    help="where the worst run's figure is published (with the results)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    plant, d = make_design()
    ref = boundary_reference(plant, STEPS, d.N)
    res = campaign(d, args.runs, seed=0, solver="sqp", n_steps=STEPS, scenario=ref,
                   disturbance="adversarial", x0_spread=SPREAD, n_jobs=args.jobs,
                   out_dir=Path(args.out) / "lbnmpc", progress=True)
    res.save(Path(args.out) / "lbnmpc")
    # the published figure comes from this run, like the numbers (it was copied by hand)
    fig = Path(args.figure)
    fig.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(args.out) / "lbnmpc" / "worst_trajectory.png", fig)
    recs = res.records
    margins = np.array([r["min_state_margin"] for r in recs])
    s = res.summary
    out = {
        "runs": len(recs),
        "runs_with_state_violation": int(sum(r["state_violations"] > 0 for r in recs)),
        "runs_with_input_violation": int(sum(r["input_violations"] > 0 for r in recs)),
        "min_state_margin": float(margins.min()),
        "share_margin_below_0.01": float(np.mean(margins < BINDING)),
        "runs_model_error_outside_W": int(sum(r["model_error_outside_W"] > 0 for r in recs)),
        "steps_without_guarantee": int(s.get("steps_without_guarantee", 0)),
        "mean_total_cost": float(np.mean([r["total_cost"] for r in recs])),
        "criteria": {"guarantee": "no run leaves X or U",
                     "binding": f"smallest state margin < {BINDING} in at least half the runs",
                     "mutation": "W shrunk 10 %: some run leaves X"},
        "mutated_W_shrunk_10pct": mutated_runs(d, args.mutated_runs),
        "seconds": None,
    }
    out["guarantee_held"] = (out["runs_with_state_violation"] == 0
                             and out["runs_with_input_violation"] == 0)
    out["binding"] = out["share_margin_below_0.01"] >= 0.5
    out["mutation_caught"] = out["mutated_W_shrunk_10pct"]["runs_with_state_violation"] > 0
    out["seconds"] = time.perf_counter() - t0
    path = Path(args.results)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(path)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
