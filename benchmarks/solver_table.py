"""The solver table of the docs: each kept back-end and where it wins, from the benchmarks.

Reads ``docs/results/bench_mpc.json`` (the manipulator's LBNMPC and do-mpc's nominal
NMPC, whole controller step, every back-end in the same run) and
``docs/results/bench_scale.json`` (the chain plant at growing nx, N) and writes
``docs/results/solver_table.md``: per back-end of :data:`lbnmpc.mpc.solvers.SOLVERS`
(``+jit``: the same with ``jit=True``), the step's median, p95, p99, max and the cold
first step on both problems, and the measurements where it is the fastest (or, for
IPOPT, the reference). ``python examples/update_readme_results.py`` copies the table
into ``docs/performance.md``; ``tests/test_solver_table.py`` fails when it drifts from
the JSON files. Run: ``python benchmarks/solver_table.py``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
sys.path.insert(0, str(ROOT))


def _fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.3g}"


def render(mpc: dict, scale: dict) -> str:
    """The markdown table (and its note) from the two result documents."""
    from lbnmpc.mpc.solvers import SOLVERS

    names = [s for s in mpc["solvers"] if s.split("+")[0] in SOLVERS]
    wins: dict[str, list[str]] = {s.split("+")[0]: [] for s in names}

    def fastest(res: dict, pool: list[str], metric: str) -> str | None:
        pool = [s for s in pool if s in res and res[s]["fallbacks"] == 0]
        return min(pool, key=lambda s: res[s]["step"][metric]) if pool else None

    converged = [s for s in names if s.split("+")[0] in ("sqp", "sqp-condensed")]
    anyone = [s for s in names if s.split("+")[0] not in ("ipopt", "auto")]
    for kind, label in (("lbnmpc", "manipulator LBNMPC"), ("nmpc", "do-mpc's NMPC")):
        res = mpc[kind]
        for metric, what in (("median_ms", "median"), ("p99_ms", "p99"),
                             ("first_step_ms", "cold first")):
            for pool, how in ((anyone, "step"), (converged, "converged step")):
                best = fastest(res, pool, metric)
                if best is not None:
                    flags = best.split("+")[1:]
                    how_run = " with " + ", ".join(
                        {"jit": "jit", "core": "cold start by the core"}[f] for f in flags
                    ) if flags else ""
                    wins[best.split("+")[0]].append(
                        f"{what} {how}, {label} ({res[best]['step'][metric]:.3g} ms{how_run})")
    for case in scale["cases"]:
        res = {s: v for s, v in case["solvers"].items()
               if s in ("sqp", "sqp-condensed") and v.get("fallbacks", 0) == 0}
        if res:
            best = min(res, key=lambda s: res[s]["step_median_ms"])
            wins[best].append(f"converged step, chain nx = {case['nx']}, N = {case['N']} "
                              f"({res[best]['step_median_ms']:.3g} ms)")
    lines = ["| back-end | LBNMPC step median / p95 / p99 / max [ms] | LBNMPC cold first "
             "step [ms] | NMPC step median / p99 [ms] | NMPC cold [ms] | fallbacks | "
             "fastest at |", "|---|---|---|---|---|---|---|"]
    for s in names:
        a, b = mpc["lbnmpc"][s], mpc["nmpc"][s]
        st, sn = a["step"], b["step"]
        base = s.split("+")[0]
        if "+" in s:
            won = f"(`{base}` with " + ", ".join(
                {"jit": "`jit=True`", "core": "`cold_start=\"core\"`"}[f]
                for f in s.split("+")[1:]) + ": see its row)"
        elif s == "ipopt":
            won = "the reference (exact Hessian; the cold start of every other back-end)"
        elif s == "auto":
            won = "picks `sqp` or `sqp-condensed` by the problem's size"
        else:
            won = "; ".join(wins[base]) or "nowhere"
        lines.append(
            f"| `{s}` | {_fmt(st['median_ms'])} / {_fmt(st['p95_ms'])} / "
            f"{_fmt(st.get('p99_ms'))} / {_fmt(st['max_ms'])} | {_fmt(st['first_step_ms'])} "
            f"| {_fmt(sn['median_ms'])} / {_fmt(sn.get('p99_ms'))} | "
            f"{_fmt(sn['first_step_ms'])} | {a['fallbacks'] + b['fallbacks']} | {won} |")
    m = mpc["machine"]
    lines += ["", f"Measured by `{mpc['command']}` ({mpc['steps']} steps × {mpc['repeats']} "
              f"runs, every back-end in the same run, interleaved; load "
              f"{m['load_start'][0]:.2f} → {m['load_end'][0]:.2f}) and `{scale['command']}`. "
              f"`rti` is one QP a step (cost +{mpc['lbnmpc']['rti']['cost_rel_diff_vs_ipopt']:.1e} "
              f"vs IPOPT on the LBNMPC run); the converged back-ends reach IPOPT's solution. "
              f"The cold first step is IPOPT's cold start unless `+core` (`cold_start=\"core\"`: "
              f"the core from the terminal controller's rollout, IPOPT only if that does not "
              f"converge). A back-end "
              f"fastest nowhere is removed (issue 28's rule; the removed ones and their "
              f"numbers: `lbnmpc.mpc.solvers.REMOVED`)."]
    return "\n".join(lines) + "\n"


def main() -> None:
    mpc = json.loads((RESULTS / "bench_mpc.json").read_text())
    scale = json.loads((RESULTS / "bench_scale.json").read_text())
    text = render(mpc, scale)
    (RESULTS / "solver_table.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
