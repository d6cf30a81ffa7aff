"""Robustness campaign on the two-link manipulator: LBNMPC against AMPC (and NMPC).

Run: ``python examples/campaign_manipulator.py [--runs 1000] [--jobs 2] [--variants lbnmpc
ampc] [--steps 300] [--out campaign_results] [--backend loky|dask] [--scheduler ADDR]``.

Each run draws the true θ = (p5, p7) uniformly in the plant's box, an initial state in
``x_r(0) ± 0.02`` and an i.i.d. additive disturbance in half of the slack W leaves on top of
the parametric error (see :func:`lbnmpc.campaign.extra_disturbance_box`), then tracks the
paper's reference for ``--steps`` samples of 10 ms. W is bounded over |q̇| ≤ 0.5 rad/s only,
so every run also reports whether its realized model error stayed in W and its state in
that region ("premises held"); the guarantee is a claim about those runs only.

With the plant's default X (|q̇| ≤ 1 rad/s) no constraint ever binds on this reference, and
LBNMPC and AMPC return the same trajectories (to solver tolerance): the campaign then only
shows both stay safe. ``--velocity-limit 0.3`` brings X close to the reference (|q̇| up to
0.25 rad/s) — W's region |q̇| ≤ 0.5 still covers X — and separates them: AMPC, whose
constraints are on the learned model, can leave X; LBNMPC keeps the true state in X by
its tightened nominal constraints and pays in tracking cost.

Time: about 5-10 ms per IPOPT step, so a 300-step run takes 2-3 s and the default 1000 runs
per variant take about 1000 × 2.5 s / 2 workers ≈ 20-25 min per variant on a two-core
machine (twice that for both variants). ``--runs 50`` takes about a minute per variant.

Outputs, per variant, in ``OUT/<variant>/``: ``summary.md``, ``summary.json``,
``runs.jsonl`` (appended as runs finish: interrupt and rerun the same command to resume),
``hist_cost.png``, ``hist_margins.png``, ``worst_trajectory.png``; and ``OUT/comparison.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lbnmpc.campaign import campaign
from lbnmpc.design import design
from lbnmpc.design_options import TerminalOptions, WOptions
from lbnmpc.plants import two_link_manipulator


def make_design(velocity_limit: float = 1.0):
    p = two_link_manipulator(velocity_limit=velocity_limit)
    return design(p, 3000 * np.eye(4), np.eye(2), 7, terminal=TerminalOptions(tau=30),
                  W=WOptions(region_x=([-np.pi / 2] * 2 + [-0.5] * 2,
                                       [np.pi / 2] * 2 + [0.5] * 2)),
                  verification=False)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", nargs="+", default=["lbnmpc", "ampc"])
    ap.add_argument("--solver", default="ipopt")
    ap.add_argument("--backend", default="loky", choices=["loky", "sequential", "dask"])
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address")
    ap.add_argument("--disturbance-scale", type=float, default=0.5)
    ap.add_argument("--noise-std", type=float, default=0.0)
    ap.add_argument("--velocity-limit", type=float, default=1.0,
                    help="|q̇| bound of X (1.0: the constraints never bind on this reference; "
                         "0.3: they do, the reference's |q̇| reaching 0.25)")
    ap.add_argument("--out", default="campaign_results")
    args = ap.parse_args(argv)

    d = make_design(args.velocity_limit)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = d.save(out / "design.lbn")
    results = {}
    for v in args.variants:
        r = campaign(path, args.runs, seed=args.seed, variant=v, solver=args.solver,
                     n_steps=args.steps, disturbance_scale=args.disturbance_scale,
                     noise_std=args.noise_std, backend=args.backend, n_jobs=args.jobs,
                     scheduler=args.scheduler, out_dir=out / v)
        results[v] = r
        print(r.to_markdown())
    keys = [("state violations (steps)", "state_violations"),
            ("runs with a state violation", "runs_with_state_violation"),
            ("input violations (steps)", "input_violations"),
            ("smallest state margin", "min_state_margin"),
            ("smallest input margin", "min_input_margin"),
            ("fallbacks", "fallbacks"),
            ("runs with premises held", "runs_premises_held"),
            ("violations with premises held", "violations_with_premises_held"),
            ("largest |w − c_W| / radius of W", "max_w_utilization"),
            ("median total cost", None),
            ("computed / resumed runs", "computed"),
            ("runs per second (this call)", "runs_per_s")]
    lines = [f"# Campaign: {args.runs} runs × {args.steps} steps, seed {args.seed}, "
             f"|q̇| ≤ {args.velocity_limit}", "",
             "| quantity | " + " | ".join(results) + " |",
             "|---|" + "---|" * len(results)]
    for name, k in keys:
        vals = []
        for r in results.values():
            s = r.summary
            if k is None:
                v = s["total_cost"]["median"]
            elif k == "computed":
                v = f"{s['n_computed']} / {s['n_resumed']}"
            else:
                v = s[k]
            vals.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    text = "\n".join(lines) + "\n"
    (out / "comparison.md").write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
