"""Plain-CasADi reference of the do-mpc peer's OCP (a cross-check, not a fast solver).

Same problem as ``dompc_manipulator`` (see ``_problem.py``): multiple shooting,
w = (x_0, u_0, x_1, u_1, ..., u_{N-1}, x_N), parameters (x_meas, x_r(0..N)),
g = (x_0 − x_meas, x_{k+1} − f_nominal(x_k, u_k)), bounds U on u_k and X on x_1..x_N.
``nlpsol("ipopt")`` is built once (SX, print_level 0); each step is warm-started from the
previous solution shifted by one stage (the last stage repeated), primal only — like
do-mpc, whose multipliers IPOPT ignores without ``warm_start_init_point``.

``python benchmarks/mpc_peers/casadi_reference.py --check`` runs both peers and compares
the first-step control (1e-4) and the closed-loop cost (0.1 %).
"""

from __future__ import annotations

import argparse
import json
import time

import casadi as ca
import numpy as np

try:
    from ._problem import closed_loop_cost, make_problem, reference, time_stats
except ImportError:
    from _problem import closed_loop_cost, make_problem, reference, time_stats

IPOPT_OPTS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}


def build_reference(prob, opts: dict | None = None):
    """``(solver, lbw, ubw, lbg, ubg, shift)`` for the OCP; ``shift(w)`` warm-starts."""
    N, nx, nu = prob.N, 4, 2
    f = prob.plant.f_nominal
    X = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
    U = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
    xm = ca.SX.sym("x_meas", nx)
    XR = ca.SX.sym("x_ref", nx, N + 1)
    Q, R, P = (ca.DM(m) for m in (prob.Q, prob.R, prob.P))
    J = 0
    g = [X[0] - xm]
    w, lbw, ubw = [], [], []
    for k in range(N):
        e = X[k] - XR[:, k]
        J += ca.bilin(Q, e, e) + ca.bilin(R, U[k], U[k])
        g.append(X[k + 1] - f(X[k], U[k]))
        w += [X[k], U[k]]
        xl, xu = ((-np.inf * np.ones(nx), np.inf * np.ones(nx)) if k == 0
                  else (prob.x_lb, prob.x_ub))
        lbw += [xl, prob.u_lb]
        ubw += [xu, prob.u_ub]
    eN = X[N] - XR[:, N]
    J += ca.bilin(P, eN, eN)
    w.append(X[N])
    lbw.append(prob.x_lb)
    ubw.append(prob.x_ub)
    nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g),
           "p": ca.vertcat(xm, ca.vec(XR))}
    solver = ca.nlpsol("ref", "ipopt", nlp, dict(IPOPT_OPTS if opts is None else opts))
    ng = nx * (N + 1)
    stage = nx + nu

    def shift(wopt):
        wopt = np.asarray(wopt, float).ravel()
        out = np.empty_like(wopt)
        out[:-stage - nx] = wopt[stage:-nx]           # stages 1..N-1 -> 0..N-2
        out[-stage - nx:-nu - nx] = wopt[-nx:]         # x_{N-1} <- x_N
        out[-nu - nx:-nx] = wopt[-nu - nx:-nx]         # u_{N-1} repeated
        out[-nx:] = wopt[-nx:]                         # x_N repeated
        return out

    return (solver, np.concatenate(lbw), np.concatenate(ubw), np.zeros(ng), np.zeros(ng),
            shift)


def run_casadi_reference(n_steps: int = 300, Ts: float = 0.01, N: int = 7,
                         seed: int = 0) -> dict:
    """Closed loop of the plain-CasADi NMPC; same keys as ``run_dompc`` (where meaningful).

    ``seed`` is unused (no noise); kept for the common signature.
    """
    prob = make_problem(Ts, N)
    p = prob.plant
    n_steps = int(n_steps)
    t0 = time.perf_counter()
    solver, lbw, ubw, lbg, ubg, shift = build_reference(prob)
    setup_s = time.perf_counter() - t0
    xs = np.zeros((n_steps + 1, 4))
    us = np.zeros((n_steps, 2))
    xs[0] = prob.x0
    t_step = np.zeros(n_steps)
    success, iters, status, fopt = [], [], [], []
    # Initial guess like do-mpc's set_initial_guess: x0 on every stage, u = 0.
    w0 = np.tile(np.r_[prob.x0, 0.0, 0.0], N)
    w0 = np.r_[w0, prob.x0]
    for j in range(n_steps):
        t0 = time.perf_counter()
        par = np.r_[xs[j], prob.x_ref(j).ravel()]  # vec(XR) stacks columns x_r(0), x_r(1), ..
        sol = solver(x0=w0, p=par, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        wopt = np.asarray(sol["x"]).ravel()
        us[j] = wopt[4:6]
        w0 = shift(wopt)
        t_step[j] = time.perf_counter() - t0
        st = solver.stats()
        success.append(bool(st["success"]))
        iters.append(int(st["iter_count"]))
        status.append(str(st["return_status"]))
        fopt.append(float(sol["f"]))
        xs[j + 1] = p.step(xs[j], us[j], p.theta_true)
    return {
        "peer": "casadi-reference", "casadi_version": ca.__version__,
        "nlpsol_opts": IPOPT_OPTS, "n_steps": n_steps, "Ts": prob.Ts, "N": prob.N,
        "seed": seed, "setup_s": setup_s, "timing": time_stats(t_step),
        "step_times_s": t_step.tolist(),
        "closed_loop_cost": closed_loop_cost(prob, xs, us),
        "u0_first": us[0].tolist(), "n_failed": int(sum(not s for s in success)),
        "success": success, "iter_count": iters, "return_status": status,
        "optimal_cost": fopt,
        "x": xs.tolist(), "u": us.tolist(),
        "x_ref": reference(np.arange(n_steps + 1) * prob.Ts).tolist(),
        "problem": prob.describe(),
    }


def cross_check(n_steps: int = 300, Ts: float = 0.01, N: int = 7) -> dict:
    """Run both peers; compare the first control (1e-4) and the closed-loop cost (0.1 %)."""
    try:
        from .dompc_manipulator import run_dompc
    except ImportError:
        from dompc_manipulator import run_dompc
    ref = run_casadi_reference(n_steps, Ts, N)
    out = {"reference": {k: ref[k] for k in ("closed_loop_cost", "u0_first", "timing",
                                               "n_failed")}}
    for name in ("quiet", "default"):
        d = run_dompc(n_steps, Ts, N, settings=name)
        du0 = float(np.max(np.abs(np.subtract(d["u0_first"], ref["u0_first"]))))
        rel = abs(d["closed_loop_cost"] - ref["closed_loop_cost"]) / ref["closed_loop_cost"]
        dx = float(np.max(np.abs(np.subtract(d["x"], ref["x"]))))
        du = float(np.max(np.abs(np.subtract(d["u"], ref["u"]))))
        out[f"dompc_{name}"] = {
            "closed_loop_cost": d["closed_loop_cost"], "u0_first": d["u0_first"],
            "timing": d["timing"], "n_failed": d["n_failed"],
            "max_abs_u0_diff": du0, "rel_cost_diff": rel,
            "max_abs_x_traj_diff": dx, "max_abs_u_traj_diff": du,
            "u0_ok_1e-4": du0 <= 1e-4, "cost_ok_0.1%": rel <= 1e-3,
        }
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-steps", type=int, default=300)
    ap.add_argument("--Ts", type=float, default=0.01)
    ap.add_argument("--N", type=int, default=7)
    ap.add_argument("--check", action="store_true", help="cross-check against do-mpc")
    a = ap.parse_args(argv)
    if a.check:
        out = cross_check(a.n_steps, a.Ts, a.N)
    else:
        r = run_casadi_reference(a.n_steps, a.Ts, a.N)
        out = {k: r[k] for k in ("peer", "casadi_version", "n_steps", "Ts", "N", "setup_s",
                                 "timing", "closed_loop_cost", "u0_first", "n_failed")}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
