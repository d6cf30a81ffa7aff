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
  remainder's share of ``W ⊕ R``;
* the robust terminal polytope (:func:`lbnmpc.terminal.robust_terminal_polytope`) of
  the manipulator (no set exists: the search's time until it says so) and of the
  README's pendulum (the set exists);
* the scale rows (issue 15): the whole design of the chain of m coupled pendula
  (:func:`lbnmpc.plants.pendulum_chain`, nx = 2m, ``Q = 10 I``, ``R = I``, N = 10,
  ``verify=False``) at nx = 12, 16, 24, with the median time of each stage from
  ``Design.diagnostics["seconds"]`` — target: the whole design ≤ 5 s at nx = 24; and the
  design with ``tube="contraction"`` at nx = 24 (issue 24's target: ≤ 5 s). Each run
  is a fresh process (no warm caches). ``--before REV`` measures the same in the same run
  on the package of git revision ``REV`` (exported with ``git archive``), interleaved run
  by run with this tree, so both see the same load.

``--scale-only`` runs the scale rows alone.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


#: nx of the scale rows (the chain has nx = 2m), and the tube: the default, and the
#: contraction tube at nx = 24 (issue 24's target: ≤ 5 s).
SCALE_NX = (12, 16, 24)
SCALE_CASES = tuple((nx, "auto") for nx in SCALE_NX) + ((24, "contraction"),)


def _key(nx: int, tube: str) -> int | str:
    return nx if tube == "auto" else f"{nx} {tube}"


def scale_worker(nx: int, tube: str = "auto") -> None:
    """One design of the chain with ``nx`` states; prints its stage times as JSON."""
    from lbnmpc.design import design
    from lbnmpc.plants.chain import pendulum_chain

    plant = pendulum_chain(nx // 2)
    # The flat keywords on purpose: this worker also runs on older trees (--before).
    kw = {} if tube == "auto" else {"tube": tube}
    d = design(plant, 10.0 * np.eye(plant.nx), np.eye(plant.nu), 10, verify=False, **kw)
    R = d.remainder
    print(json.dumps({"seconds": d.diagnostics["seconds"], "alpha": d.alpha,
                      "W_ub": d.W.ub.tolist(), "R_ub": None if R is None else R.ub.tolist()}))


def _export(rev: str, into: str) -> str:
    """The tree of git revision ``rev`` under ``into`` (``git archive``; no worktree)."""
    root = Path(__file__).resolve().parents[1]
    tar = subprocess.run(["git", "-C", str(root), "archive", rev], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", into], input=tar, check=True)
    return into


def scale(runs: int, before: str | None) -> dict:
    """Stage-time medians per nx for this tree (and ``before``), fresh processes,
    interleaved run by run."""
    trees = {"after": str(Path(__file__).resolve().parents[1])}
    tmp = None
    if before:
        tmp = tempfile.TemporaryDirectory()
        trees = {"before": _export(before, tmp.name), **trees}
    out: dict = {name: {} for name in trees}
    try:
        for nx, tube in SCALE_CASES:
            per: dict = {name: [] for name in trees}
            for _ in range(runs):
                for name, path in trees.items():
                    env = {**os.environ, "PYTHONPATH": path}
                    # the worker is this file, so "before" runs this tree's measurement
                    # code on the old package
                    res = subprocess.run([sys.executable, __file__, "--scale-worker",
                                          str(nx), "--scale-tube", tube], env=env,
                                         check=True, capture_output=True, text=True,
                                         cwd=path)
                    per[name].append(json.loads(res.stdout.strip().splitlines()[-1]))
            for name, rs in per.items():
                stages = rs[0]["seconds"].keys()
                out[name][_key(nx, tube)] = {
                    "median_s": {k: statistics.median(r["seconds"][k] for r in rs)
                                 for k in stages},
                    "total_s": [r["seconds"]["total"] for r in rs],
                    "alpha": rs[0]["alpha"], "W_ub_max": max(rs[0]["W_ub"]),
                    "R_ub_max": None if rs[0]["R_ub"] is None else max(rs[0]["R_ub"])}
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out


def scale_rows(res: dict, runs: int) -> list:
    """Summary rows of :func:`scale` (target: ≤ 5 s at nx = 24)."""
    rows = []
    after = res["after"]
    for nx, tube in SCALE_CASES:
        key = _key(nx, tube)
        med = after[key]["median_s"]
        stages = sorted(((v, k) for k, v in med.items() if k != "total"), reverse=True)
        parts = ", ".join(f"{k} {v:.2f}" for v, k in stages[:3])
        was = ""
        if "before" in res:
            was = f"; before {res['before'][key]['median_s']['total']:.3g} s"
        target = nx == 24
        what = (f"whole offline design at nx = {nx} ≤ 5 s (chain, N = 10, median of {runs})"
                if target and tube == "auto" else
                f"contraction tube design at nx = {nx} ≤ 5 s (chain, N = 10, "
                f"tube='contraction', median of {runs})" if target else
                f"whole offline design at nx = {nx} (chain, N = 10)")
        tot = after[key]["total_s"]
        rows.append(summary.row(what, f"{med['total']:.3g} s median, min–max "
                                f"{min(tot):.3g}–{max(tot):.3g} s ({parts}{was})",
                                "≤ 5 s" if target else "—",
                                med["total"] <= 5.0 if target else None))
    return rows


def print_scale(res: dict) -> None:
    print("| tree | nx (tube) | stages [s] | total [s] | α |")
    print("|---|---|---|---|---|")
    for name, per in res.items():
        for key, r in per.items():
            parts = ", ".join(f"{k} {v:.2f}" for k, v in r["median_s"].items() if k != "total")
            print(f"| {name} | {key} | {parts} | {r['median_s']['total']:.2f} | "
                  f"{r['alpha']:.6g} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--out", default=summary.default_out("bench_design"))
    ap.add_argument("--scale-only", action="store_true",
                    help="only the scale rows (the chain at nx = 12, 16, 24)")
    ap.add_argument("--before", metavar="REV",
                    help="also measure the scale rows on git revision REV, same run")
    ap.add_argument("--scale-worker", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--scale-tube", default="auto", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.scale_worker:
        scale_worker(args.scale_worker, args.scale_tube)
        return
    load0 = list(os.getloadavg())
    res = scale(args.runs, args.before)
    print(f"scale rows, runs per tree: {args.runs}, load at start {load0}\n")
    print_scale(res)
    srows = scale_rows(res, args.runs)
    details = {"runs": args.runs, "scale": res, "load_start": load0}
    if args.scale_only:
        summary.write(args.out, "bench_design", srows, details)
        return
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
    from lbnmpc.terminal import robust_terminal_polytope

    def polytope(dd):
        return robust_terminal_polytope(dd.plant, dd.terminal, dd.gaps[-1],
                                        dd.X_tight[dd.N], dd.X_tight[dd.N - 1],
                                        dd.U_tight[dd.N - 1])

    med_p, lo_p, hi_p, O = bench(lambda: polytope(d), args.runs)
    rows_extra = [("robust terminal polytope (manipulator)", med_p, lo_p, hi_p,
                   f"{O.label[:60]}")]
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    from guarantee_table import readme_pendulum  # the README's design, one copy

    dp = readme_pendulum(tube="remainder")  # the remainder tube: its terminal polytope
    med_p, lo_p, hi_p, O = bench(lambda: polytope(dp), args.runs)
    rows_extra.append(("robust terminal polytope (README pendulum)", med_p, lo_p, hi_p,
                       f"holds {O.holds}, {O.n_rows} rows, index {O.index}"))
    print(f"runs per row: {args.runs}\n")
    print("| what | median [s] | min–max [s] | note |")
    print("|---|---|---|---|")
    for name, med, lo, hi, note in rows + rows_extra:
        print(f"| {name} | {med:.3f} | {lo:.3f}–{hi:.3f} | {note} |")
    whole, cert, _, _, search, ii = rows
    pm, pp = rows_extra
    summary.write(args.out, "bench_design", srows + [
        summary.row("whole offline design, manipulator (W, remainder fixed point, α, checks)",
                    f"{whole[1]:.3g} s median ({whole[2]:.3g}–{whole[3]:.3g})", "< 5 s",
                    whole[1] < 5),
        summary.row("the same with W and R certified (interval, outward rounding)",
                    f"{cert[1]:.3g} s median"),
        summary.row("α search alone (samples + multistart IPOPT + bisection)",
                    f"{search[1]:.3g} s median"),
        summary.row("certificate of (ii) on Ω at the manipulator's α (branch and bound)",
                    f"{ii[1]:.3g} s median ({ii[4]})"),
        summary.row("robust terminal polytope, README pendulum (set computation)",
                    f"{pp[1]:.3g} s median, max {pp[3]:.3g} s of {args.runs} ({pp[4]})"),
        summary.row("robust terminal polytope, manipulator (no set exists)",
                    f"{pm[1]:.3g} s median, max {pm[3]:.3g} s of {args.runs} ({pm[4]})"),
    ], {**details, "rows": [dict(zip(("what", "median_s", "min_s", "max_s", "note"),
                                     r, strict=True)) for r in rows + rows_extra]})


if __name__ == "__main__":
    main()
