"""Tubes of the paper's manipulator in the (q̇1, q̇2) plane.

Left: the tube gain K_tube = dlqr(A, B, I, 10 I) (gentle), box W. Middle: the terminal
gain dlqr(A, B, 3000 I, I) of the paper's weights, box W, with the mRPI outer bound C_∞.
Right: the same gain with the parallelotope W (``W_zonotope``). Each panel shows X, the
tightened sets X ⊖ C_k and the cross-sections C_k for k = 1..N (N = 7).

    python examples/plot_tubes.py [output.png]
"""

from __future__ import annotations

import sys

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from lbnmpc.plants import two_link_manipulator  # noqa: E402
from lbnmpc.tubes import bound_disturbance, mrpi_outer, reachable_tube, tighten  # noqa: E402

N = 7
DIMS = (2, 3)


def main(out: str = "plot_tubes.png") -> None:
    arm = two_link_manipulator()
    A, B = arm.jacobians()
    db = bound_disturbance(arm, zonotope=True)
    print(f"W half-widths {db.W.radius} (sampled max {db.sampled_max}, margin {db.margin})")
    K_tube = -np.asarray(control.dlqr(A, B, np.eye(4), 10 * np.eye(2))[0])
    K_term = -np.asarray(control.dlqr(A, B, 3000 * np.eye(4), np.eye(2))[0])
    cases = {
        "K_tube = dlqr(I, 10 I), box W": (K_tube, db.W),
        "K = dlqr(3000 I, I), box W": (K_term, db.W),
        "K = dlqr(3000 I, I), parallelotope W": (K_term, db.W_zonotope),
    }
    fig, axes = plt.subplots(1, 3, figsize=(18, 6))
    cmap = plt.get_cmap("viridis")
    for ax, (title, (K, W)) in zip(axes, cases.items(), strict=True):
        AK = A + B @ K
        tube = reachable_tube(AK, W, N)
        T = tighten(arm.X, arm.U, K, tube, state_names=arm.state_names,
                    input_names=arm.input_names)
        arm.X.plot(ax, dims=DIMS, facecolor="0.85", alpha=1.0, label="X")
        for k in range(1, N + 1):
            T.X[k].plot(ax, dims=DIMS, facecolor="none", edgecolor=cmap(k / N), alpha=1.0,
                        linewidth=1.0, label="X ⊖ C_k" if k == N else None)
        for k in range(N, 0, -1):
            tube[k].plot(ax, dims=DIMS, facecolor=cmap(k / N), alpha=0.6,
                         label="C_k" if k == N else None)
        rho = np.max(np.abs(np.linalg.eigvals(AK)))
        if rho < 0.995:  # the gentle gain's slow pole needs ~10^5 terms: skip C_∞ there
            m = mrpi_outer(AK, W)
            m.set.plot(ax, dims=DIMS, facecolor="none", edgecolor="r", linestyle="--",
                       alpha=1.0, label=f"C_∞ outer (s={m.s}, {1e3 * m.seconds:.0f} ms)")
        print(f"{title}: offsets_x at N {T.offsets_x[N, :4]}, offsets_u at N "
              f"{T.offsets_u[N, :2]}, margins at N {T.margins[N]}")
        ax.set_title(f"{title}\nN = {N}, spectral radius {rho:.4f}", fontsize=10)
        ax.set_xlabel("q̇1 [rad/s]")
        ax.set_ylabel("q̇2 [rad/s]")
        ax.set_aspect("equal")
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
