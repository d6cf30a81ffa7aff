"""Our terminal ingredients for the manipulator next to the paper's printed A, B, K, P, α.

Run: python examples/compare_paper_terminal.py

Checks numerically what DESIGN.md claims about the printed numbers (Section 4):
* A, B are the continuous-time Jacobians at the *true* (p5, p7);
* K is the continuous-time LQR gain for Q/R = 30000 (not 3000), in the u = −K x sign
  convention, and P is that Riccati solution divided by 100;
* that K has a pole near −1189 rad/s, so its Euler loop needs Ts < 2/1189 s;
* with U = [−5, 5]² the input condition alone caps α for the printed P, K far below 1.34.
"""

from __future__ import annotations

import control
import numpy as np

from lbnmpc.plants import two_link_manipulator
from lbnmpc.terminal import constraint_level, design_terminal, linearize, lmi_terminal

PAPER_A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, -4.62, 2.59], [0, 0, 10.32, -23.39]])
PAPER_B = np.array([[0, 0], [0, 0], [0.34, -0.75], [-0.75, 6.78]])
PAPER_P = np.array([[307.70, 0.73, 6.86, 0.76], [0.73, 300.39, 0.72, 0.34],
                    [6.86, 0.72, 6.49, 0.72], [0.76, 0.34, 0.72, 0.33]])
PAPER_K = np.array([[173.20, -1.02, 163.89, -0.60], [1.02, 173.20, 1.46, 169.98]])
PAPER_ALPHA = 1.34


def show(name: str, M) -> None:
    print(f"{name} =")
    print(np.array2string(np.atleast_2d(M), precision=4, suppress_small=True,
                          max_line_width=110))


def main() -> None:
    np.set_printoptions(linewidth=110)
    arm = two_link_manipulator()
    Q, R = 3000 * np.eye(4), np.eye(2)

    print("=" * 78)
    print(f"1. Linearization (paper eq. (7)) — Ts = {arm.Ts} s")
    Ac, Bc = linearize(arm, theta=arm.theta_true, time="continuous")
    show("continuous-time A at true (p5, p7)", Ac)
    show("paper's A", PAPER_A)
    show("continuous-time B at true (p5, p7)", Bc)
    show("paper's B", PAPER_B)
    print(f"max |A − A_paper| = {np.abs(Ac - PAPER_A).max():.4f}, "
          f"max |B − B_paper| = {np.abs(Bc - PAPER_B).max():.4f} (printed to 2 decimals)")
    A0c, _ = linearize(arm, time="continuous")
    print(f"at the nominal guess θ0 instead: A[3,3] = {A0c[3, 3]:.2f} (paper {PAPER_A[3, 3]})")

    print("=" * 78)
    print("2. The printed K and P: continuous-time LQR for Q/R = 30000, P = Riccati/100")
    for q in (3000.0, 30000.0):
        Kc, S, E = control.lqr(Ac, Bc, q * np.eye(4), np.eye(2))
        print(f"-- control.lqr(A, B, {q:g} I, I):")
        show("   K (u = −K x)", Kc)
        print(f"   max |K − K_paper| = {np.abs(Kc - PAPER_K).max():.3f}, "
              f"max |S/100 − P_paper| = {np.abs(S / 100 - PAPER_P).max():.3f}, "
              f"sign pattern equal: {bool(np.all(np.sign(np.round(Kc, 2)) == np.sign(PAPER_K)))}")
    Kc, S, E = control.lqr(Ac, Bc, 30000 * np.eye(4), np.eye(2))
    show("Riccati S (Q = 30000 I) / 100", S / 100)
    show("paper's P", PAPER_P)
    fast = float(np.min(E.real))
    print(f"closed-loop poles of the paper's K: {np.round(np.sort(E.real), 1)} rad/s; the Euler "
          f"loop is stable only for Ts < 2/{-fast:.0f} = {2 / -fast * 1e3:.2f} ms")
    Ad, Bd = linearize(arm, theta=arm.theta_true)
    rho = np.max(np.abs(np.linalg.eigvals(Ad + Bd @ (-PAPER_K))))
    print(f"at our Ts = {arm.Ts} s: spectral radius of I + Ts (A − B K_paper) = {rho:.2f} "
          f"(> 1: unstable)")
    a_in, facet, _ = constraint_level(PAPER_P, -PAPER_K, None, arm.U)
    print(f"input condition (i) alone for the printed P, K and U = [−5, 5]²: "
          f"α <= {a_in:.3g} (binding {facet}); printed α = {PAPER_ALPHA}")

    print("=" * 78)
    print("3. Ours: discrete time (dlqr, eq. (8), τ = 1e-6), nominal θ0, X and U of the plant")
    T = design_terminal(arm, Q, R, tau=1e-6)  # the paper's τ
    show("A (Euler, θ0)", T.A)
    show("B", T.B)
    show("K (u = u_e + K (x − x_e))", T.K)
    show("P", T.P)
    lev = T.level
    print(f"α = {T.alpha:.6g}  (binding: {lev.binding}; α from (i) = {lev.alpha_constraints:.6g}"
          f" at '{[n for n, a in lev.facet_alphas if a == lev.alpha_constraints][0]}', (ii) "
          f"first violated at {lev.decrease_violated_at})")
    print(f"half-widths of Ω: {T.ellipsoid_halfwidths()}; volume det(αP⁻¹)^½ = {T.volume():.4g}")

    print("=" * 78)
    print("4. The level against τ (eq. (8)); LQR route vs the LMI route (K, P from one SDP)")
    print(f"{'tau':>8} | {'LQR alpha':>11} {'binds':>11} {'volume':>10} | "
          f"{'LMI alpha':>11} {'binds':>11} {'volume':>10}")
    for tau in (1e-6, 1e-2, 1.0, 100.0):
        a = design_terminal(arm, Q, R, tau=tau)
        b = design_terminal(arm, Q, R, tau=tau, method="lmi")
        print(f"{tau:8.0e} | {a.alpha:11.4g} {a.level.binding:>11} {a.volume():10.3g} | "
              f"{b.alpha:11.4g} {b.level.binding:>11} {b.volume():10.3g}")
    print("(α is in the units of each P, so only the volumes compare across routes)")

    print("=" * 78)
    print("5. Region volume det(αP⁻¹)^½ under the linear constraints (i) only, τ = 1e-6")
    A, B = T.A, T.B
    a_lqr, f_lqr, _ = constraint_level(T.P, T.K, arm.X, arm.U)
    v_lqr = np.sqrt(np.linalg.det(a_lqr * np.linalg.inv(T.P)))
    res = lmi_terminal(A, B, Q, R, arm.X, arm.U, tau=1e-6)
    a_lmi, f_lmi, _ = constraint_level(res.P, res.K, arm.X, arm.U)
    v_lmi = np.sqrt(np.linalg.det(a_lmi * np.linalg.inv(res.P)))
    print(f"LQR/Lyapunov: {v_lqr:.4g} (binding {f_lqr});  LMI: {v_lmi:.4g} (binding {f_lmi}); "
          f"ratio {v_lmi / v_lqr:.3g}; largest contractive ellipsoid {res.volume_contractive:.4g}")
    L = design_terminal(arm, Q, R, method="lmi", tau=1e-6)
    show("LMI K", L.K)
    print(f"LMI Ω half-widths: {L.ellipsoid_halfwidths()} (X: ±π/2, ±π/2, ±1, ±1); with (ii): "
          f"volume {L.volume():.4g}, binding {L.level.binding} ({L.level.binding_facet})")


if __name__ == "__main__":
    main()
