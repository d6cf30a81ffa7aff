"""Timing of the terminal design on the manipulator (median of 5 runs).

Run: python benchmarks/bench_terminal.py [--out results/bench_terminal.json]

Rows: the full design (linearize + dlqr + eq. (8) + α by sampling/NLP/bisection), its
pieces, the LMI design, the continuous-time Chen–Allgöwer design, and verify_invariance
with 1e5 samples (sampling + multistart NLP). Target: full manipulator design < 5 s on 2
cores.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

import numpy as np
import summary

from lbnmpc.plants import chen_allgower, two_link_manipulator
from lbnmpc.terminal import (
    design_terminal,
    linearize,
    lqr_gain,
    terminal_level,
    terminal_penalty,
)
from lbnmpc.tubes import bound_disturbance, mrpi_outer

RUNS = 5


def bench(fn, runs: int = RUNS) -> tuple[float, float, object]:
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=summary.default_out("bench_terminal"))
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    arm = two_link_manipulator()
    ca = chen_allgower()
    Q, R = 3000 * np.eye(4), np.eye(2)
    # The paper's τ (the longest α search; the README's row): explicit, since the
    # default is default_tau(Q).
    tau = 1e-6
    A, B = linearize(arm)
    K = lqr_gain(A, B, Q, R)
    P = terminal_penalty(A, B, K, Q, R, tau=tau)
    T = design_terminal(arm, Q, R, tau=tau)
    T_lmi = design_terminal(arm, Q, R, method="lmi", tau=tau)
    W = bound_disturbance(arm, seed=0).W  # over the plant's X, U and Θ

    rows = [
        ("linearize (CasADi AD)", lambda: linearize(arm)),
        ("lqr_gain (dlqr)", lambda: lqr_gain(A, B, Q, R)),
        ("terminal_penalty (eq. 8)", lambda: terminal_penalty(A, B, K, Q, R, tau=tau)),
        ("terminal_level (alpha)", lambda: terminal_level(arm, P, K, Q, R)),
        ("design_terminal, LQR (full)", lambda: design_terminal(arm, Q, R, tau=tau)),
        ("design_terminal, LMI (full)", lambda: design_terminal(arm, Q, R, method="lmi", tau=tau)),
        ("design_terminal, Chen-Allgower (cont.)",
         lambda: design_terminal(ca, 0.5 * np.eye(2), np.eye(1), time="continuous",
                                 kappa=0.95)),
        ("verify_invariance 1e5, LQR Omega",
         lambda: T.verify_invariance(arm, n_samples=100_000)),
        ("verify_invariance 1e5, LMI Omega",
         lambda: T_lmi.verify_invariance(arm, n_samples=100_000)),
        ("verify_invariance 1e5, no NLP",
         lambda: T.verify_invariance(arm, n_samples=100_000, optimize=False)),
        ("mrpi_outer(A + B K_terminal, W, 1e-5)",
         lambda: mrpi_outer(A + B @ K, W, eps=1e-5, reduce_order=10)),
    ]
    print(f"cores available: {os.cpu_count()}, affinity: {len(os.sched_getaffinity(0))}")
    print(f"{'step':42s} {'median [s]':>11s} {'min [s]':>9s}  result")
    measured = {}
    for name, fn in rows:
        med, mn, out = bench(fn)
        if hasattr(out, "alpha"):
            extra = f"alpha={out.alpha:.4g}"
            lev = getattr(out, "level", out)
            if hasattr(lev, "binding"):
                extra += f" ({lev.binding}, {lev.n_levels} levels, {lev.n_nlp_levels} with NLP)"
        elif hasattr(out, "error_bound"):
            extra = f"s={out.s}, error bound={out.error_bound:.3g}"
        elif hasattr(out, "passed"):
            extra = f"passed={out.passed}, worst margin={out.worst_margin:.4g}"
        else:
            extra = ""
        print(f"{name:42s} {med:11.4f} {mn:9.4f}  {extra}")
        measured[name] = (med, mn, extra)

    def cell(name: str) -> str:
        med, mn, extra = measured[name]
        return f"{med:.3g} s median (min {mn:.3g}); {extra}"

    summary.write(args.out, "bench_terminal", [
        summary.row(f"terminal design alone (linearize, dlqr, eq. 8, α search), manipulator, "
                    f"τ = {tau:g} (the paper's: the longest search)",
                    cell("design_terminal, LQR (full)"), "< 5 s",
                    measured["design_terminal, LQR (full)"][0] < 5),
        summary.row("`verify_invariance`, 10⁵ samples + NLP", cell(
            "verify_invariance 1e5, LQR Omega")),
        summary.row("mRPI outer bound (ε = 1e-5), terminal-gain A_K",
                    cell("mrpi_outer(A + B K_terminal, W, 1e-5)"), "< 0.1 s",
                    measured["mrpi_outer(A + B K_terminal, W, 1e-5)"][0] < 0.1),
    ], {"runs": RUNS, "rows": [{"what": k, "median_s": v[0], "min_s": v[1], "note": v[2]}
                               for k, v in measured.items()]})


if __name__ == "__main__":
    main()
