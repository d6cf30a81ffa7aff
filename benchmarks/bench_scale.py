"""How the offline design and the online step scale with the plant size and the horizon.

The plant is a chain of m coupled pendula (:func:`lbnmpc.plants.chain.pendulum_chain`:
nx = 2m, nu = m, θ = the damping of each link, Ts = 0.05 s). For each (nx, N):

* ``design(plant, Q = 10 I, R = I, N, verify=False)``, with the time of each stage from
  ``Design.diagnostics["seconds"]``;
* the LBNMPC (soft terminal constraint, θ̂ = θ0, regulation to the origin from
  ``q_i = 0.3 cos i``) for ``--steps`` closed-loop steps on the Euler plant at the true θ,
  once per solver, solvers interleaved, ``--repeats`` times. Timed: the *whole*
  ``LBNMPC.step`` (warm start, solve, checks), the first (cold, IPOPT-initialized) step
  excluded from median, p95 and p99 per run (then the median over the runs) and reported
  on its own (cold), with the largest step of all runs (max). IPOPT runs in the same
  process, interleaved, so the ratios ``IPOPT / solver`` compare like with like under
  the same load;
* the closed-loop cost ``Σ x'Qx + u'Ru`` and its relative difference to IPOPT's.

The growth exponents are least-squares slopes of ``log t`` against ``log nx`` (at the
smallest N) and against ``log N`` (at the smallest nx of the N sweep).

The machine is shared: absolute times are noisy (the load average is recorded at the
start and the end); the ratios against IPOPT from the same run are the robust numbers.

Usage::

    python benchmarks/bench_scale.py                # default sweep, a few minutes
    python benchmarks/bench_scale.py --full         # nx = 2..24 x N = 10, 20, 50
    python benchmarks/bench_scale.py --targets      # the sizes of issue 15's table
    python benchmarks/bench_scale.py --nx 4,12 --N 10,20 --solvers ipopt,sqp-condensed

The results file (``--out``, the format of ``benchmarks/summary.py``) ends with one row
per target of issue 15 for the default ``solver="auto"``: ≥ 5× IPOPT's whole step at
each size of the issue's table, ≤ 1 ms at nx = 12, N = 20, ≤ 3 ms at nx = 24, N = 10,
the closed-loop cost within 1e-4 of IPOPT's and no fallbacks.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import summary

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lbnmpc.design import design  # noqa: E402
from lbnmpc.mpc import LBNMPC  # noqa: E402
from lbnmpc.mpc.solvers import auto_solver  # noqa: E402
from lbnmpc.plants.chain import pendulum_chain  # noqa: E402

#: (nx, N) of the default sweep: nx = 2..24 at N = 10, N = 10..50 at nx = 4, and the
#: target point nx = 12, N = 20.
DEFAULT_CASES = ((2, 10), (4, 10), (8, 10), (12, 10), (16, 10), (24, 10), (4, 20), (4, 50),
                 (12, 20))
FULL_NX = (2, 4, 8, 12, 16, 24)
FULL_N = (10, 20, 50)
SOLVERS = ("ipopt", "sqp", "sqp-condensed", "auto")
#: The sizes of issue 15's table (nx, N): the default solver's targets are checked there.
TARGET_CASES = ((2, 10), (8, 10), (12, 10), (16, 10), (24, 10), (12, 20))


def make_case(nx: int, N: int):
    """The chain with nx states and its design (with the design's stage times)."""
    plant = pendulum_chain(nx // 2)
    t0 = time.perf_counter()
    d = design(plant, 10.0 * np.eye(plant.nx), np.eye(plant.nu), N, verify=False)
    wall = time.perf_counter() - t0
    return plant, d, wall


def closed_loop(c: LBNMPC, plant, steps: int) -> dict:
    """One regulation run; whole-step times [s] and the closed-loop cost."""
    c.reset()
    m = plant.nx // 2
    x = np.concatenate([0.3 * np.cos(np.arange(m)), np.zeros(m)])
    t = np.zeros(steps)
    cost = 0.0
    Q, R = c.data.Q, c.data.R
    for k in range(steps):
        t0 = time.perf_counter()
        u = c.step(x, k)
        t[k] = time.perf_counter() - t0
        cost += float(x @ Q @ x + u @ R @ u)
        x = np.asarray(plant.step(x, u, plant.theta_true), float).ravel()
    h = c.history
    return {"step": t[1:], "cold": float(t[0]), "cost": cost,
            "fallbacks": int(sum(i.fallback for i in h)),
            "iterations": float(np.median([i.iterations for i in h[1:]])),
            "fallback_statuses": [i.status[:120] for i in h if i.fallback][:3]}


def fit_exponent(x: list[float], y: list[float]) -> float | None:
    """Slope of log y against log x (None with fewer than two distinct x)."""
    if len(set(x)) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def run_case(nx: int, N: int, solvers: tuple[str, ...], steps: int, repeats: int,
             dense_max_nx: int) -> dict:
    try:
        plant, d, wall = make_case(nx, N)
    except ValueError as exc:  # e.g. RemainderDivergenceError: no sound tube this long
        return {"nx": nx, "N": N, "design_error": f"{type(exc).__name__}: {exc}"[:300]}
    stages = {k: float(v) for k, v in d.diagnostics["seconds"].items()}
    ctrls: dict[str, LBNMPC] = {}
    build: dict[str, float] = {}
    skipped = []
    for s in solvers:
        if s == "sqp" and nx > dense_max_nx:
            skipped.append(s)  # condensing in SX takes seconds to build and ms per step
            continue
        t0 = time.perf_counter()
        ctrls[s] = LBNMPC(d, solver=s, soft="terminal")
        build[s] = time.perf_counter() - t0
    runs: dict[str, list[dict]] = {s: [] for s in ctrls}
    for _ in range(repeats):
        for s, c in ctrls.items():  # interleaved: load drift hits every solver
            runs[s].append(closed_loop(c, plant, steps))
    out: dict = {"nx": nx, "N": N, "design_s": wall, "design_stages_s": stages,
                 "auto_picks": auto_solver(ctrls[next(iter(ctrls))].built), "skipped": skipped,
                 "solvers": {}}
    base = runs.get("ipopt")
    for s, rs in runs.items():
        med = float(np.median([np.median(r["step"]) for r in rs])) * 1e3
        p95 = float(np.median([np.percentile(r["step"], 95) for r in rs])) * 1e3
        cost = float(np.median([r["cost"] for r in rs]))
        p99 = float(np.median([np.percentile(r["step"], 99) for r in rs])) * 1e3
        mx = float(max(np.max(r["step"]) for r in rs)) * 1e3
        cold = float(np.median([r["cold"] for r in rs])) * 1e3
        e = {"step_median_ms": med, "step_p95_ms": p95, "step_p99_ms": p99,
             "step_max_ms": mx, "step_cold_ms": cold, "closed_loop_cost": cost,
             "fallbacks": max(r["fallbacks"] for r in rs),
             "iterations_median": float(np.median([r["iterations"] for r in rs])),
             "fallback_statuses": rs[0]["fallback_statuses"], "build_s": build[s]}
        if base:
            b_med = float(np.median([np.median(r["step"]) for r in base])) * 1e3
            b_cost = float(np.median([r["cost"] for r in base]))
            e["speedup_vs_ipopt"] = b_med / med
            e["cost_rel_diff_vs_ipopt"] = (cost - b_cost) / b_cost
        out["solvers"][s] = e
    return out


def exponents(cases: list[dict]) -> dict:
    """Growth exponents in nx (at the smallest N) and in N (at the smallest nx swept)."""
    res: dict = {"nx": {}, "N": {}}
    if not cases:
        return res
    n0 = min(c["N"] for c in cases)
    by_nx = sorted((c for c in cases if c["N"] == n0), key=lambda c: c["nx"])
    ns = {c["nx"] for c in cases}
    nx0 = min((nx for nx in ns if len({c["N"] for c in cases if c["nx"] == nx}) > 1),
              default=None)
    by_n = sorted((c for c in cases if c["nx"] == nx0), key=lambda c: c["N"])
    for key, group, var in (("nx", by_nx, "nx"), ("N", by_n, "N")):
        res[key]["at"] = {"N": n0} if key == "nx" else {"nx": nx0}
        res[key]["design"] = fit_exponent([c[var] for c in group],
                                          [c["design_s"] for c in group])
        for s in {s for c in group for s in c["solvers"]}:
            pts = [(c[var], c["solvers"][s]["step_median_ms"]) for c in group
                   if s in c["solvers"]]
            res[key][s] = fit_exponent([p[0] for p in pts], [p[1] for p in pts])
    return res


def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = out["cases"]
    ex = out["exponents"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for ax, key in zip(axes[:2], ("nx", "N"), strict=True):
        at = ex[key].get("at", {})
        fixed, val = next(iter(at.items())) if at else (None, None)
        group = sorted((c for c in cases if fixed and c[fixed] == val), key=lambda c: c[key])
        for s in out["solvers"]:
            pts = [(c[key], c["solvers"][s]["step_median_ms"]) for c in group
                   if s in c["solvers"]]
            if pts:
                slope = ex[key].get(s)
                lab = f"{s} (slope {slope:.2f})" if slope is not None else s
                ax.loglog(*zip(*pts, strict=True), "o-", label=lab)
        if group:  # ticks at the measured sizes, plain numbers (log ticks overlapped)
            from matplotlib.ticker import NullFormatter, ScalarFormatter

            ax.set_xticks(sorted({c[key] for c in group}))
            ys = [c["solvers"][s]["step_median_ms"] for c in group for s in c["solvers"]]
            ax.set_yticks([t for t in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100)
                           if min(ys) / 1.5 <= t <= max(ys) * 1.5])
            for axis in (ax.xaxis, ax.yaxis):
                axis.set_major_formatter(ScalarFormatter())
                axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("state dimension nx [-]" if key == "nx" else "horizon N [steps]")
        ax.set_ylabel("controller step, median [ms]")
        ax.set_title(f"online step vs {key} ({fixed} = {val})")
        ax.grid(True, which="both", alpha=0.3)
        if group:
            ax.legend(fontsize=8)
    ax = axes[2]
    n0 = ex["nx"].get("at", {}).get("N")
    group = sorted((c for c in cases if c["N"] == n0), key=lambda c: c["nx"])
    names = sorted({k for c in group for k in c["design_stages_s"] if k != "total"})
    bottom = np.zeros(len(group))
    xs = np.arange(len(group))
    for name in names:
        v = np.array([c["design_stages_s"].get(name, 0.0) for c in group])
        ax.bar(xs, v, bottom=bottom, label=name)
        bottom += v
    ax.set_xticks(xs, [str(c["nx"]) for c in group])
    ax.set_xlabel("state dimension nx [-]")
    ax.set_ylabel("design time [s]")
    ax.set_title(f"offline design by stage (N = {n0})")
    # headroom above the tallest bar for the legend, so that it hides no bar
    ax.set_ylim(0, 1.8 * max(float(bottom.max(initial=0.0)), 1e-3))
    ax.legend(fontsize=7, loc="upper center", ncol=2)
    fig.suptitle("bench_scale: chain of pendula, LBNMPC soft terminal; "
                 f"{out['machine']['nproc']} shared cores, load "
                 f"{out['machine']['load_start'][0]:.1f}→{out['machine']['load_end'][0]:.1f}",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_tables(out: dict) -> None:
    m = out["machine"]
    print(f"# bench_scale: {out['steps']} steps x {out['repeats']} runs; {m['nproc']} cores, "
          f"load {' '.join(f'{x:.2f}' for x in m['load_start'])} -> "
          f"{' '.join(f'{x:.2f}' for x in m['load_end'])}; casadi {m['casadi']}\n")
    print("| nx | N | design [s] | dominant stage [s] | auto picks | solver | step median "
          "[ms] | p95 | IPOPT/solver | cost rel. diff | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for c in out["cases"]:
        st = {k: v for k, v in c["design_stages_s"].items() if k != "total"}
        dom = max(st, key=st.get)
        for s, e in c["solvers"].items():
            sp = e.get("speedup_vs_ipopt")
            rel = e.get("cost_rel_diff_vs_ipopt")
            print(f"| {c['nx']} | {c['N']} | {c['design_s']:.2f} | {dom} {st[dom]:.2f} | "
                  f"{c['auto_picks']} | {s} | {e['step_median_ms']:.3f} | "
                  f"{e['step_p95_ms']:.3f} | {'—' if sp is None else f'{sp:.1f}x'} | "
                  f"{'—' if rel is None else f'{rel:+.1e}'} | {e['fallbacks']} |")
    print("\ngrowth exponents (slope of log t):", json.dumps(out["exponents"]))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="nx = 2..24 x N = 10, 20, 50")
    ap.add_argument("--targets", action="store_true",
                    help="only the sizes of issue 15's table (the targets' rows)")
    ap.add_argument("--nx", default=None, help="comma-separated nx (even), with --N")
    ap.add_argument("--N", default=None, help="comma-separated horizons, with --nx")
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dense-max-nx", type=int, default=12,
                    help="skip the condensed 'sqp' above this nx (seconds to build)")
    ap.add_argument("--out", default=summary.default_out("bench_scale"))
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "bench_scale.png"))
    a = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    if a.nx or a.N:
        nxs = [int(v) for v in (a.nx or "4").split(",")]
        Ns = [int(v) for v in (a.N or "10").split(",")]
        cases = [(nx, N) for nx in nxs for N in Ns]
    elif a.targets:
        cases = list(TARGET_CASES)
    elif a.full:
        cases = [(nx, N) for N in FULL_N for nx in FULL_NX]
    else:
        cases = list(DEFAULT_CASES)
    solvers = tuple(a.solvers.split(","))
    load_start = os.getloadavg()
    t_all = time.perf_counter()
    results: list[dict] = []
    failed: list[dict] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # guarantee-loss warnings are in the statuses
        for nx, N in cases:
            r = run_case(nx, N, solvers, a.steps, a.repeats, a.dense_max_nx)
            if "design_error" in r:
                print(f"[bench_scale] nx={nx} N={N}: design failed: {r['design_error']}")
                failed.append(r)
                continue
            results.append(r)
            print(f"[bench_scale] nx={nx} N={N}: design {r['design_s']:.2f} s, " + ", ".join(
                f"{s} {e['step_median_ms']:.2f} ms" for s, e in r["solvers"].items()),
                flush=True)
    out = {"benchmark": "bench_scale", "steps": a.steps, "repeats": a.repeats,
           "solvers": list(solvers), "cases": results, "design_failures": failed,
           "exponents": exponents(results),
           "machine": {"nproc": os.cpu_count(), "platform": platform.platform(),
                       "python": platform.python_version(), "casadi": ca.__version__,
                       "load_start": load_start, "load_end": os.getloadavg(),
                       "wall_s": time.perf_counter() - t_all}}
    print_tables(out)
    plot(out, Path(a.figure))
    print(f"\nwrote {a.figure}")
    rows = summary_rows(out)
    for r in rows:
        print(f"| {r['what']} | {r['measured']} | {r['target']} | "
              f"{'—' if r['holds'] is None else ('yes' if r['holds'] else 'no')} |")
    summary.write(a.out, "bench_scale", rows, out, argv)
    return out


def summary_rows(out: dict, solver: str = "auto") -> list[dict]:
    """One row per target of issue 15, for ``solver`` (the default), from ``out``."""
    rows = []
    by = {(c["nx"], c["N"]): c for c in out["cases"]}
    timed = [c for c in out["cases"] if solver in c["solvers"] and "ipopt" in c["solvers"]]
    for nx, N in TARGET_CASES:
        c = by.get((nx, N))
        if c is None or solver not in c["solvers"] or "ipopt" not in c["solvers"]:
            continue
        e = c["solvers"][solver]
        rows.append(summary.row(
            f"whole LBNMPC step vs IPOPT, chain nx = {nx}, N = {N} (`{solver}` → "
            f"`{c['auto_picks']}`)",
            f"{e['step_median_ms']:.3f} ms vs {c['solvers']['ipopt']['step_median_ms']:.3f} ms:"
            f" {e['speedup_vs_ipopt']:.1f}×", "≥ 5×", e["speedup_vs_ipopt"] >= 5))
    for (nx, N), limit in (((12, 20), 1.0), ((24, 10), 3.0)):
        c = by.get((nx, N))
        if c is not None and solver in c["solvers"]:
            e = c["solvers"][solver]
            rows.append(summary.row(f"whole LBNMPC step median, chain nx = {nx}, N = {N}",
                                    f"{e['step_median_ms']:.3f} ms (p95 {e['step_p95_ms']:.3f}, "
                                    f"p99 {e['step_p99_ms']:.3f}, max {e['step_max_ms']:.3f}, "
                                    f"cold {e['step_cold_ms']:.3f})",
                                    f"≤ {limit:g} ms", e["step_median_ms"] <= limit))
    if timed:
        worst = max(abs(c["solvers"][solver]["cost_rel_diff_vs_ipopt"]) for c in timed)
        rows.append(summary.row("closed-loop cost vs IPOPT, every size run",
                                f"largest relative difference {worst:.1e}", "≤ 1e-4",
                                worst <= 1e-4))
        fb = sum(c["solvers"][solver]["fallbacks"] for c in timed)
        rows.append(summary.row(f"fallbacks of `{solver}` (soft-terminal LBNMPC, every size)",
                                f"{fb}", "0", fb == 0))
    m = out["machine"]
    rows.append(summary.row("load average (1 min) at start → end of the run",
                            f"{m['load_start'][0]:.2f} → {m['load_end'][0]:.2f} on "
                            f"{m['nproc']} cores"))
    return rows


if __name__ == "__main__":
    main()
