"""Benchmark of the estimators: cost of one update and steps to 1 % error.

Run: ``python benchmarks/bench_estimator.py [--quick] [--out results/bench_estimator.json]``.

* Cost: median over several ``timeit`` runs of one ``update`` at p = 2, n = 4 (the
  manipulator), the CL stack full (q = 20), on data with excitation throughout (the CL's
  worst case: a novel point almost every sample, so the replacement search runs) and after
  the excitation stopped (the steady case).
* Steps to 1 %: the first step after which ``||θ̂ − θ|| ≤ 0.01 ||θ0 − θ||`` for good, from
  θ0 = (0.6, 1.8) to θ = (1.1, 2.35), on the same closed-loop data for every estimator.
  Scenarios: a 3 s exciting window then regulation to 0 ("finite excitation"); the paper's
  reference with a 2 s exciting window; the paper's reference alone.
"""

from __future__ import annotations

import argparse
import statistics
import timeit

import numpy as np
import summary

from lbnmpc.estimator import (
    ConcurrentLearningEstimator,
    GradientEstimator,
    RLSEstimator,
    steps_to_relative_error,
)
from lbnmpc.plants import two_link_manipulator
from lbnmpc.terminal import lqr_gain

X0 = np.array([0.5, 0.2, 0.05, 0.1])


def excitation(t, amp=1.5):
    w = 2 * np.pi
    return amp * np.array([np.sin(w * t) / w, np.sin(1.3 * w * t) / (1.3 * w),
                           np.cos(w * t), np.cos(1.3 * w * t)])


def paper_reference(t):
    return np.array([0.5 * np.sin(0.5 * t), 0.5 * np.cos(0.5 * t),
                     0.25 * np.cos(0.5 * t), -0.25 * np.sin(0.5 * t)])


def simulate(plant, K, N, window, track):
    x = X0.copy()
    X, U = [x], []
    for k in range(N):
        t = k * plant.Ts
        r = paper_reference(t) if track else np.zeros(4)
        if window[0] <= k < window[1]:
            r = r + excitation(t)
        u = np.clip(K @ (x - r), -5, 5)
        x = plant.simulate_step(x, u)
        X.append(x)
        U.append(u)
    return np.array(X), np.array(U)


def feed(est, X, U, start=0, stop=None):
    stop = len(U) if stop is None else stop
    if start == 0:
        est.update(X[0])
    for k in range(start, stop):
        est.update(X[k + 1], U[k])
    return est


def estimators(plant):
    return {
        "CL (min_eig, scale-inv. λ_Z)": lambda: ConcurrentLearningEstimator(plant),
        "CL (min_eig, paper λ_Z=1+λmax)": lambda: ConcurrentLearningEstimator(
            plant, lambda_rule="paper"),
        "CL (rank rule, Remark 9)": lambda: ConcurrentLearningEstimator(
            plant, selection="rank"),
        "gradient (no stack)": lambda: GradientEstimator(plant),
        "gradient (paper λ_Z)": lambda: GradientEstimator(plant, lambda_rule="paper"),
        "RLS (forgetting 0.98)": lambda: RLSEstimator(plant),
    }


def time_update(make, X, U, warm, n, runs):
    """Median µs per update over ``runs`` timeit runs of ``n`` consecutive updates."""
    base = feed(make(), X, U, 0, warm)
    times = []
    for _ in range(runs):
        est = base.copy()
        k = [warm]

        def one(est=est, k=k):
            est.update(X[k[0] + 1], U[k[0]])
            k[0] += 1

        times.append(timeit.timeit(one, number=n) / n * 1e6)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and runs")
    ap.add_argument("--out", default=summary.default_out("bench_estimator"))
    args = ap.parse_args(argv)
    costs: dict[str, tuple[float, float]] = {}
    plant = two_link_manipulator()
    A, B = plant.jacobians()
    K = lqr_gain(A, B, 3000 * np.eye(4), np.eye(2))
    N = 2000 if args.quick else 6000
    runs = 3 if args.quick else 7

    print("## Cost of one update (p = 2, n = 4, stack q = 20), median of "
          f"{runs} timeit runs of 1000 updates")
    Xe, Ue = simulate(plant, K, 3000, (0, 3000), track=False)  # exciting throughout
    Xq, Uq = simulate(plant, K, 3000, (0, 300), track=False)  # excitation stops at 3 s
    makers = {"CL (min_eig)": lambda: ConcurrentLearningEstimator(plant),
              "CL (rank)": lambda: ConcurrentLearningEstimator(plant, selection="rank"),
              "gradient": lambda: GradientEstimator(plant),
              "RLS": lambda: RLSEstimator(plant)}
    print(f"| {'estimator':<14} | {'exciting data [µs]':>18} | {'after excitation [µs]':>21} |")
    print(f"|{'-' * 16}|{'-' * 20}:|{'-' * 23}:|")
    for name, make in makers.items():
        te = time_update(make, Xe, Ue, 1000, 1000, runs)
        tq = time_update(make, Xq, Uq, 1000, 1000, runs)
        print(f"| {name:<14} | {te:18.1f} | {tq:21.1f} |")
        costs[name] = (te, tq)
    t_sim = timeit.timeit(lambda: plant.simulate_step(X0, np.zeros(2)), number=2000) / 2000
    print(f"(for scale: one plant.simulate_step costs {t_sim * 1e6:.1f} µs)\n")

    scenarios = {
        "finite excitation (3 s window, then x → 0)": dict(window=(0, 300), track=False),
        "paper reference + 2 s exciting window": dict(window=(0, 200), track=True),
        "paper reference only": dict(window=(0, 0), track=True),
    }
    th = plant.theta_true
    print(f"## Steps to 1 % error, θ0 = {tuple(plant.theta_nominal.tolist())} → "
          f"θ = {tuple(th.tolist())}, "
          f"Ts = {plant.Ts} s, {N} steps")
    for title, sc in scenarios.items():
        X, U = simulate(plant, K, N, sc["window"], sc["track"])
        print(f"\n### {title}")
        print(f"| {'estimator':<32} | {'steps to 1 %':>12} | {'final rel. error':>16} | "
              f"{'stack λmin/λmax':>15} | {'stack rate':>10} |")
        print(f"|{'-' * 34}|{'-' * 13}:|{'-' * 17}:|{'-' * 16}:|{'-' * 11}:|")
        for name, make in estimators(plant).items():
            est = feed(make(), X, U)
            s = steps_to_relative_error(est.history, th, 0.01)
            e = np.linalg.norm(est.history - th, axis=1)
            cond = rate = ""
            if isinstance(est, ConcurrentLearningEstimator) and est.stack.lambda_max > 0:
                cond = f"{est.stack_min_eig / est.stack.lambda_max:.2e}"
                rate = f"{est.asymptotic_contraction:.6f}"
            steps = "never" if s is None else str(s)
            print(f"| {name:<32} | {steps:>12} | {e[-1] / e[0]:16.2e} | {cond:>15} | "
                  f"{rate:>10} |")
    print("\n'stack rate' = 1 − k_I λ_min(S)/λ_Z per step once z_f → 0 (Theorem 2's factor).")

    # The paper's λ_Z = 1 + λ_max(Z) makes the rate depend on the units of z ∝ Ts.
    print("\n## λ_Z rule vs sampling period (finite excitation, 3 s window, 60 s)")
    print(f"| {'Ts [s]':>7} | {'λ_max(S)':>9} | {'paper: steps':>12} | {'paper: final':>12} | "
          f"{'scale-inv.: steps':>17} | {'scale-inv.: final':>17} |")
    print(f"|{'-' * 8}:|{'-' * 10}:|{'-' * 13}:|{'-' * 13}:|{'-' * 18}:|{'-' * 18}:|")
    for Ts in (0.002, 0.01, 0.05):
        pl = two_link_manipulator(Ts=Ts)
        A, B = pl.jacobians()
        Kt = lqr_gain(A, B, 3000 * np.eye(4), np.eye(2))
        n = int(round((20.0 if args.quick else 60.0) / Ts))
        X, U = simulate(pl, Kt, n, (0, int(round(3.0 / Ts))), track=False)
        row = []
        for rule in ("paper", "scale_invariant"):
            est = feed(ConcurrentLearningEstimator(pl, lambda_rule=rule), X, U)
            s = steps_to_relative_error(est.history, th, 0.01)
            e = np.linalg.norm(est.history - th, axis=1)
            row += ["never" if s is None else str(s), f"{e[-1] / e[0]:.2e}"]
        print(f"| {Ts:7.3f} | {est.stack.lambda_max:9.2e} | {row[0]:>12} | {row[1]:>12} | "
              f"{row[2]:>17} | {row[3]:>17} |")
    worst = max(max(v) for k, v in costs.items() if k.startswith("CL"))
    summary.write(args.out, "bench_estimator", [
        summary.row("concurrent-learning update (p = 2, n = 4, stack 20)",
                    f"{min(min(v) for k, v in costs.items() if k.startswith('CL')):.3g}–"
                    f"{worst:.3g} µs median (exciting / steady data, both selection rules)",
                    "< 50 µs", worst < 50),
    ], {"update_us": {k: {"exciting": v[0], "steady": v[1]} for k, v in costs.items()}},
        argv)


if __name__ == "__main__":
    main()
