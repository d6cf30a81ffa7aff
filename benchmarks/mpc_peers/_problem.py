"""The nominal-NMPC benchmark problem shared by the peer implementations.

One definition, used by both ``dompc_manipulator`` (do-mpc) and ``casadi_reference``
(plain CasADi), so that the two solve exactly the same OCP:

* model: the paper's two-link manipulator, Euler step at the *nominal* θ0 = (0.6, 1.8),
  ``x+ = p.f_nominal(x, u)``; the closed loop runs on the true plant
  ``x+ = p.step(x, u, p.theta_true)`` with θ_true = (1.1, 2.35), no noise;
* cost: ``Σ_{k=0}^{N-1} |x_k − x_r(k)|²_Q + |u_k|²_R + |x_N − x_r(N)|²_P`` with
  Q = 3000 I4, R = I2 and P from the discrete Lyapunov equation of the LQR-closed loop
  ``A_K' P A_K − P = −(Q + K'RK + 1e-6 I)``, ``K = −dlqr(A, B, Q, R)`` at the origin;
* constraints: ``u_k ∈ U = [−5, 5]²`` (k = 0..N−1), ``x_k ∈ X`` (|q| ≤ π/2, |q̇| ≤ 1) for
  k = 1..N (x_0 is the measured state and is not bounded); no tube tightening and no
  terminal set (nominal NMPC);
* reference ``x_d(t) = (0.5 sin 0.5t, 0.5 cos 0.5t, 0.25 cos 0.5t, −0.25 sin 0.5t)``,
  ``x_r(k) = x_d((j + k) Ts)`` at closed-loop step j, k = 0..N;
* x0 = (0.5, 0.2, 0.05, 0.1).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from lbnmpc.plants import two_link_manipulator

X0 = (0.5, 0.2, 0.05, 0.1)


def reference(t):
    """``x_d(t)`` for scalar or array ``t``; returns shape ``(4,)`` or ``(len(t), 4)``."""
    t = np.asarray(t, dtype=float)
    w = 0.5 * t
    return np.stack([0.5 * np.sin(w), 0.5 * np.cos(w), 0.25 * np.cos(w), -0.25 * np.sin(w)],
                    axis=-1)


@dataclass(frozen=True)
class Problem:
    plant: object
    Ts: float
    N: int
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K: np.ndarray
    x_lb: np.ndarray
    x_ub: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    x0: np.ndarray

    def x_ref(self, j: int) -> np.ndarray:
        """Reference over the horizon at closed-loop step j: shape ``(N + 1, 4)``."""
        return reference((j + np.arange(self.N + 1)) * self.Ts)

    def describe(self) -> dict:
        return {
            "plant": "lbnmpc.plants.two_link_manipulator(Ts) (Euler, eq. 49)",
            "prediction_model": "p.f_nominal, theta_nominal = "
                                f"{list(map(float, self.plant.theta_nominal))}",
            "true_plant": "p.step(x, u, p.theta_true), theta_true = "
                          f"{list(map(float, self.plant.theta_true))}",
            "Ts": self.Ts, "N": self.N, "Q": "3000*I4", "R": "I2",
            "P": "dlyap(A_K' P A_K - P = -(Q + K'RK + 1e-6 I)), K = -dlqr(A,B,Q,R)",
            "P_eigs": np.linalg.eigvalsh(self.P).tolist(),
            "U": [self.u_lb.tolist(), self.u_ub.tolist()],
            "X (on x_1..x_N)": [self.x_lb.tolist(), self.x_ub.tolist()],
            "terminal_constraint": None, "tightening": None,
            "x0": self.x0.tolist(),
            "reference": "x_d(t) = (0.5 sin 0.5t, 0.5 cos 0.5t, 0.25 cos 0.5t, "
                         "-0.25 sin 0.5t), x_r(k) = x_d((j+k) Ts)",
            "closed_loop_cost": "sum_{j=0}^{n_steps-1} |x_j - x_d(j Ts)|_Q^2 + |u_j|_R^2",
        }


def make_problem(Ts: float = 0.01, N: int = 7) -> Problem:
    if int(N) != N or N < 1:
        raise ValueError(f"N must be a positive integer, got {N!r}")
    p = two_link_manipulator(Ts=Ts)
    A, B = p.jacobians()
    Q = 3000.0 * np.eye(4)
    R = np.eye(2)
    K_lqr, _, _ = control.dlqr(A, B, Q, R)
    K = -np.asarray(K_lqr)
    AK = A + B @ K
    # scipy solves a X a' - X + q = 0; with a = A_K' this is A_K' P A_K - P + q = 0.
    P = solve_discrete_lyapunov(AK.T, Q + K.T @ R @ K + 1e-6 * np.eye(4))
    P = 0.5 * (P + P.T)
    return Problem(plant=p, Ts=float(Ts), N=int(N), Q=Q, R=R, P=P, K=K,
                   x_lb=np.asarray(p.X.lb, float), x_ub=np.asarray(p.X.ub, float),
                   u_lb=np.asarray(p.U.lb, float), u_ub=np.asarray(p.U.ub, float),
                   x0=np.array(X0, float))


def closed_loop_cost(prob: Problem, xs: np.ndarray, us: np.ndarray) -> float:
    """``Σ_j |x_j − x_d(j Ts)|²_Q + |u_j|²_R`` over the ``len(us)`` applied steps."""
    n = len(us)
    e = xs[:n] - reference(np.arange(n) * prob.Ts)
    return float(np.einsum("ij,jk,ik->", e, prob.Q, e) + np.einsum("ij,jk,ik->", us, prob.R, us))


def time_stats(t: np.ndarray) -> dict:
    """Per-step wall-time statistics in ms; the first (build/cold) step is excluded."""
    t = np.asarray(t, float) * 1e3
    rest = t[1:] if len(t) > 1 else t
    return {"first_step_ms": float(t[0]),
            "median_ms": float(np.median(rest)),
            "p95_ms": float(np.percentile(rest, 95)),
            "p99_ms": float(np.percentile(rest, 99)),
            "max_ms": float(np.max(rest)),
            "mean_ms": float(np.mean(rest)),
            "n_timed": int(len(rest))}
