"""A figure like the paper's Fig. 4: estimates of p5, p7 and their errors over time.

The manipulator tracks the paper's reference ``x_d(t)`` under a dlqr feedback (the MPC is
not needed to exercise the estimator); a short exciting window at the start provides the
finite excitation of Remark 9 (``--excite 0`` for the paper's reference alone — then the
regressor columns q̇2 and tanh q̇2 are nearly collinear and no gradient-type estimator
separates p5 from p7 in reasonable time; see the printed stack conditioning). CL
(concurrent learning, eq. 42), the gradient estimator (eq. 40 alone) and RLS run on the
same data.

Run: ``python examples/estimator_fig4.py [--out results] [--seconds 30] [--excite 2]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lbnmpc.estimator import (  # noqa: E402
    ConcurrentLearningEstimator,
    GradientEstimator,
    RLSEstimator,
    steps_to_relative_error,
)
from lbnmpc.plants import two_link_manipulator  # noqa: E402


def paper_reference(t):
    return np.array([0.5 * np.sin(0.5 * t), 0.5 * np.cos(0.5 * t),
                     0.25 * np.cos(0.5 * t), -0.25 * np.sin(0.5 * t)])


def excitation(t, amp=1.5):
    w = 2 * np.pi
    return amp * np.array([np.sin(w * t) / w, np.sin(1.3 * w * t) / (1.3 * w),
                           np.cos(w * t), np.cos(1.3 * w * t)])


def run(seconds: float, excite: float, noise: float, seed: int = 0):
    plant = two_link_manipulator()
    A, B = plant.jacobians()
    K = -np.asarray(control.dlqr(A, B, 3000 * np.eye(4), np.eye(2))[0])
    ests = {"concurrent learning": ConcurrentLearningEstimator(plant),
            "gradient (no stack)": GradientEstimator(plant),
            "RLS (λ = 0.98)": RLSEstimator(plant)}
    rng = np.random.default_rng(seed)
    x = np.array([0.5, 0.2, 0.05, 0.1])
    meas = lambda x: x + noise * rng.standard_normal(4)  # noqa: E731
    xm = meas(x)
    for e in ests.values():
        e.update(xm)
    N = int(round(seconds / plant.Ts))
    for k in range(N):
        t = k * plant.Ts
        r = paper_reference(t) + (excitation(t) if t < excite else 0.0)
        u = np.clip(K @ (x - r), -5, 5)
        x = plant.simulate_step(x, u)
        xm = meas(x)
        for e in ests.values():
            e.update(xm, u)
    return plant, ests


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results", help="output directory (default ./results)")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--excite", type=float, default=2.0,
                    help="length of the exciting window [s] (0: paper reference only)")
    ap.add_argument("--noise", type=float, default=0.0, help="measurement noise σ")
    args = ap.parse_args(argv)
    plant, ests = run(args.seconds, args.excite, args.noise)
    th = plant.theta_true
    t = np.arange(next(iter(ests.values())).history.shape[0]) * plant.Ts

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    styles = {"concurrent learning": "-", "gradient (no stack)": "--", "RLS (λ = 0.98)": ":"}
    for name, est in ests.items():
        h = est.history
        for j in range(plant.ntheta):
            axes[0, j].plot(t, h[:, j], styles[name], label=name, lw=1.6)
            axes[1, j].semilogy(t, np.maximum(np.abs(h[:, j] - th[j]), 1e-16), styles[name],
                                label=name, lw=1.6)
        s = steps_to_relative_error(h, th)
        extra = ""
        if isinstance(est, ConcurrentLearningEstimator):
            extra = (f", stack rank {est.stack_rank}, λmin/λmax = "
                     f"{est.stack_min_eig / max(est.stack.lambda_max, 1e-300):.2e}")
        print(f"{name:22s} θ̂ = {np.array2string(est.theta_hat, precision=6)}; steps to 1 %: "
              f"{'never' if s is None else s}{extra}")
    for j, lab in enumerate(plant.theta_names):
        axes[0, j].axhline(th[j], color="k", lw=0.8, alpha=0.6, label="true value")
        axes[0, j].set_ylabel(f"estimate of {lab}")
        axes[1, j].set_ylabel(f"|error of {lab}|")
        axes[1, j].set_xlabel("time [s]")
        for ax in axes[:, j]:
            if args.excite > 0:
                ax.axvspan(0, args.excite, color="0.9", zorder=0)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    window = f"exciting window 0–{args.excite:g} s (shaded), then" if args.excite > 0 else ""
    fig.suptitle(f"Estimates of p5, p7 from θ0 = {tuple(plant.theta_nominal.tolist())}: "
                 f"{window} tracking x_d(t); Ts = {plant.Ts} s, μ = 0.2, σ = {args.noise:g}",
                 fontsize=10)
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "estimator_fig4.png"
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
