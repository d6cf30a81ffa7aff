"""Per-step solve time of the online MPC for each solver option, against do-mpc.

The paper's tracking run (Section 4) on the two-link manipulator: x0 = (0.5, 0.2, 0.05,
0.1), the reference ``x_d(t) = (0.5 sin 0.5t, 0.5 cos 0.5t, 0.25 cos 0.5t, −0.25 sin 0.5t)``,
N = 7, Ts = 0.01 s, the Euler plant at the true θ. Two problems:

* ``lbnmpc``: the design of ``examples/two_link.toml`` (``lbnmpc.design``), LBNMPC with
  the concurrent-learning estimator, soft terminal constraint (it is infeasible from x0),
  hard tightened state/input constraints — the controller as it is used;
* ``nmpc``: the *same* nominal NMPC that ``benchmarks/mpc_peers/dompc_manipulator.py``
  poses to do-mpc (``_problem.py``: P from the LQR Lyapunov equation, |u|²_R, X on
  x_1..x_N, U, no terminal set, no tightening): our ``variant="nmpc"`` with
  ``terminal=False, input_cost="absolute"``. do-mpc solves it in the same process, in the
  same run, interleaved with ours.

Timing: the wall time of the solver call (``StepInfo.solve_time``; for do-mpc the
``make_step`` call, which is do-mpc's solver call plus its bookkeeping), the first
(cold) step excluded; median/p95/max per closed-loop run, then the median over
``--repeats`` runs (runs of different solvers interleaved, so load drift hits all).
We also report our whole ``LBNMPC.step`` (warm start, solve, checks). The closed-loop
cost is ``Σ_j |x_j − x_d(j Ts)|²_Q + |u_j|²_R`` (the do-mpc peer's metric), compared
with IPOPT's. The failure check builds the compiled core (``"sqp"`` with ``jit=True``),
makes the problem impossible (terminal ellipsoid level −2 < min = −1 on a hard terminal)
and checks that the solve is reported failed and the controller falls back; and that an
injected failure does the same.

Usage::

    python benchmarks/bench_mpc.py [--quick] [--repeats 5] [--steps 300]
                                   [--out results/bench_mpc.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # for mpc_peers
sys.path.insert(0, str(ROOT))

import summary  # noqa: E402
from mpc_peers._problem import (  # noqa: E402
    closed_loop_cost,
    make_problem,
    reference,
    time_stats,
)
from mpc_peers.dompc_manipulator import run_dompc, silenced  # noqa: E402

from lbnmpc.design import Design  # noqa: E402
from lbnmpc.estimator import ConcurrentLearningEstimator  # noqa: E402
from lbnmpc.mpc import LBNMPC  # noqa: E402
from lbnmpc.reference import Reference, paper_reference  # noqa: E402
from lbnmpc.spec import design_from_spec, load_spec  # noqa: E402

X0 = np.array([0.5, 0.2, 0.05, 0.1])
#: Solver options timed; "+jit" = the same with ``jit=True`` (the SX functions generated
#: as C, compiled once and cached on disk, see ``lbnmpc.mpc.solvers.compile_cached``).
#: "+core": the cold first step by the core itself (``cold_start="core"``) instead of IPOPT.
ALL_SOLVERS = ("ipopt", "auto", "sqp", "sqp+jit", "sqp-condensed", "rti", "rti+jit",
               "rti+jit+core")
QUICK_SOLVERS = ALL_SOLVERS


def load() -> tuple[float, float, float]:
    return os.getloadavg()


def lbnmpc_design():
    spec = load_spec(ROOT / "examples" / "two_link.toml")
    spec["design"]["verify"] = False  # the benchmark times the online part
    return design_from_spec(spec)


def nmpc_design(N: int, Ts: float):
    """The do-mpc peer's problem as a Design without a tube (plain X, U; its P, K)."""
    prob = make_problem(Ts, N)
    return prob, Design.without_tube(prob.plant, prob.Q, prob.R, N, prob.P, prob.K,
                                     alpha=1.0)


def make_controller(kind: str, solver: str, design, ref: Reference) -> LBNMPC:
    name, *flags = solver.split("+")
    # "auto" is the default as users meet it: compiled where a C compiler exists
    jit = True if "jit" in flags else (None if name == "auto" else False)
    opts = {"cold_start": "core"} if "core" in flags else None
    if kind == "lbnmpc":
        est = ConcurrentLearningEstimator(design.plant)
        return LBNMPC(design, estimator=est, reference=ref, soft="terminal", solver=name,
                      jit=jit, solver_options=opts)
    return LBNMPC(design, variant="nmpc", reference=ref, solver=name, terminal=False,
                  input_cost="absolute", jit=jit, solver_options=opts)


def closed_loop(c: LBNMPC, steps: int, prob) -> dict:
    """One run from X0 on the true (Euler, θ_true) plant; per-step times and the cost."""
    if c.estimator is not None:
        c.estimator = ConcurrentLearningEstimator(c.data.plant)  # fresh θ̂ = θ0
    c.reset()
    p = c.data.plant
    xs = np.zeros((steps + 1, p.nx))
    us = np.zeros((steps, p.nu))
    xs[0] = X0
    t_step = np.zeros(steps)
    t_loop = np.zeros(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        us[k] = c.step(xs[k], k)
        t1 = time.perf_counter()
        xs[k + 1] = p.step(xs[k], us[k], p.theta_true)
        t_step[k], t_loop[k] = t1 - t0, time.perf_counter() - t0
    h = c.history
    statuses: dict[str, int] = {}
    for i in h:
        key = i.status.split(" (")[0][:60]
        statuses[key] = statuses.get(key, 0) + 1
    fallback_statuses = [(i.k, i.status) for i in h if i.fallback][:10]
    return {"solve": np.array([i.solve_time for i in h]), "step": t_step, "loop": t_loop,
            "fallback_statuses": fallback_statuses,
            "iterations": [i.iterations for i in h],
            "fallbacks": int(sum(i.fallback for i in h)),
            "max_violation": float(max(i.constraint_violation for i in h)),
            "cost": closed_loop_cost(prob, xs, us), "statuses": statuses, "x": xs, "u": us}


def failure_check(design, ref: Reference) -> dict:
    """The compiled core on an impossible problem, and an injected failure."""
    out: dict = {}
    c = LBNMPC(design, reference=ref, solver="sqp", soft=False, jit=True)
    b = c.built
    x = ref.x[0] + 0.001  # next to the reference: the hard terminal problem is feasible
    c.step(x, 0)
    out["feasible_step"] = {"status": c.last.status, "fallback": c.last.fallback}
    saved = b.ubg[b.idx_g_terminal]
    b.ubg[b.idx_g_terminal] = -2.0  # e'(P/α)e − 1 ≤ −2 is impossible
    try:
        c.step(x, 1)
    finally:
        b.ubg[b.idx_g_terminal] = saved
    last = c.last
    out["impossible_step"] = {"status": last.status, "fallback": last.fallback,
                              "constraint_violation": last.constraint_violation}
    out["impossible_detected"] = bool(last.fallback and not last.success)
    c.inject_failure(1)
    c.step(x, 2)
    out["injected_step"] = {"status": c.last.status, "fallback": c.last.fallback}
    c.step(x, 3)
    out["after_injected"] = {"status": c.last.status, "fallback": c.last.fallback}
    out["injected_detected"] = bool(out["injected_step"]["fallback"]
                                    and not out["after_injected"]["fallback"])
    return out


def med(runs: list[dict], key: str) -> dict[str, float]:
    per = [time_stats(r[key]) for r in runs]
    return {k: float(np.median([s[k] for s in per])) for k in per[0]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer solvers, steps and repeats")
    ap.add_argument("--steps", type=int, default=None, help="closed-loop steps (default 300)")
    ap.add_argument("--repeats", type=int, default=None, help="runs per solver (default 5)")
    ap.add_argument("--solvers", default=None, help="comma-separated solver names")
    ap.add_argument("--out", default=summary.default_out("bench_mpc"))
    ap.add_argument("--summary-only", action="store_true",
                    help="recompute the summary rows of the results file --out from its "
                         "stored measurements (nothing is timed; its date and machine kept)")
    a = ap.parse_args(argv)
    if a.summary_only:
        path = Path(a.out)
        data = json.loads(path.read_text())
        data["summary"] = summary_rows(data)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")
        tmp.replace(path)
        return data
    argv = sys.argv[1:] if argv is None else argv
    steps = a.steps or (100 if a.quick else 300)
    repeats = a.repeats or (2 if a.quick else 5)
    solvers = tuple(a.solvers.split(",")) if a.solvers else (
        QUICK_SOLVERS if a.quick else ALL_SOLVERS)
    N, Ts = 7, 0.01
    load_start = load()
    t_all = time.perf_counter()

    d_l = lbnmpc_design()
    prob, d_n = nmpc_design(N, Ts)
    ref_l = paper_reference(d_l.plant, steps, N)
    # do-mpc's reference x_d(k Ts); no feed-forward (the input cost is |u|²_R there)
    ref_n = Reference(reference(np.arange(steps + N + 1) * Ts), np.zeros((steps + N, 2)))

    controllers: dict[tuple[str, str], LBNMPC] = {}
    build_s: dict[str, float] = {}
    for s in solvers:
        t0 = time.perf_counter()
        with silenced():
            for kind, dsg, ref in (("lbnmpc", d_l, ref_l), ("nmpc", d_n, ref_n)):
                controllers[(kind, s)] = make_controller(kind, s, dsg, ref)
        build_s[s] = time.perf_counter() - t0

    runs: dict[tuple[str, str], list[dict]] = {k: [] for k in controllers}
    dompc_runs: list[dict] = []
    for _ in range(repeats):
        for (kind, s), c in controllers.items():
            with silenced():
                runs[(kind, s)].append(closed_loop(c, steps, prob))
        dompc_runs.append(run_dompc(steps, Ts, N))

    dompc = {"timing": {k: float(np.median([r["timing"][k] for r in dompc_runs]))
                        for k in ("median_ms", "p95_ms", "p99_ms", "max_ms", "mean_ms",
                                  "first_step_ms")},
             "closed_loop_cost": float(np.median([r["closed_loop_cost"] for r in dompc_runs])),
             "n_failed": int(max(r["n_failed"] for r in dompc_runs)),
             "setup_s": float(np.median([r["setup_s"] for r in dompc_runs])),
             "version": dompc_runs[0]["do_mpc_version"]}
    results: dict = {"lbnmpc": {}, "nmpc": {}}
    for (kind, s), rs in runs.items():
        base = runs.get((kind, "ipopt"))
        cost = float(np.median([r["cost"] for r in rs]))
        base_cost = float(np.median([r["cost"] for r in base])) if base else float("nan")
        entry = {"solve": med(rs, "solve"), "step": med(rs, "step"), "loop": med(rs, "loop"),
                 "iterations_median": float(np.median(np.concatenate(
                     [r["iterations"] for r in rs]))),
                 "fallbacks": int(max(r["fallbacks"] for r in rs)),
                 "max_violation": float(max(r["max_violation"] for r in rs)),
                 "closed_loop_cost": cost,
                 "cost_rel_diff_vs_ipopt": (cost - base_cost) / base_cost if base else None,
                 "max_abs_u_diff_vs_ipopt": (float(np.max(np.abs(rs[0]["u"] - base[0]["u"])))
                                             if base else None),
                 "statuses": rs[-1]["statuses"], "build_s": build_s[s],
                 "fallback_statuses": [r["fallback_statuses"] for r in rs]}
        if kind == "nmpc":
            entry["speedup_vs_dompc"] = dompc["timing"]["median_ms"] / entry["solve"][
                "median_ms"]
            entry["speedup_step_vs_dompc"] = dompc["timing"]["median_ms"] / entry["step"][
                "median_ms"]
            entry["cost_rel_diff_vs_dompc"] = (cost - dompc["closed_loop_cost"]) / dompc[
                "closed_loop_cost"]
        results[kind][s] = entry

    fail = failure_check(d_l, ref_l) if "sqp+jit" in solvers else None
    out = {
        "benchmark": "bench_mpc", "steps": steps, "repeats": repeats, "N": N, "Ts": Ts,
        "solvers": list(solvers), "lbnmpc": results["lbnmpc"], "nmpc": results["nmpc"],
        "dompc": dompc, "failure_check": fail,
        "machine": {"nproc": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "casadi": ca.__version__,
                    "load_start": load_start, "load_end": load(),
                    "wall_s": time.perf_counter() - t_all},
    }
    print_tables(out)
    summary.write(a.out, "bench_mpc", summary_rows(out), out, argv)
    return out


def summary_rows(out: dict) -> list[dict]:
    """The speed-table rows: medians over the run, ratios against peers of the same run."""
    rows = []
    lb, nm, dm = out["lbnmpc"], out["nmpc"], out["dompc"]
    ip = lb.get("ipopt")
    for s in ("auto", "sqp", "sqp+jit", "sqp-condensed", "rti", "rti+jit", "rti+jit+core"):
        if s not in lb:
            continue
        e = lb[s]
        # the default's target is issue 15's (no regression of the manipulator's step)
        target = 0.3 if s.startswith("rti") else 0.4 if s == "auto" else 0.6
        if s not in ("auto", "sqp", "sqp+jit", "sqp-condensed", "rti", "rti+jit"):
            continue  # the issue-26 configuration has its own row below
        rel = e["cost_rel_diff_vs_ipopt"]
        vs = (f", {ip['step']['median_ms'] / e['step']['median_ms']:.0f}× faster than "
              f"IPOPT's step" if ip else "")
        rows.append(summary.row(
            f"whole controller step, LBNMPC `solver=\"{s}\"` (warm start, Lemma-1 "
            "candidate, solve, residual check)",
            f"{e['step']['median_ms']:.3g} ms median (p95 {e['step']['p95_ms']:.3g}, p99 "
            f"{e['step']['p99_ms']:.3g}, max {e['step']['max_ms']:.3g}, cold "
            f"{e['step']['first_step_ms']:.3g}; solve {e['solve']['median_ms']:.3g} ms){vs}"
            + ("" if rel is None else f"; cost {rel:+.1e} vs IPOPT")
            + f"; {e['fallbacks']} fallbacks",
            f"< {target} ms", e["step"]["median_ms"] < target))
    fast = lb.get("rti+jit+core")
    if fast:
        st, lp = fast["step"], fast["loop"]
        ok = (st["median_ms"] <= 0.1 and st["p99_ms"] <= 3 * st["median_ms"]
              and st["first_step_ms"] <= 10 * st["median_ms"])
        rows.append(summary.row(
            "whole controller step, LBNMPC `rti` + jit + cold start by the core (issue 26)",
            f"median {st['median_ms']:.3g} ms, p95 {st['p95_ms']:.3g}, p99 "
            f"{st['p99_ms']:.3g} ms ({st['p99_ms'] / st['median_ms']:.1f}× median), max "
            f"{st['max_ms']:.3g}, cold first step {st['first_step_ms']:.3g} ms "
            f"({st['first_step_ms'] / st['median_ms']:.1f}× median); closed-loop iteration "
            f"(step + plant) {lp['median_ms']:.3g} ms (p95 {lp['p95_ms']:.3g}, p99 "
            f"{lp['p99_ms']:.3g}, max {lp['max_ms']:.3g}, cold {lp['first_step_ms']:.3g})",
            "median ≤ 0.1 ms, p99 ≤ 3× median, cold ≤ 10× median", ok))
    if ip:
        st = ip["step"]
        rows.append(summary.row("whole controller step, LBNMPC with IPOPT",
                                f"{st['median_ms']:.3g} ms median (p95 {st['p95_ms']:.3g}, "
                                f"p99 {st['p99_ms']:.3g}, max {st['max_ms']:.3g}, cold "
                                f"{st['first_step_ms']:.3g})"))
    best = min((nm[s] for s in nm if s != "ipopt"), key=lambda e: e["solve"]["median_ms"],
               default=None)
    if best is not None:
        name = next(s for s in nm if nm[s] is best)
        rows.append(summary.row(
            f"nominal NMPC solve vs do-mpc {dm['version']} (IPOPT), same run",
            f"`{name}` {best['solve']['median_ms']:.3g} ms (p95 {best['solve']['p95_ms']:.3g}, "
            f"p99 {best['solve']['p99_ms']:.3g}, max {best['solve']['max_ms']:.3g}, cold "
            f"{best['solve']['first_step_ms']:.3g}) vs do-mpc "
            f"{dm['timing']['median_ms']:.3g} ms (p95 {dm['timing']['p95_ms']:.3g}, p99 "
            f"{dm['timing']['p99_ms']:.3g}, max {dm['timing']['max_ms']:.3g}, cold "
            f"{dm['timing']['first_step_ms']:.3g}): {best['speedup_vs_dompc']:.0f}×",
            "≥ 10×", best["speedup_vs_dompc"] >= 10))
        # issue 26: our whole controller step against do-mpc's make_step (its solver call
        # and its bookkeeping), the fastest back-end by its step
        fast = min((nm[s] for s in nm if s != "ipopt"), key=lambda e: e["step"]["median_ms"])
        fname = next(s for s in nm if nm[s] is fast)
        rows.append(summary.row(
            f"nominal NMPC whole controller step vs do-mpc {dm['version']}'s step, same run "
            f"(issue 26)",
            f"`{fname}` {fast['step']['median_ms']:.3g} ms (p95 {fast['step']['p95_ms']:.3g}, "
            f"p99 {fast['step']['p99_ms']:.3g}, max {fast['step']['max_ms']:.3g}, cold "
            f"{fast['step']['first_step_ms']:.3g}) vs do-mpc {dm['timing']['median_ms']:.3g} "
            f"ms (p95 {dm['timing']['p95_ms']:.3g}, p99 {dm['timing']['p99_ms']:.3g}, max "
            f"{dm['timing']['max_ms']:.3g}, cold {dm['timing']['first_step_ms']:.3g}): "
            f"{fast['speedup_step_vs_dompc']:.0f}×",
            "≥ 100×", fast["speedup_step_vs_dompc"] >= 100))
    return rows


def print_tables(out: dict) -> None:
    m = out["machine"]
    print(f"# bench_mpc: {out['steps']} steps x {out['repeats']} runs, N = {out['N']}, "
          f"Ts = {out['Ts']} s; {m['nproc']} cores, load "
          f"{' '.join(f'{x:.2f}' for x in m['load_start'])} -> "
          f"{' '.join(f'{x:.2f}' for x in m['load_end'])}; casadi {m['casadi']}")
    for kind, title in (("lbnmpc", "LBNMPC tracking run (design of two_link.toml, learning, "
                                   "soft terminal)"),
                        ("nmpc", "nominal NMPC, the problem do-mpc solves")):
        print(f"\n## {title}\n")
        hdr = ("| solver | solve median [ms] | p95 | max | step median [ms] | iters | "
               "fallbacks | cost | rel. diff vs IPOPT |")
        if kind == "nmpc":
            hdr += " speed-up vs do-mpc |"
        print(hdr)
        print("|" + "---|" * (hdr.count("|") - 1))
        for s, e in out[kind].items():
            rel = e["cost_rel_diff_vs_ipopt"]
            row = (f"| {s} | {e['solve']['median_ms']:.3f} | {e['solve']['p95_ms']:.3f} | "
                   f"{e['solve']['max_ms']:.2f} | {e['step']['median_ms']:.3f} | "
                   f"{e['iterations_median']:.0f} | {e['fallbacks']} | "
                   f"{e['closed_loop_cost']:.6g} | "
                   f"{'—' if rel is None else f'{rel:+.1e}'} |")
            if kind == "nmpc":
                row += f" {e['speedup_vs_dompc']:.1f}x |"
            print(row)
        if kind == "nmpc":
            dm = out["dompc"]
            print(f"| do-mpc {dm['version']} (IPOPT) | {dm['timing']['median_ms']:.3f} | "
                  f"{dm['timing']['p95_ms']:.3f} | {dm['timing']['max_ms']:.2f} | — | — | "
                  f"{dm['n_failed']} failed | {dm['closed_loop_cost']:.6g} | — | 1.0x |")
    f = out["failure_check"]
    if f:
        print("\n## compiled core (sqp, jit=True) failure detection\n")
        print("| case | status | fallback |")
        print("|---|---|---|")
        for key in ("feasible_step", "impossible_step", "injected_step", "after_injected"):
            print(f"| {key} | {f[key]['status'][:70]} | {f[key]['fallback']} |")
        print(f"\nimpossible problem detected: {f['impossible_detected']}; "
              f"injected failure detected and recovered: {f['injected_detected']}")


if __name__ == "__main__":
    main()
