"""Timing of the certificate of the decrease condition (ii) next to the sampled search.

Run: python benchmarks/bench_certify.py [--out results/bench_certify.json]

For each plant the terminal set is designed once (dlqr + eq. (8) + α by terminal_level);
then, in the same process, the median of several runs of

* ``terminal_level`` (samples + multistart IPOPT + bisection on α: the *search*), and
* ``certify_terminal`` at the designed α (branch and bound on interval arithmetic: the
  *certificate*), with its box counts,

plus one refutation run at twice the level where the search saw violations (when it did)
and one run of the certificate without the box-centred Taylor form (tests (a), (b), the
Hessian form around 0 and (d) only) to show what that form buys.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import casadi as ca
import numpy as np
import summary

from lbnmpc.plant import Plant
from lbnmpc.plants import chen_allgower, two_link_manipulator
from lbnmpc.terminal import certify_terminal, design_terminal, terminal_level


def pendulum() -> Plant:
    return Plant.from_continuous(
        lambda x, u, th: [x[1], -9.81 * ca.sin(x[0]) - th[0] * x[1] + u[0]],
        nx=2, nu=1, Ts=0.05, ntheta=1, theta_nominal=[0.3], theta_box=([0.1], [0.6]),
        X=([-2.5, -3], [2.5, 3]), U=([-10], [10]))


#: (name, plant, Q, R, tau, runs)
CASES = [
    ("chen_allgower", chen_allgower, 0.5 * np.eye(2), np.eye(1), 0.1, 5),
    ("pendulum", pendulum, np.eye(2), np.eye(1), 0.1, 5),
    ("two_link_manipulator", two_link_manipulator, 3000 * np.eye(4), np.eye(2), 30.0, 3),
]


def median_time(fn, runs: int):
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def counts(c) -> str:
    return (f"{c.n_boxes_processed:>7d} boxes (value {c.n_boxes_certified_by_value}, "
            f"Hessian@0 {c.n_boxes_certified_by_hessian}, Taylor@centre "
            f"{c.n_boxes_certified_by_taylor}, discarded {c.n_discarded}, bisected "
            f"{c.n_bisected}, open {c.open_boxes}), depth {c.max_depth_reached}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=summary.default_out("bench_certify"))
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    print(f"{'plant':<22}{'alpha':>11}  {'binding':<12}{'search [s]':>11}{'certify [s]':>12}"
          f"  result")
    notes = []
    for name, make, Q, R, tau, runs in CASES:
        plant = make()
        T = design_terminal(plant, Q, R, tau=tau)
        t_search, L = median_time(
            lambda plant=plant, T=T: terminal_level(plant, T.P, T.K, T.Q, T.R), runs)
        t_cert, c = median_time(lambda plant=plant, T=T: certify_terminal(T, plant), runs)
        print(f"{name:<22}{T.alpha:>11.5g}  {L.binding:<12}{t_search:>11.3f}{t_cert:>12.3f}"
              f"  {c.label}")
        rows.append(summary.row(
            f"certificate of (ii) at α vs the sampled α search, {name}",
            f"certify {t_cert:.3g} s ({c.label}, {c.n_boxes_processed} boxes), search "
            f"{t_search:.3g} s (same run)"))
        notes.append(f"  {name}: {counts(c)}; worst certified bound {c.worst_upper_bound:.3g}"
                     f" <= tol {c.tol:.3g}; search: {L.n_levels} levels "
                     f"({L.n_nlp_levels} with NLP), violation first seen at "
                     f"{L.decrease_violated_at}")
        if L.decrease_violated_at is not None:
            level = 2 * L.decrease_violated_at
            r = certify_terminal(T, plant, level=level)
            notes.append(f"  {name} at 2 x violated level {level:.5g}: {r.label} after "
                         f"{r.n_boxes_processed} boxes, {r.seconds:.3f} s")
        if name == "chen_allgower":
            b = certify_terminal(T, plant, taylor=False, max_boxes=200_000)
            notes.append(f"  {name} without the Taylor form at box centres: {b.label} after "
                         f"{b.n_boxes_processed} boxes, {b.seconds:.2f} s (best open bound "
                         f"{b.worst_open_bound:.3g})")
    print("\nmedian wall time; box counts of the certificate at alpha:")
    print("\n".join(notes))
    summary.write(args.out, "bench_certify", rows, {"notes": notes})


if __name__ == "__main__":
    main()
