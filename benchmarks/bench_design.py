"""The whole offline design of the manipulator with the remainder fixed point, and the
certified variants (median of several runs; the machine has 2 shared cores).

Run: python benchmarks/bench_design.py [--runs 3] [--out results/bench_design.json]

Rows:

* the spec's design (``examples/two_link.toml``): W sampled/optimized, the remainder
  fixed point sampled/optimized, terminal level, verification — target < 5 s;
* the same with ``W_method="interval"``: W and R certified by outward-rounded interval
  arithmetic (the remainder by its mean-value form);
* the certificate of the decrease condition (ii) on Ω at the designed α
  (:func:`lbnmpc.terminal.certify_decrease`), next to the sampled search of α
  measured in the same run;
* the fixed point alone (sampled/optimized vs interval), with its iterations and the
  remainder's share of ``W ⊕ R``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import summary

from lbnmpc.sets import Box
from lbnmpc.spec import design_from_spec, load_spec
from lbnmpc.terminal import certify_decrease, terminal_level
from lbnmpc.tubes import error_tube


def bench(fn, runs: int):
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", default=summary.default_out("bench_design"))
    args = ap.parse_args()
    spec = load_spec("examples/two_link.toml")
    spec_i = {**spec, "design": {**spec["design"], "W_method": "interval"}}
    rows = []
    med, lo, hi, d = bench(lambda: design_from_spec(spec), args.runs)
    rows.append(("whole design (sampled/optimized W and R)", med, lo, hi,
                 f"α = {d.alpha:.4g}, R iterations {d.diagnostics['remainder']['iterations']}"))
    med, lo, hi, di = bench(lambda: design_from_spec(spec_i), args.runs)
    rows.append(("whole design, W and R certified (interval)", med, lo, hi,
                 f"α = {di.alpha:.4g}, R = {np.round(di.remainder.ub, 5).tolist()}"))
    plant = d.plant
    A_K = d.A + d.B @ d.K_tube
    rx, ru = d.W_region
    Xr = Box(np.maximum(plant.X.lb, rx.lb), np.minimum(plant.X.ub, rx.ub))
    for method in ("optimize", "interval"):
        med, lo, hi, et = bench(lambda m=method: error_tube(plant, A_K, d.K_tube, d.W, d.N,
                                                            Xr, ru, method=m), args.runs)
        rows.append((f"remainder fixed point alone ({method})", med, lo, hi,
                     f"{et.iterations} iterations, share {np.round(et.remainder_share, 3)}"))
    t = d.terminal
    med, lo, hi, _ = bench(lambda: terminal_level(plant, t.P, t.K, t.Q, t.R,
                                                  d.X_tight[d.N], d.U_tight[d.N]), args.runs)
    rows.append(("α search (sampled + multistart IPOPT)", med, lo, hi, "same run"))
    med, lo, hi, cert = bench(lambda: certify_decrease(plant, t.P, t.K, t.Q, t.R, t.alpha,
                                                       t.x_e, t.u_e), args.runs)
    rows.append(("(ii) certificate at α (branch and bound)", med, lo, hi,
                 f"{cert.label}, {cert.n_boxes_processed} boxes"))
    print(f"runs per row: {args.runs}\n")
    print("| what | median [s] | min–max [s] | note |")
    print("|---|---|---|---|")
    for name, med, lo, hi, note in rows:
        print(f"| {name} | {med:.3f} | {lo:.3f}–{hi:.3f} | {note} |")
    whole, cert, _, _, search, ii = rows
    summary.write(args.out, "bench_design", [
        summary.row("whole offline design, manipulator (W, remainder fixed point, α, checks)",
                    f"{whole[1]:.3g} s median ({whole[2]:.3g}–{whole[3]:.3g})", "< 5 s",
                    whole[1] < 5),
        summary.row("the same with W and R certified (interval, outward rounding)",
                    f"{cert[1]:.3g} s median"),
        summary.row("α search alone (samples + multistart IPOPT + bisection)",
                    f"{search[1]:.3g} s median"),
        summary.row("certificate of (ii) on Ω at the manipulator's α (branch and bound)",
                    f"{ii[1]:.3g} s median ({ii[4]})"),
    ], {"runs": args.runs, "rows": [dict(zip(("what", "median_s", "min_s", "max_s", "note"),
                                             r, strict=True)) for r in rows]})


if __name__ == "__main__":
    main()
