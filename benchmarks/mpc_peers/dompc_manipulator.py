"""do-mpc peer for the MPC benchmark: the *nominal* NMPC of the two-link manipulator.

The OCP is defined once in ``_problem.py`` (also used by ``casadi_reference.py``):
a discrete-time do-mpc model ``x+ = p.f_nominal(x, u)``, stage cost
``|x − x_r|²_Q + |u|²_R``, terminal cost ``|x_N − x_r(N)|²_P``, U = [−5, 5]² and the box X
on x_1..x_N (``use_terminal_bounds=True``), the reference as a time-varying parameter;
no tube tightening and no terminal set. do-mpc's ``set_nl_cons`` only constrains the stage
pairs (x_k, u_k), k = 0..N−1, so the terminal ellipsoid on x_N is not posed here.
The rterm (Δu penalty) is set to zero explicitly (it is not part of the paper's cost).

Two configurations of do-mpc's IPOPT:

* ``settings="quiet"`` (default): ``ipopt.print_level=0, ipopt.sb='yes', print_time=False``;
* ``settings="default"``: do-mpc's defaults (no nlpsol options: IPOPT prints its iteration
  log; the log goes to /dev/null during the run so that ``__main__`` can print JSON).

In both cases the process' stdout/stderr file descriptors are redirected to /dev/null
once around model building and the whole loop (not per step), and do-mpc's Python
warnings are silenced. Timing is the wall time of ``mpc.make_step(x)`` (perf_counter).

Usage from another script::

    import sys, pathlib
    sys.path.insert(0, str(pathlib.Path("benchmarks").resolve()))  # dir holding mpc_peers
    from mpc_peers.dompc_manipulator import run_dompc
    res = run_dompc(n_steps=300, Ts=0.01, N=7)
    res["timing"]["median_ms"], res["closed_loop_cost"], res["x"], res["u"]

or from the shell: ``python benchmarks/mpc_peers/dompc_manipulator.py [--settings both]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
import warnings

import numpy as np

try:  # imported as part of the package (mpc_peers.dompc_manipulator) ...
    from ._problem import closed_loop_cost, make_problem, reference, time_stats
except ImportError:  # ... or run as a script from its own directory
    from _problem import closed_loop_cost, make_problem, reference, time_stats

QUIET_OPTS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}


@contextlib.contextmanager
def silenced(enabled: bool = True):
    """Redirect the C-level stdout/stderr (IPOPT's printf) to /dev/null; silence warnings."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def _import_dompc():
    with warnings.catch_warnings():  # optional-feature (ONNX, opcua, torch) import warnings
        warnings.simplefilter("ignore")
        import do_mpc
    return do_mpc


def build_dompc(prob, settings: str = "quiet"):
    """The do-mpc MPC object for ``prob`` (setup done, initial guess set)."""
    do_mpc = _import_dompc()
    p = prob.plant
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable(var_type="_x", var_name="x", shape=(4, 1))
    u = model.set_variable(var_type="_u", var_name="u", shape=(2, 1))
    xr = model.set_variable(var_type="_tvp", var_name="x_ref", shape=(4, 1))
    model.set_rhs("x", p.f_nominal(x, u))
    model.setup()

    mpc = do_mpc.controller.MPC(model)
    if settings == "quiet":
        nlpsol_opts = dict(QUIET_OPTS)
    elif settings == "default":
        nlpsol_opts = {}
    else:
        raise ValueError(f"settings must be 'quiet' or 'default', got {settings!r}")
    mpc.set_param(n_horizon=prob.N, t_step=prob.Ts, n_robust=0, store_full_solution=False,
                  use_terminal_bounds=True, nlpsol_opts=nlpsol_opts)
    e = x - xr
    lterm = e.T @ prob.Q @ e + u.T @ prob.R @ u
    mterm = e.T @ prob.P @ e
    mpc.set_objective(mterm=mterm, lterm=lterm)
    mpc.set_rterm(u=np.zeros((2, 1)))  # no Δu penalty (and no do-mpc "rterm not set" sleep)
    mpc.bounds["lower", "_x", "x"] = prob.x_lb
    mpc.bounds["upper", "_x", "x"] = prob.x_ub
    mpc.bounds["lower", "_u", "u"] = prob.u_lb
    mpc.bounds["upper", "_u", "u"] = prob.u_ub

    tvp = mpc.get_tvp_template()

    def tvp_fun(t_now):
        # do-mpc passes t0 as an array and accumulates t0 += t_step: round back to j.
        j = int(np.rint(float(np.asarray(t_now).ravel()[0]) / prob.Ts))
        xref = prob.x_ref(j)
        for k in range(prob.N + 1):
            tvp["_tvp", k, "x_ref"] = xref[k]
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    mpc.x0 = prob.x0
    mpc.u0 = np.zeros(2)
    mpc.set_initial_guess()
    return mpc


def run_dompc(n_steps: int = 300, Ts: float = 0.01, N: int = 7, seed: int = 0, *,
              settings: str = "quiet", quiet: bool = True) -> dict:
    """Closed-loop run of do-mpc's nominal NMPC on the true manipulator.

    Parameters
    ----------
    n_steps, Ts, N : closed-loop steps, sampling period [s], horizon.
    seed : unused (the run is deterministic: no noise); kept for a common signature.
    settings : "quiet" (IPOPT print_level 0, print_time False) or "default" (do-mpc's own).
    quiet : redirect stdout/stderr to /dev/null during build and loop.

    Returns
    -------
    dict with ``timing`` (first_step_ms, median/p95/max/mean over steps 2..n, in ms),
    ``setup_s`` (model + MPC build), ``step_times_s``, ``closed_loop_cost``, ``x``
    (n_steps+1 × 4), ``u`` (n_steps × 2), ``x_ref`` (n_steps+1 × 4), ``u0_first``,
    per-step ``success``/``iter_count``/``return_status``, and the problem description.
    """
    prob = make_problem(Ts, N)
    p = prob.plant
    do_mpc = _import_dompc()
    n_steps = int(n_steps)
    xs = np.zeros((n_steps + 1, 4))
    us = np.zeros((n_steps, 2))
    xs[0] = prob.x0
    t_step = np.zeros(n_steps)
    success, iters, status = [], [], []
    with silenced(quiet):
        t0 = time.perf_counter()
        mpc = build_dompc(prob, settings)
        setup_s = time.perf_counter() - t0
        for j in range(n_steps):
            xj = xs[j].reshape(4, 1)
            t0 = time.perf_counter()
            u = mpc.make_step(xj)
            t_step[j] = time.perf_counter() - t0
            st = mpc.solver_stats
            success.append(bool(st.get("success", False)))
            iters.append(int(st.get("iter_count", -1)))
            status.append(str(st.get("return_status", "")))
            us[j] = np.asarray(u, float).ravel()
            xs[j + 1] = p.step(xs[j], us[j], p.theta_true)
    return {
        "peer": "do-mpc", "do_mpc_version": do_mpc.__version__, "settings": settings,
        "nlpsol_opts": QUIET_OPTS if settings == "quiet" else {},
        "n_steps": n_steps, "Ts": prob.Ts, "N": prob.N, "seed": seed,
        "setup_s": setup_s, "timing": time_stats(t_step), "step_times_s": t_step.tolist(),
        "closed_loop_cost": closed_loop_cost(prob, xs, us),
        "u0_first": us[0].tolist(),
        "n_failed": int(sum(not s for s in success)),
        "success": success, "iter_count": iters, "return_status": status,
        "x": xs.tolist(), "u": us.tolist(),
        "x_ref": reference(np.arange(n_steps + 1) * prob.Ts).tolist(),
        "problem": prob.describe(),
    }


def _summary(res: dict) -> dict:
    keys = ("peer", "do_mpc_version", "settings", "nlpsol_opts", "n_steps", "Ts", "N",
            "setup_s", "timing", "closed_loop_cost", "u0_first", "n_failed")
    out = {k: res[k] for k in keys}
    out["iter_count_median"] = float(np.median(res["iter_count"]))
    out["iter_count_max"] = int(max(res["iter_count"]))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-steps", type=int, default=300)
    ap.add_argument("--Ts", type=float, default=0.01)
    ap.add_argument("--N", type=int, default=7)
    ap.add_argument("--settings", choices=("quiet", "default", "both"), default="both")
    ap.add_argument("--full", action="store_true", help="include the trajectories")
    a = ap.parse_args(argv)
    names = ("quiet", "default") if a.settings == "both" else (a.settings,)
    out = {}
    for name in names:
        res = run_dompc(a.n_steps, a.Ts, a.N, settings=name)
        out[name] = res if a.full else _summary(res)
    out["problem"] = make_problem(a.Ts, a.N).describe()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
