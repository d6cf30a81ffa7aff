"""Peer comparison: lbnmpc's contraction tube against ampyc's ``NonlinearRMPC`` tube.

Run: ``python benchmarks/bench_contraction_peer.py [--reps 15] [--out-dir docs/results]``
(ampyc from the ``bench`` extra: ``pip install -e '.[bench]'``; without it the script
prints why and exits 0 without writing anything).

Both libraries compute a quadratic incremental Lyapunov function ``|x - z|_P`` with a gain
``u = v + K (x - z)`` from LMIs at the vertices of a Jacobian hull (Bayer, Bürger &
Allgöwer, ECC 2013): ``(A_i + B K)' P (A_i + B K) <= rho^2 P``. They differ in what the
user gives and in what is optimized:

* lbnmpc (:func:`lbnmpc.tubes.contraction_tube`) encloses the Jacobians itself (interval
  arithmetic, :func:`~lbnmpc.tubes.contraction.jacobian_hull`), searches rho on
  ``RHO_GRID`` and, per rho, minimizes the largest share of a facet's room taken at stage N
  (scaled coordinates); the tube grows from 0: ``s_k = wbar (1 - rho^k) / (1 - rho)``.
* ampyc (``NonlinearRMPC.compute_tightening(rho)``) takes **exactly two** A matrices and one
  B matrix by hand (``sys.diff_A[0]``, ``sys.diff_A[1]``, ``sys.diff_B[0]``), a fixed rho
  from the user, and the disturbance as the state-dependent bound ``w = G x`` at the
  vertices of X; it minimizes ``(50 sum gamma_x + sum gamma_u + (nx + nu) gamma_w) /
  (2 (1 - rho))`` with ``E >= I`` (plant coordinates). Its tube is the RPI level set
  ``|x - z|_P <= delta = wbar / (1 - rho)``, the same tightening ``c_j delta`` at every
  stage (the initial state is constrained by ``|x_0 - z_0|_P <= delta``).

Posed identically for both
--------------------------
* dynamics: the plant's discrete-time nominal model (lbnmpc's ``f_nominal``, Euler); ampyc
  gets that function as its ``f`` (it does not discretize);
* Jacobian hull: the vertices of lbnmpc's certified ``jacobian_hull`` over X x U are given
  to ampyc as ``diff_A``/``diff_B`` (both plants have a 2-vertex hull with a constant B,
  the only hull ampyc's method accepts);
* W: the same box. ampyc reads the disturbance only as ``G @ X.V`` (G times the vertices
  of X); for a box W and a box X both symmetric about 0, ``G = diag(w_half / x_half)``
  makes those points exactly the vertices of W;
* X, U as the same rows ``H x <= h`` (lbnmpc's ``as_polytope``), N = 10;
* rho: ampyc is run at every rho of lbnmpc's grid (a user's sweep, as ampyc asks for one
  rho); "ampyc (best rho)" is the rho whose tube, as ampyc tightens, takes the smallest
  share of the binding bound.

Plants: (1) ``lbnmpc.plants.pendulum()`` over ``|q| <= 2.5``, ``|q_dot| <= 3``, the
plant's ``|u| <= 10``, W from ``bound_disturbance`` (the damping's uncertainty); (2) ampyc's
own example (``ampyc.params.NonlinearRMPCParams``: the segway, dt = 0.1, ``|theta| <= 30
deg``, ``|theta_dot| <= 45 deg``, ``|u| <= 5``, W = G X with its ``G = diag(0, dt mu_bar)``),
posed in lbnmpc with ``Plant.from_discrete``; its hand-given vertices are compared with
lbnmpc's certified ones. The CSTR is not posed: its hull has 16 vertices and ampyc's
method takes exactly two.

Timing: one process; per repetition, interleaved, per plant: lbnmpc ``contraction_tube``
(hull computed), ampyc ``compute_tightening`` at its best rho (one SDP, hull given),
lbnmpc with the hull given, ampyc's sweep over the grid. Median, p95, max over ``--reps``;
the cold first call of each in a fresh process (after the imports; import time reported
apart). ampyc is timed on ``compute_tightening`` only (its constructor also builds the
CasADi MPC problem, which is not the tube).

Criteria (fixed before the run; each verdict is written, a "no" is kept)
-------------------------------------------------------------------------
Per plant:

* C1 tightening: lbnmpc's stage-N tightening of its binding bound, as a share of that
  bound's room at the equilibrium, is no larger than ampyc's (best rho, ampyc's own
  tightening ``c_j wbar / (1 - rho)``).
* C2 tightening, same radius convention: no larger than ampyc's metric either when ampyc's
  P, K, rho are given lbnmpc's stage-N radius ``s_N`` (rho chosen for that: this isolates
  the metric from the RPI-versus-growing-tube convention).
* C3 design time, same task: lbnmpc's median with the hull given is within 2x of the
  median of ampyc's sweep over the same rho grid (the hull given to both).
* C4 design time, one call: lbnmpc's median (hull computed, rho searched) is within 2x of
  the median of a single ampyc ``compute_tightening`` at a known rho.
* C5 soundness: each tube's rate, recomputed from its P and K at the hull's vertices
  (``vertex_rate``), is at most the rate it claims x (1 + 1e-6), and the sampled
  contraction ratio over X x U (``sample_contraction``) is at most 1 + 1e-6.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import io
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from lbnmpc.plant import Plant
from lbnmpc.plants import pendulum
from lbnmpc.sets import Box, as_polytope
from lbnmpc.tubes import bound_disturbance
from lbnmpc.tubes.contraction import (
    RHO_GRID,
    JacobianHull,
    contraction_tube,
    jacobian_hull,
    sample_contraction,
    vertex_rate,
)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
NAME = "bench_contraction_peer"
N = 10
REPS = 15
TIME_FACTOR = 2.0
SOUND_RTOL = 1e-6
N_SAMPLES = 20000
PLANTS = ("pendulum", "segway")
AMPYC_DEFAULT_RHO = 0.6     # NonlinearRMPC._init_problem's default

#: ampyc's example (ampyc.params.NonlinearRMPCParams.sys defaults), checked against ampyc
SEGWAY = {"dt": 0.1, "k": 4.0, "g": 9.81, "l": 1.3, "c": 1.5, "mu_bar": 0.7,
          "theta_max": float(np.deg2rad(30)), "theta_dot_max": float(np.deg2rad(45)),
          "u_max": 5.0}

CRITERIA = {
    "C1": "lbnmpc's stage-N tightening of its binding bound (share of the room) <= "
          "ampyc's (best rho over the grid, ampyc's own tightening c_j wbar/(1-rho))",
    "C2": "same, with ampyc's P, K, rho given lbnmpc's stage-N radius s_N "
          "(rho chosen for that)",
    "C3": "lbnmpc's median design time with the hull given <= 2 x the median of ampyc's "
          "sweep over the same rho grid (hull given to both)",
    "C4": "lbnmpc's median design time (hull computed, rho searched) <= 2 x the median of "
          "one ampyc compute_tightening at a known rho",
    "C5": "each tube's vertex rate <= its claimed rho x (1 + 1e-6) and its sampled "
          "contraction ratio <= 1 + 1e-6",
}


# ----------------------------------------------------------------------------- problem
@dataclass(frozen=True)
class Case:
    """One plant posed for both libraries."""

    name: str
    plant: Plant
    X: Box
    U: Box
    W: Box
    G: np.ndarray          # ampyc's disturbance map: G @ vertices(X) = vertices(W)
    note: str


def segway_step(x, u, dt=SEGWAY["dt"], k=SEGWAY["k"], g=SEGWAY["g"], l=SEGWAY["l"],
                c=SEGWAY["c"]):
    """ampyc's ``_segway_f`` (params_rnmpc.py), written out so lbnmpc's side needs no ampyc."""
    return ca.vertcat(x[0] + dt * x[1],
                      x[1] + dt * (-k * x[0] - c * x[1] + ca.sin(x[0]) * g / l + u[0]))


def case(name: str) -> Case:
    """The posed problem ``name`` (``"pendulum"`` or ``"segway"``)."""
    if name == "pendulum":
        p = pendulum()
        X = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))
        U = p.U
        W = bound_disturbance(p, X, U).W
        half = np.maximum(np.abs(W.lb), np.abs(W.ub))
        G = np.diag(half / X.ub)
        return Case(name, p, X, U, W, G, "lbnmpc.plants.pendulum(); W = bound_disturbance")
    if name == "segway":
        s = SEGWAY
        X = Box(np.array([-s["theta_max"], -s["theta_dot_max"]]),
                np.array([s["theta_max"], s["theta_dot_max"]]))
        U = Box(np.array([-s["u_max"]]), np.array([s["u_max"]]))
        p = Plant.from_discrete(lambda x, u: segway_step(x, u), nx=2, nu=1, Ts=s["dt"],
                                X=X, U=U, name="segway", state_names=("theta", "theta_dot"),
                                input_names=("u",))
        G = np.array([[0.0, 0.0], [0.0, s["dt"] * s["mu_bar"]]])
        w = np.abs(G) @ X.ub             # G X for the box X: the box of half-widths |G| x_half
        W = Box(-w, w)
        return Case(name, p, X, U, W, G, "ampyc's NonlinearRMPCParams example; W = G X")
    raise ValueError(f"unknown plant {name!r}; one of {PLANTS}")


def bound_names(c: Case) -> list[str]:
    """Names of X's and U's rows (lbnmpc's as_polytope order), e.g. ``q <= 2.5``."""
    p = c.plant
    out = []
    for names, S, n in ((p.state_names, c.X, p.nx), (p.input_names, c.U, p.nu)):
        P = as_polytope(S, "S", n)
        for hrow, hb in zip(P.H, P.h, strict=True):
            i = int(np.argmax(np.abs(hrow)))
            out.append(f"{names[i]} <= {hb:.6g}" if hrow[i] > 0 else f"{names[i]} >= {-hb:.6g}")
    return out


def rooms(c: Case) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``H_x, r_x, H_u, r_u``: the rows of X and U and each row's room at the equilibrium."""
    p = c.plant
    Xp, Up = as_polytope(c.X, "X", p.nx), as_polytope(c.U, "U", p.nu)
    return Xp.H, Xp.h - Xp.H @ p.x_e, Up.H, Up.h - Up.H @ p.u_e


def tube_record(c: Case, rho: float, wbar: float, radius: float, cx, cu,
                convention: str) -> dict[str, Any]:
    """Per-bound stage-N tightening ``c_j radius`` and its share of the room."""
    _, rx, _, ru = rooms(c)
    coef = np.concatenate([np.ravel(cx), np.ravel(cu)])
    room = np.concatenate([rx, ru])
    tight = coef * radius
    share = tight / room
    names = bound_names(c)
    j = int(np.argmax(share))
    return {"rho": float(rho), "wbar": float(wbar), "radius_N": float(radius),
            "radius_convention": convention,
            "bounds": [{"bound": n, "coef": float(a), "room": float(r), "tightening": float(t),
                        "share": float(s)} for n, a, r, t, s in
                       zip(names, coef, room, tight, share, strict=True)],
            "binding": names[j], "share": float(share[j])}


# ----------------------------------------------------------------------------- lbnmpc
def lbnmpc_design(c: Case, hull: JacobianHull | None = None):
    """lbnmpc's tube (the hull computed inside unless given): its ellipsoids, the scalar
    tube ``s_k`` ampyc's is too (the difference-inclusion sets lbnmpc takes by default
    for nx <= 3 are tighter still, and ampyc has no counterpart to compare them with)."""
    return contraction_tube(c.plant, c.W, N, c.X, c.U, hull=hull, ldi=False)


def lbnmpc_record(c: Case, tube=None) -> dict[str, Any]:
    """lbnmpc's numbers for ``c`` (recomputed when ``tube`` is None)."""
    t = lbnmpc_design(c) if tube is None else tube
    rec = tube_record(c, t.rho, t.wbar, float(t.s[N]), t.c_x, t.c_u,
                      "s_N = wbar (1 - rho^N) / (1 - rho) (tube grows from 0)")
    tried = [{k: v for k, v in d.items() if isinstance(v, bool | int | float | str)}
             for d in t.tried]
    rec.update({"rho_lmi": float(t.rho_lmi), "n_sdp": len(t.tried), "tried": tried,
                "P": t.P.tolist(), "K": t.K.tolist()})
    return rec


def hull_record(hull: JacobianHull) -> dict[str, Any]:
    return {"label": hull.label, "n_vertices": hull.n_vertices, "A": hull.A.tolist(),
            "B": hull.B.tolist()}


# ----------------------------------------------------------------------------- ampyc
def import_ampyc():
    """ampyc's classes (their import prints polytope's solver notice: kept quiet)."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        import ampyc
        from ampyc.controllers import NonlinearRMPC
        from ampyc.noise import StateDependentNoise
        from ampyc.params import NonlinearRMPCParams
        from ampyc.systems import NonlinearSystem
    return SimpleNamespace(version=getattr(ampyc, "__version__", None) or _dist_version(),
                           NonlinearRMPC=NonlinearRMPC, StateDependentNoise=StateDependentNoise,
                           NonlinearRMPCParams=NonlinearRMPCParams,
                           NonlinearSystem=NonlinearSystem)


def _dist_version(dist: str = "ampyc") -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def ampyc_controller(am, c: Case, hull: JacobianHull):
    """An ampyc ``NonlinearRMPC`` whose ``compute_tightening`` sees ``c`` and ``hull``.

    The system is posed as ampyc's params ask (``f``, ``h``, ``A_x``/``b_x``, ``A_u``/
    ``b_u``, the state-dependent noise ``G``, ``diff_A``/``diff_B`` by hand). The object is
    made without its constructor: that would also build the CasADi MPC problem.
    """
    if hull.n_vertices != 2 or not np.allclose(hull.B, hull.B[0]):
        raise ValueError(f"ampyc's NonlinearRMPC takes two A vertices and one B; the hull of "
                         f"{c.name} has {hull.n_vertices} vertices")
    Hx, _, Hu, _ = rooms(c)
    Xp, Up = as_polytope(c.X, "X", c.plant.nx), as_polytope(c.U, "U", c.plant.nu)
    if c.name == "segway":
        with contextlib.redirect_stdout(io.StringIO()):
            prm = am.NonlinearRMPCParams().sys
        f = prm.f                           # ampyc's own dynamics
    else:
        def f(x, u):
            return c.plant.f_nominal(x, u)
    sys_params = SimpleNamespace(
        n=c.plant.nx, m=c.plant.nu, f=f, h=lambda x, u: ca.vertcat(x),
        A_x=Hx, b_x=Xp.h.reshape(-1, 1), A_u=Hu, b_u=Up.h.reshape(-1, 1), A_w=None, b_w=None,
        noise_generator=am.StateDependentNoise(c.G),
        diff_A=[hull.A[0].copy(), hull.A[1].copy()], diff_B=[hull.B[0].copy()])
    with contextlib.redirect_stdout(io.StringIO()):
        system = am.NonlinearSystem(sys_params)
    ctrl = am.NonlinearRMPC.__new__(am.NonlinearRMPC)
    ctrl.sys = system
    return ctrl


def ampyc_solve(ctrl, rho: float):
    """ampyc's ``compute_tightening(rho)``, or None when it fails (infeasible rho)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            return ctrl.compute_tightening(rho)
    except Exception:                       # ampyc raises when the LMIs are infeasible
        return None


def ampyc_sweep(ctrl, grid=RHO_GRID):
    return [(rho, ampyc_solve(ctrl, rho)) for rho in grid]


def ampyc_records(c: Case, hull: JacobianHull, sweep) -> dict[str, Any]:
    """ampyc's tube at each rho of the sweep, in its own convention and with s_N."""
    grid = []
    for rho, sol in sweep:
        if sol is None:
            grid.append({"rho": rho, "feasible": False})
            continue
        cx, cu, P, K, delta, wbar = sol
        sN = float(wbar * (1 - rho ** N) / (1 - rho))
        own = tube_record(c, rho, wbar, float(delta),
                          cx, cu, "delta = wbar / (1 - rho) at every stage (RPI level set)")
        same = tube_record(c, rho, wbar, sN, cx, cu,
                           "s_N = wbar (1 - rho^N) / (1 - rho) (lbnmpc's convention)")
        # ampyc's returned coefficients against their definition from P (its gammas are
        # upper bounds, tight at the optimum)
        Hx, _, Hu, _ = rooms(c)
        Pi = np.linalg.inv(P)
        cx_p = np.sqrt(np.einsum("ji,ik,jk->j", Hx, Pi, Hx))
        cu_p = np.sqrt(np.einsum("ji,ik,jk->j", Hu, K @ Pi @ K.T, Hu))
        Wv = np.array(np.meshgrid(*[[lo, hi] for lo, hi in zip(c.W.lb, c.W.ub, strict=True)],
                                  indexing="ij")).reshape(c.plant.nx, -1).T
        wbar_p = float(np.sqrt(np.max(np.einsum("vi,ij,vj->v", Wv, P, Wv))))
        coef = np.concatenate([np.ravel(cx), np.ravel(cu)])
        coef_p = np.concatenate([cx_p, cu_p])
        # (not a criterion) ampyc's metric alone: w̄ exact from its P, lbnmpc's s_N
        exact = tube_record(c, rho, wbar_p, float(wbar_p * (1 - rho ** N) / (1 - rho)),
                            cx_p, cu_p, "s_N from wbar = max |w|_P over W's vertices "
                            "(exact, not ampyc's sqrt(gamma_w))")
        grid.append({"rho": rho, "feasible": True, "own": own, "s_N": same, "exact": exact,
                     "P": np.asarray(P).tolist(), "K": np.asarray(K).tolist(),
                     "wbar_from_P": wbar_p,
                     "coef_rel_gap": float(np.max(np.abs(coef - coef_p) / coef_p)),
                     "wbar_rel_gap": float(abs(wbar - wbar_p) / wbar_p),
                     # the weight of (nx + nu) gamma_w in ampyc's objective
                     "gamma_w_objective_fraction": float(
                         (c.plant.nx + c.plant.nu) * wbar ** 2
                         / (50 * np.sum(np.ravel(cx) ** 2) + np.sum(np.ravel(cu) ** 2)
                            + (c.plant.nx + c.plant.nu) * wbar ** 2))})
    ok = [g for g in grid if g["feasible"]]
    if not ok:
        raise RuntimeError(f"ampyc: no rho of {list(RHO_GRID)} feasible for {c.name}")
    best = min(ok, key=lambda g: g["own"]["share"])
    best_sN = min(ok, key=lambda g: g["s_N"]["share"])
    best_exact = min(ok, key=lambda g: g["exact"]["share"])
    return {"grid": grid, "best": best, "best_sN": best_sN, "best_exact": best_exact}


def soundness(c: Case, hull: JacobianHull, P, K, rho: float) -> dict[str, Any]:
    P = np.asarray(P, float)
    K = np.asarray(K, float)
    vr = vertex_rate(hull, P, K)
    ratio = sample_contraction(c.plant, SimpleNamespace(P=P, K=K, rho=rho), c.X, c.U,
                               n_samples=N_SAMPLES, seed=0)
    return {"claimed_rho": float(rho), "vertex_rate": float(vr),
            "vertex_rate_over_rho_minus_1": float(vr / rho - 1), "sampled_ratio": float(ratio),
            "holds": bool(vr <= rho * (1 + SOUND_RTOL) and ratio <= 1 + SOUND_RTOL)}


# ----------------------------------------------------------------------------- timing
def stats(ts: list[float]) -> dict[str, Any]:
    a = np.asarray(ts)
    return {"median_s": float(np.median(a)), "p95_s": float(np.percentile(a, 95)),
            "max_s": float(a.max()), "min_s": float(a.min()), "n": int(a.size),
            "all_s": [float(t) for t in a]}


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def cold_child(lib: str, plant: str, rho: float) -> None:
    """In a fresh process: the first design call after the imports (printed as JSON)."""
    t0 = time.perf_counter()
    c = case(plant)
    hull = jacobian_hull(c.plant, c.X, c.U)
    t_setup = time.perf_counter() - t0
    # cvxpy and Clarabel are imported before the clock for both (lbnmpc imports cvxpy
    # lazily, ampyc at its import); the first solve's own warm-up is in the cold time
    t1 = time.perf_counter()
    import clarabel  # noqa: F401
    import cvxpy  # noqa: F401

    am = import_ampyc() if lib == "ampyc" else None
    t_import = time.perf_counter() - t1
    if am is None:
        t = timed(lambda: lbnmpc_design(c))
    else:
        ctrl = ampyc_controller(am, c, hull)
        t = timed(lambda: ampyc_solve(ctrl, rho))
    print(json.dumps({"cold_s": t, "import_s": t_import, "setup_s": t_setup}))


def cold(lib: str, plant: str, rho: float) -> dict[str, Any]:
    out = subprocess.run([sys.executable, __file__, "--cold-child", lib, plant, repr(rho)],
                         capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- report
def git_info() -> dict[str, Any]:
    def run(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=ROOT,
                                  check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None
    import hashlib

    dirty = run("status", "--porcelain", "--", "lbnmpc")
    src = ROOT / "lbnmpc" / "tubes" / "contraction.py"
    return {"head": run("rev-parse", "HEAD"),
            # what was measured when lbnmpc/ had edits not yet committed
            "lbnmpc_uncommitted": dirty.splitlines() if dirty else [],
            "contraction_py_sha256": hashlib.sha256(src.read_bytes()).hexdigest()}


def machine(am) -> dict[str, Any]:
    import clarabel
    import cvxpy

    return {"date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "casadi": ca.__version__, "cvxpy": cvxpy.__version__,
            "clarabel": getattr(clarabel, "__version__", None) or _dist_version("clarabel"),
            "ampyc": am.version, "loadavg": list(os.getloadavg()), "git": git_info()}


def verdicts(res: dict[str, Any]) -> list[dict[str, Any]]:
    """The criteria's verdicts from the numbers of ``res["plants"]`` (the test re-derives
    them from the JSON with this function)."""
    out = []
    for name, r in res["plants"].items():
        lb, am, tm = r["lbnmpc"], r["ampyc"], r["timing"]
        pairs = [
            ("C1", lb["share"], am["best"]["own"]["share"], lb["share"] <=
             am["best"]["own"]["share"]),
            ("C2", lb["share"], am["best_sN"]["s_N"]["share"], lb["share"] <=
             am["best_sN"]["s_N"]["share"]),
            ("C3", tm["lbnmpc_hull_given"]["median_s"], tm["ampyc_sweep"]["median_s"],
             tm["lbnmpc_hull_given"]["median_s"] <= TIME_FACTOR
             * tm["ampyc_sweep"]["median_s"]),
            ("C4", tm["lbnmpc"]["median_s"], tm["ampyc_one_rho"]["median_s"],
             tm["lbnmpc"]["median_s"] <= TIME_FACTOR * tm["ampyc_one_rho"]["median_s"]),
            ("C5", lb["soundness"]["holds"], am["best"]["soundness"]["holds"],
             lb["soundness"]["holds"] and am["best"]["soundness"]["holds"]),
        ]
        for cid, a, b, holds in pairs:
            out.append({"id": cid, "plant": name, "text": CRITERIA[cid], "lbnmpc": a,
                        "ampyc": b, "holds": bool(holds)})
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def markdown(res: dict[str, Any]) -> str:
    m = res["machine"]
    lines = [f"# lbnmpc vs ampyc: contraction tube (N = {N})", "",
             f"Generated by `{res['command']}` on {m['date_utc'][:10]} ({m['cpus']} cores, "
             f"load {m['loadavg'][0]:.1f}; ampyc {m['ampyc']}, cvxpy {m['cvxpy']}, "
             f"Clarabel). Both see the same Jacobian-hull vertices (lbnmpc's certified "
             f"`jacobian_hull`), the same W and the same X, U; times over "
             f"{res['setup']['reps']} interleaved repetitions.", ""]
    git = m.get("git", {})
    if git.get("lbnmpc_uncommitted"):
        lines += [f"lbnmpc measured at {str(git.get('head'))[:10]} plus edits not yet "
                  f"committed in lbnmpc/ (lbnmpc/tubes/contraction.py sha256 "
                  f"{str(git.get('contraction_py_sha256'))[:12]}).", ""]
    for name, r in res["plants"].items():
        lb, am = r["lbnmpc"], r["ampyc"]["best"]
        own, sN = am["own"], r["ampyc"]["best_sN"]["s_N"]
        ex, dflt = r["ampyc"]["best_exact"]["exact"], r["ampyc"]["at_default_rho"]["own"]
        cols = (lb, own, sN, ex, dflt)
        lines += [f"## {name}", "", r["problem"]["note"] + ".", "",
                  "| | lbnmpc | ampyc (best rho) | ampyc metric, s_N radius (C2) | "
                  "ampyc metric, exact wbar, s_N (info) | ampyc at its default rho |",
                  "|---|---|---|---|---|---|",
                  "| rho | " + " | ".join(f"{x['rho']:.4g}" for x in cols) + " |",
                  "| wbar (own P metric) | " + " | ".join(f"{x['wbar']:.4g}" for x in cols)
                  + " |",
                  "| stage-N radius | " + " | ".join(
                      ("delta = " if "RPI" in x["radius_convention"] else "s_N = ")
                      + f"{x['radius_N']:.4g}" for x in cols) + " |"]
        for i, b in enumerate(lb["bounds"]):
            lines.append(f"| tightening of {b['bound']} | " + " | ".join(
                f"{x['bounds'][i]['tightening']:.4g} ({_pct(x['bounds'][i]['share'])})"
                for x in cols) + " |")
        lines.append("| binding bound | " + " | ".join(
            f"{x['binding']} ({_pct(x['share'])})" for x in cols) + " |")
        g = r["ampyc"]["best"]
        lines += ["", f"ampyc's returned wbar = sqrt(gamma_w) exceeds max |w|_P over W's "
                      f"vertices (its own P) by {_pct(g['wbar_rel_gap'])} at rho = "
                      f"{g['rho']:.4g}: (nx + nu) gamma_w is "
                      f"{g['gamma_w_objective_fraction']:.1e} of its objective, within the "
                      f"solver's tolerance, so it is not driven to its bound (conservative, "
                      f"not unsound)."]
        t = r["timing"]
        lines += ["", "| design time | median | p95 | max | cold (fresh process) |",
                  "|---|---|---|---|---|"]
        for key, label in (("lbnmpc", "lbnmpc contraction_tube (hull computed)"),
                           ("lbnmpc_hull_given", "lbnmpc, hull given"),
                           ("ampyc_one_rho", f"ampyc compute_tightening (rho = "
                                             f"{own['rho']:.4g})"),
                           ("ampyc_sweep", f"ampyc sweep ({len(RHO_GRID)} rho)")):
            s = t[key]
            c = t["cold"].get(key)
            cs = f"{1e3 * c['cold_s']:.0f} ms" if c else "—"
            lines.append(f"| {label} | {1e3 * s['median_s']:.1f} ms | "
                         f"{1e3 * s['p95_s']:.1f} ms | {1e3 * s['max_s']:.1f} ms | {cs} |")
        lines.append("")
    lines += ["## Criteria (fixed in the script's docstring before the run)", "",
              "| | plant | criterion | lbnmpc | ampyc | met |", "|---|---|---|---|---|---|"]
    for v in res["criteria"]:
        def fmt(x):
            return str(x) if isinstance(x, bool) else f"{x:.4g}"
        lines.append(f"| {v['id']} | {v['plant']} | {v['text']} | {fmt(v['lbnmpc'])} | "
                     f"{fmt(v['ampyc'])} | {'yes' if v['holds'] else '**no**'} |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=REPS, help="interleaved repetitions (>= 5)")
    ap.add_argument("--out-dir", default=str(ROOT / "docs" / "results"))
    ap.add_argument("--cold-child", nargs=3, metavar=("LIB", "PLANT", "RHO"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.cold_child:
        lib, plant, rho = args.cold_child
        cold_child(lib, plant, float(rho))
        return 0
    if args.reps < 5:
        ap.error("--reps must be at least 5")
    try:
        am = import_ampyc()
    except ImportError as e:
        print(f"{NAME}: skipped, ampyc is not installed ({e}); install the bench extra "
              f"(pip install -e '.[bench]') to run the peer comparison", file=sys.stderr)
        return 0
    t_start = time.perf_counter()
    load0 = list(os.getloadavg())
    res: dict[str, Any] = {
        "benchmark": NAME,
        "command": "python benchmarks/bench_contraction_peer.py"
                   + ("" if args.reps == REPS else f" --reps {args.reps}"),
        # Not in the README's speed table (examples/update_readme_results.py lists its
        # benchmarks); the rows are "criteria".
        "summary": [],
        "setup": {"N": N, "reps": args.reps, "rho_grid": list(RHO_GRID),
                  "time_factor": TIME_FACTOR, "sound_rtol": SOUND_RTOL,
                  "n_samples": N_SAMPLES, "load_at_start": load0},
        "plants": {},
    }
    cases, hulls, ctrls = {}, {}, {}
    for name in PLANTS:
        c = case(name)
        hull = jacobian_hull(c.plant, c.X, c.U)
        ctrl = ampyc_controller(am, c, hull)
        lb_tube = lbnmpc_design(c)
        lb = lbnmpc_record(c, lb_tube)
        lb["soundness"] = soundness(c, hull, lb_tube.P, lb_tube.K, lb_tube.rho)
        amr = ampyc_records(c, hull, ampyc_sweep(ctrl))
        # ampyc's own default rho (NonlinearRMPC(..., rho=0.6)), not on the grid
        amr["at_default_rho"] = ampyc_records(
            c, hull, [(AMPYC_DEFAULT_RHO, ampyc_solve(ctrl, AMPYC_DEFAULT_RHO))])["best"]
        for key in ("best", "best_sN", "best_exact"):
            g = amr[key]
            g["soundness"] = soundness(c, hull, g["P"], g["K"], g["rho"])
        problem = {"note": c.note, "X": [c.X.lb.tolist(), c.X.ub.tolist()],
                   "U": [c.U.lb.tolist(), c.U.ub.tolist()],
                   "W": [c.W.lb.tolist(), c.W.ub.tolist()], "G_ampyc": c.G.tolist(),
                   "x_e": c.plant.x_e.tolist(), "u_e": c.plant.u_e.tolist(),
                   "hull": hull_record(hull),
                   "ampyc_W_points": (c.G @ ctrl.sys.X.V.T).T.tolist()}
        if name == "segway":
            with contextlib.redirect_stdout(io.StringIO()):
                d = am.NonlinearRMPCParams().sys
            mine = {"dt": d.dt, "k": d.k, "g": d.g, "l": d.l, "c": d.c, "mu_bar": d.mu_bar,
                    "theta_max": float(d.b_x[0, 0]), "theta_dot_max": float(d.b_x[2, 0]),
                    "u_max": float(d.b_u[0, 0])}
            rng = np.random.default_rng(0)
            xs = rng.uniform(c.X.lb, c.X.ub, size=(200, 2))
            us = rng.uniform(c.U.lb, c.U.ub, size=(200, 1))
            gap = max(float(np.max(np.abs(np.asarray(d.f(x, u)).ravel()
                                          - np.asarray(c.plant.f_nominal(x, u)).ravel())))
                      for x, u in zip(xs, us, strict=True))
            problem["ampyc_defaults"] = mine
            problem["ampyc_defaults_match"] = all(abs(mine[k] - SEGWAY[k]) <= 1e-12
                                                  for k in SEGWAY)
            problem["dynamics_max_abs_gap"] = gap
            problem["ampyc_hand_vertices"] = [np.asarray(a).tolist() for a in d.diff_A]
            problem["hand_vs_certified_max_abs_gap"] = float(max(
                np.max(np.abs(np.asarray(d.diff_A[i]) - hull.A[j]))
                for i, j in ((0, int(np.argmax(hull.A[:, 1, 0]))),
                             (1, int(np.argmin(hull.A[:, 1, 0]))))))
        res["plants"][name] = {"problem": problem, "lbnmpc": lb, "ampyc": amr}
        cases[name], hulls[name], ctrls[name] = c, hull, ctrl
        print(f"{name}: lbnmpc rho {lb['rho']:.4f} share {_pct(lb['share'])} "
              f"({lb['binding']}); ampyc best rho {amr['best']['rho']} share "
              f"{_pct(amr['best']['own']['share'])} ({amr['best']['own']['binding']}); "
              f"ampyc with s_N {_pct(amr['best_sN']['s_N']['share'])} "
              f"(rho {amr['best_sN']['rho']})", flush=True)

    # timing: interleaved repetitions, all in this process
    keys = ("lbnmpc", "ampyc_one_rho", "lbnmpc_hull_given", "ampyc_sweep")
    times = {n: {k: [] for k in keys} for n in PLANTS}
    for _ in range(args.reps):
        for name in PLANTS:
            c, hull, ctrl = cases[name], hulls[name], ctrls[name]
            rho_a = res["plants"][name]["ampyc"]["best"]["rho"]
            times[name]["lbnmpc"].append(timed(lambda c=c: lbnmpc_design(c)))
            times[name]["ampyc_one_rho"].append(
                timed(lambda ctrl=ctrl, r=rho_a: ampyc_solve(ctrl, r)))
            times[name]["lbnmpc_hull_given"].append(
                timed(lambda c=c, h=hull: lbnmpc_design(c, h)))
            times[name]["ampyc_sweep"].append(timed(lambda ctrl=ctrl: ampyc_sweep(ctrl)))
    for name in PLANTS:
        rho_a = res["plants"][name]["ampyc"]["best"]["rho"]
        tm = {k: stats(v) for k, v in times[name].items()}
        tm["cold"] = {"lbnmpc": cold("lbnmpc", name, rho_a),
                      "ampyc_one_rho": cold("ampyc", name, rho_a)}
        tm["order"] = ("per repetition, per plant: " + ", ".join(keys))
        res["plants"][name]["timing"] = tm
    res["criteria"] = verdicts(res)
    res["machine"] = machine(am)
    res["setup"]["load_at_end"] = list(os.getloadavg())
    res["setup"]["wall_s"] = time.perf_counter() - t_start

    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from lbnmpc._json import to_jsonable

    (out / f"{NAME}.json").write_text(json.dumps(to_jsonable(res), indent=1) + "\n")
    md = markdown(res)
    (out / f"{NAME}.md").write_text(md)
    print(md)
    print(f"(written to {out / NAME}.json and .md; {res['setup']['wall_s']:.0f} s)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
