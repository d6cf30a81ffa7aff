"""Whole controller step (warm start, Lemma-1 candidate, solve, residual check) per solver.

``python benchmarks/bench_step.py [--steps 600] [--repeats 3] [--jit]``: the paper's tracking
run on the `examples/two_link.toml` design with learning and the soft terminal constraint.
Prints the median over repeats of each run's median / p95 step time, next to the median
solver-call time, so the controller's own overhead is visible.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from lbnmpc import LBNMPC, paper_reference
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.spec import design_from_spec, load_spec

SPEC = Path(__file__).resolve().parents[1] / "examples" / "two_link.toml"


def run(design, solver: str, steps: int, jit: bool) -> tuple[float, float, float, float]:
    ref = paper_reference(design.plant, steps, design.N)
    c = LBNMPC(design, estimator=ConcurrentLearningEstimator(design.plant), reference=ref,
               soft="terminal", solver=solver, jit=jit)
    x = np.array([0.5, 0.2, 0.05, 0.1])
    ts = []
    for k in range(steps):
        t0 = time.perf_counter()
        u = c.step(x, k)
        ts.append(time.perf_counter() - t0)
        x = design.plant.simulate_step(x, u)
    ts = np.array(ts[1:])
    solve = np.array([h.solve_time for h in c.history[1:]])
    return (1e3 * np.median(ts), 1e3 * np.percentile(ts, 95), 1e3 * np.median(solve),
            float(sum(h.fallback for h in c.history)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jit", action="store_true", help="also the compiled variants")
    args = ap.parse_args()
    design = design_from_spec(load_spec(SPEC))
    cases = [("ipopt", False), ("sqp", False), ("rti", False)]
    if args.jit:
        cases += [("sqp", True), ("rti", True)]
    print("| solver | step median [ms] | step p95 [ms] | solve median [ms] | fallbacks |")
    print("|---|---|---|---|---|")
    for solver, jit in cases:
        rows = np.array([run(design, solver, args.steps, jit) for _ in range(args.repeats)])
        med = np.median(rows, axis=0)
        name = solver + ("+jit" if jit else "")
        print(f"| {name} | {med[0]:.3f} | {med[1]:.3f} | {med[2]:.3f} | {int(rows[:, 3].max())} |")


if __name__ == "__main__":
    main()
