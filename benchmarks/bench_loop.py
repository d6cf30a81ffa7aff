"""The closed loop as users run it: ``simulate`` with the estimator, on growing chains.

Issue 26: a real-time user is judged by the whole loop — the estimator's update, the
controller's step (warm start, solve, checks) and the plant — and by its tail, not by
the solver's median. For the chain of m coupled pendula
(:func:`lbnmpc.plants.chain.pendulum_chain`, nx = 2m, nu = m; ``design(plant, 10 I, I,
N)``), the LBNMPC with the concurrent-learning estimator runs through
:func:`lbnmpc.simulation.simulate` from ``q_i = 0.3 cos i`` for ``--steps`` steps, once
per back-end per round, back-ends interleaved within each round, ``--repeats`` rounds;
:attr:`SimulationResult.loop_time` gives every iteration's wall time. Reported per
back-end: the median over rounds of the median, p95, p99 and max of the iterations after
the first, the first (cold) one, the closed-loop cost and its relative difference to
IPOPT's (same run).

Criteria fixed before the run (issue 26): at nx = 16 (N = 10) the default's loop is at
least 10× faster than IPOPT's with the closed-loop cost within 1e-6 (relative); at
nx = 48, N = 20 the default's controller step is at most 5 ms (median) and the design at
most 10 s.

Usage::

    python benchmarks/bench_loop.py [--steps 60] [--repeats 3] [--out results/bench_loop.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import summary

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lbnmpc.design import design  # noqa: E402
from lbnmpc.design_options import VerifyOptions  # noqa: E402
from lbnmpc.estimator import ConcurrentLearningEstimator  # noqa: E402
from lbnmpc.mpc import LBNMPC  # noqa: E402
from lbnmpc.mpc.problem import GuaranteeLostWarning  # noqa: E402
from lbnmpc.plants.chain import pendulum_chain  # noqa: E402
from lbnmpc.simulation import simulate  # noqa: E402

#: (nx, N, back-ends) measured; "auto" is the default as users meet it (compiled where a
#: C compiler exists), "+jit" forces compiling, "+gram" the Gram Hessian where the default
#: takes the adjoint one (lbnmpc.mpc.solvers.adjoint_hessian), IPOPT is the peer.
CASES = ((16, 10, ("ipopt", "auto", "rti+jit")), (48, 20, ("ipopt", "auto", "auto+gram")))


def controller(d, name: str) -> LBNMPC:
    solver, *flags = name.split("+")
    jit = True if "jit" in flags else (None if solver == "auto" else False)
    opts = {"adjoint_hessian": False} if "gram" in flags else None
    return LBNMPC(d, estimator=ConcurrentLearningEstimator(d.plant), soft="terminal",
                  solver=solver, jit=jit, solver_options=opts)


def stats(t: np.ndarray) -> dict[str, float]:
    t = np.asarray(t, float) * 1e3
    rest = t[1:]
    return {"median_ms": float(np.median(rest)), "p95_ms": float(np.percentile(rest, 95)),
            "p99_ms": float(np.percentile(rest, 99)), "max_ms": float(np.max(rest)),
            "first_ms": float(t[0])}


def run_case(nx: int, N: int, names: tuple[str, ...], steps: int, repeats: int) -> dict:
    plant = pendulum_chain(nx // 2)
    t0 = time.perf_counter()
    d = design(plant, 10.0 * np.eye(plant.nx), np.eye(plant.nu), N,
               verification=VerifyOptions(verify=False))
    design_s = time.perf_counter() - t0
    m = nx // 2
    x0 = np.concatenate([0.3 * np.cos(np.arange(m)), np.zeros(m)])
    ctrls, build = {}, {}
    for name in names:
        t0 = time.perf_counter()
        ctrls[name] = controller(d, name)
        build[name] = time.perf_counter() - t0
    runs: dict[str, list] = {n: [] for n in names}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuaranteeLostWarning)
        for _ in range(repeats):
            for name, c in ctrls.items():  # interleaved: load drift hits every back-end
                c.estimator = ConcurrentLearningEstimator(d.plant)
                runs[name].append(simulate(c, x0, steps))
    out = {"nx": nx, "N": N, "design_s": design_s, "backends": {}}
    base = runs.get("ipopt")
    b_cost = float(np.median([r.stage_cost.sum() for r in base])) if base else None
    for name, rs in runs.items():
        per_loop = [stats(r.loop_time) for r in rs]
        per_step = [stats(r.solve_time) for r in rs]
        cost = float(np.median([r.stage_cost.sum() for r in rs]))
        e = {"loop": {k: float(np.median([s[k] for s in per_loop])) for k in per_loop[0]},
             "solve": {k: float(np.median([s[k] for s in per_step])) for k in per_step[0]},
             "closed_loop_cost": cost, "build_s": build[name],
             "fallbacks": int(max(r.fallback.sum() for r in rs)),
             "violations": int(max(r.metrics()["state_violations"] for r in rs))}
        if b_cost:
            e["cost_rel_diff_vs_ipopt"] = (cost - b_cost) / b_cost
            e["loop_speedup_vs_ipopt"] = (out_med(runs["ipopt"]) / e["loop"]["median_ms"])
        out["backends"][name] = e
    return out


def out_med(rs: list) -> float:
    return float(np.median([stats(r.loop_time)["median_ms"] for r in rs]))


def rows(cases: list[dict]) -> list[dict]:
    out = []
    for c in cases:
        a = c["backends"].get("auto")
        if a is None:
            continue
        lp = a["loop"]
        what = (f"closed loop through `simulate` (estimator, controller, plant), chain "
                f"nx = {c['nx']}, N = {c['N']}, default `auto`")
        meas = (f"{lp['median_ms']:.3g} ms median (p95 {lp['p95_ms']:.3g}, p99 "
                f"{lp['p99_ms']:.3g}, max {lp['max_ms']:.3g}, cold {lp['first_ms']:.3g}); "
                f"{a.get('loop_speedup_vs_ipopt', float('nan')):.1f}× IPOPT's loop; cost "
                f"{a.get('cost_rel_diff_vs_ipopt', float('nan')):+.1e} vs IPOPT")
        if c["nx"] == 16:
            ok = (a["loop_speedup_vs_ipopt"] >= 10
                  and abs(a["cost_rel_diff_vs_ipopt"]) <= 1e-6)
            out.append(summary.row(what, meas, "≥ 10× IPOPT, cost within 1e-6", ok))
        else:
            st = a["solve"]["median_ms"]
            g = c["backends"].get("auto+gram")
            gl = None if g is None else g["loop"]
            gram = ("" if gl is None else
                    f"; with the Gram Hessian instead of the adjoint one "
                    f"{gl['median_ms']:.3g} ms (p95 {gl['p95_ms']:.3g}, p99 "
                    f"{gl['p99_ms']:.3g}, max {gl['max_ms']:.3g}, cold {gl['first_ms']:.3g})")
            # the whole loop (estimator, controller step, plant) against the step's
            # target: the stricter reading (the solve alone is a part of the step)
            out.append(summary.row(what, meas + f"; solve {st:.3g} ms median" + gram,
                                   "step ≤ 5 ms median (judged on the whole loop)",
                                   lp["median_ms"] <= 5))
            out.append(summary.row(
                f"offline design, chain nx = {c['nx']}, N = {c['N']} (`design(plant, 10 I, "
                f"I, N)`, verification off, one run)", f"{c['design_s']:.2f} s", "≤ 10 s",
                c["design_s"] <= 10))
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=summary.default_out("bench_loop"))
    a = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    load0 = os.getloadavg()
    cases = []
    for nx, N, names in CASES:
        cases.append(run_case(nx, N, names, a.steps, a.repeats))
        c = cases[-1]
        print(f"nx = {nx}, N = {N}: design {c['design_s']:.2f} s", flush=True)
        for name, e in c["backends"].items():
            lp = e["loop"]
            print(f"  {name:8s} loop median {lp['median_ms']:.3f} p95 {lp['p95_ms']:.3f} "
                  f"p99 {lp['p99_ms']:.3f} max {lp['max_ms']:.2f} cold {lp['first_ms']:.2f} ms;"
                  f" solve median {e['solve']['median_ms']:.3f}; cost "
                  f"{e['closed_loop_cost']:.6g} ({e.get('cost_rel_diff_vs_ipopt', 0):+.1e}); "
                  f"fallbacks {e['fallbacks']}", flush=True)
    out = {"benchmark": "bench_loop", "steps": a.steps, "repeats": a.repeats,
           "cases": cases, "load_start": load0, "load_end": os.getloadavg()}
    summary.write(a.out, "bench_loop", rows(cases), out, argv)
    return out


if __name__ == "__main__":
    main()
