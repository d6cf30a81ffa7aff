"""Benchmark of :func:`lbnmpc.campaign.campaign`: runs per second against the workers.

Run: ``python benchmarks/bench_campaign.py [--runs 8] [--steps 150] [--workers 1 2]
[--dask] [--out results/bench_campaign.json]``.

Each configuration first runs a 2-run warm-up (process pool start, imports, design
deserialization; joblib keeps its loky pool between calls, the Dask LocalCluster is
started once per row, outside the timed call), then the timed campaign on
the manipulator with the paper's reference. Reported: wall time, runs per second, speed-up
against the sequential (in-process) backend, and whether the outcomes equal the sequential
ones (they must: each run draws from its own SeedSequence child). The load average is
printed: on a shared machine the speed-up of 2 workers is only meaningful when the load
without the benchmark is near 0.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time

import numpy as np
import summary

from lbnmpc.campaign import campaign
from lbnmpc.design import design
from lbnmpc.design_options import TerminalOptions, WOptions
from lbnmpc.plants import two_link_manipulator


def make_design():
    p = two_link_manipulator()
    return design(p, 3000 * np.eye(4), np.eye(2), 7, terminal=TerminalOptions(tau=30),
                  W=WOptions(region_x=([-np.pi / 2] * 2 + [-0.5] * 2,
                                       [np.pi / 2] * 2 + [0.5] * 2)),
                  verification=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--dask", action="store_true", help="also a Dask LocalCluster")
    ap.add_argument("--solver", default="ipopt")
    ap.add_argument("--out", default=summary.default_out("bench_campaign"))
    args = ap.parse_args()

    d = make_design()
    common = dict(n_steps=args.steps, solver=args.solver, progress=False, seed=0)
    configs = [("sequential", 1)] + [("loky", w) for w in args.workers]
    if args.dask:
        configs += [("dask", w) for w in args.workers]
    rows = []
    ref = None
    base = None
    for backend, w in configs:
        with contextlib.ExitStack() as stack:
            kw: dict = {"backend": backend, "n_jobs": w}
            if backend == "dask":
                from dask.distributed import Client, LocalCluster

                cluster = stack.enter_context(LocalCluster(
                    n_workers=w, threads_per_worker=1, dashboard_address=None))
                kw["scheduler"] = stack.enter_context(Client(cluster))
            campaign(d, 2, **kw, **common)  # warm-up
            t0 = time.perf_counter()
            r = campaign(d, args.runs, **kw, **common)
            wall = time.perf_counter() - t0
        if ref is None:
            ref, base = r.outcomes(), wall
        rows.append((backend, w, args.runs, wall, args.runs / wall, base / wall,
                     r.outcomes() == ref,
                     float(np.median([x["timing"]["solve_time_median_ms"]
                                      for x in r.records])),
                     float(np.median([x["timing"]["cpu_s"] for x in r.records]))))
    load = os.getloadavg()
    print(f"# campaign throughput: {args.runs} runs × {args.steps} steps, solver "
          f"{args.solver}, {os.cpu_count()} CPUs, load average {load[0]:.2f} / {load[1]:.2f} "
          f"(1 / 5 min; other processes share the CPUs above ~0)\n")
    print("| backend | workers | runs | wall [s] | runs/s | speed-up | same outcomes | "
          "median solve [ms] | CPU s / run |")
    print("|---|---|---|---|---|---|---|---|---|")
    for b, w, n, wall, rate, sp, same, ms, cpu in rows:
        print(f"| {b} | {w} | {n} | {wall:.2f} | {rate:.3f} | {sp:.2f} | {same} | {ms:.2f} | "
              f"{cpu:.2f} |")
    seq = rows[0]
    best = max(rows, key=lambda r: r[4])
    summary.write(args.out, "bench_campaign", [
        summary.row(f"campaign throughput, manipulator, {args.steps} steps per run, solver "
                    f"{args.solver}",
                    f"{seq[4]:.3g} runs/s sequential, {best[4]:.3g} runs/s with {best[0]} × "
                    f"{best[1]} ({best[5]:.2f}× at load {load[0]:.2f}); outcomes identical "
                    f"across backends: {all(r[6] for r in rows)}",
                    "identical outcomes", all(r[6] for r in rows)),
    ], {"rows": [dict(zip(("backend", "workers", "runs", "wall_s", "runs_per_s", "speedup",
                           "same_outcomes", "solve_median_ms", "cpu_s_per_run"), r,
                          strict=True)) for r in rows]})
    print("\nCPU s / run is the process time of one run in its worker; on idle cores the "
          "throughput of w workers approaches w / (CPU s / run).")


if __name__ == "__main__":
    main()
