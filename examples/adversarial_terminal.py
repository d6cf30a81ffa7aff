"""Adversarial closed loops on the designs whose Lemma 1 terminal step holds.

Criteria, fixed before the run (issue 23): from feasible starts, with the model error
chosen each step to push the state toward its nearest bound, **0 state or input
violations and 0 steps without the guarantee**, over at least 1000 runs; and the
constraints must bind (some step within 1 % of a tightened bound), else the run proves
nothing.

Two adversaries, each applied to every design:

* ``theta``: the true plant ``f0 + z θ_k`` with θ_k the vertex of the plant's Θ whose
  successor state is closest to leaving X — drawn from Θ, independently of the design's W
  (every realized model error is checked against W: a W computed too small is counted);
* ``W-vertex``: the nominal model plus the vertex of the design's W that does the same
  (the premise's worst case).

Designs: the README's pendulum with the remainder tube (it takes the certified robust
terminal polytope), the README's pendulum with the defaults (the contraction tube and its
own terminal set, certified by the Jacobian hull; issue 24) and ``examples/cstr.toml``
(the terminal polytope); and the same two with ``tube="rpi"`` (the tube-MPC initial
constraint: E robust invariant, the terminal step from Ω's nominal invariance; the
controller may start the nominal plan at the previous plan's x̄*(1)). ``--designs``
picks designs by a word of their names. Starts: uniform in X ∩ W's region, kept
when the first step solves with the guarantee. The controller is the hard-constrained
LBNMPC (``soft=False``), IPOPT, learning off (the estimator does not enter the
guarantee). Writes ``docs/results/adversarial_terminal.json``.

Run: ``python examples/adversarial_terminal.py [--runs 250] [--steps 30]`` (runs per
design and adversary; about 5 minutes on 2 cores with the defaults).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "adversarial_terminal.json"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from guarantee_table import readme_pendulum  # noqa: E402 - the README's design, one copy


def _closest_to_leaving(X, candidates: np.ndarray) -> int:
    """Index of the candidate successor with the least normalized room in X."""
    H, h = X.H, X.h
    room = (h[None, :] - candidates @ H.T) / np.linalg.norm(H, axis=1)[None, :]
    return int(np.argmin(room.min(axis=1)))


def campaign(d, adversary: str, runs: int, steps: int, seed: int) -> dict:
    from lbnmpc.mpc import LBNMPC
    from lbnmpc.sets import as_polytope

    plant = d.plant
    X = as_polytope(plant.X, "X", plant.nx)
    U = as_polytope(plant.U, "U", plant.nu)
    region = d.W_region
    lo, hi = plant.X.interval_hull().lb, plant.X.interval_hull().ub
    if region is not None:
        lo, hi = np.maximum(lo, region[0].lb), np.minimum(hi, region[0].ub)
    tb = plant.theta_box
    thetas = np.array(list(itertools.product(*zip(tb.lb, tb.ub, strict=True))))
    Wv = np.array(list(itertools.product(*zip(d.W.lb, d.W.ub, strict=True))))
    rng = np.random.default_rng(seed)
    ctrl = LBNMPC(d, solver="ipopt", learning=False)
    # Each row's room relative to the set's width across it (h_i + h_S(-H_i)).
    wx = [S.h + S.support(-S.H) for S in d.X_tight]
    wu = [S.h + S.support(-S.H) for S in d.U_tight]
    res = {"runs": 0, "starts_tried": 0, "steps": 0, "state_violations": 0,
           "input_violations": 0, "steps_without_guarantee": 0, "failed_solves": 0,
           "min_state_room": np.inf, "min_input_room": np.inf, "binding_steps": 0,
           "model_error_outside_W": 0}
    while res["runs"] < runs:
        res["starts_tried"] += 1
        if res["starts_tried"] > 50 * runs:
            break
        x = rng.uniform(lo, hi)
        ctrl.reset()
        with warnings.catch_warnings():  # an infeasible start is only not kept
            warnings.simplefilter("ignore")
            ctrl.step(x, 0)
        if not (ctrl.last.success and ctrl.last.guaranteed):
            continue
        res["runs"] += 1
        ctrl.reset()
        for k in range(steps):
            u = ctrl.step(x, k)
            res["steps"] += 1
            res["failed_solves"] += int(not ctrl.last.success)
            res["steps_without_guarantee"] += int(not ctrl.last.guaranteed)
            u_room = float(np.min(U.h - U.H @ u))
            res["input_violations"] += int(u_room < -1e-9)
            res["min_input_room"] = min(res["min_input_room"], u_room)
            if adversary == "theta":
                cand = np.array([np.asarray(plant.f_learned(x, u, th)).ravel()
                                 for th in thetas])
            else:
                cand = np.asarray(plant.f_nominal(x, u)).ravel()[None, :] + Wv
            x_nom = np.asarray(plant.f_nominal(x, u)).ravel()
            x = cand[_closest_to_leaving(X, cand)]
            # The premise along the trajectory: the realized model error inside the
            # design's W (a W computed too small is caught here, not by the state).
            w = x - x_nom
            res["model_error_outside_W"] += int(np.any(w < d.W.lb - 1e-12)
                                                or np.any(w > d.W.ub + 1e-12))
            room = (X.h - X.H @ x) / np.linalg.norm(X.H, axis=1)
            res["state_violations"] += int(room.min() < -1e-9)
            res["min_state_room"] = min(res["min_state_room"], float(room.min()))
            # Binding: a planned nominal state or input within 1 % of the tightened set's
            # width from one of its bounds.
            xs, us = ctrl.last.x_nominal, ctrl.last.u_plan
            near = any(np.min((d.X_tight[j].h - d.X_tight[j].H @ xs[j]) / wx[j]) <= 0.01
                       for j in range(1, d.N))
            near = near or any(np.min((d.U_tight[j].h - d.U_tight[j].H @ us[j]) / wu[j])
                               <= 0.01 for j in range(d.N))
            res["binding_steps"] += int(near)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=250, help="runs per design and adversary")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--designs", default="", help="only designs whose name contains this")
    args = ap.parse_args()
    from lbnmpc.spec import design_from_spec, load_spec

    t0 = time.perf_counter()
    from lbnmpc.design_options import TubeOptions

    def cstr(**design):
        spec = load_spec(ROOT / "examples" / "cstr.toml")
        spec["design"].update(design)
        for key in ("Q_tube", "R_tube", "tube_gain") if design else ():
            spec["design"].pop(key, None)  # the remainder tube's weights
        return design_from_spec(spec)

    makers = {"README pendulum (remainder tube, terminal polytope)":
              lambda: readme_pendulum(tube="remainder"),
              "README pendulum (default: contraction tube, its terminal set)":
              readme_pendulum,
              "examples/cstr.toml": cstr,
              "README pendulum (tube='rpi': the tube-MPC initial constraint)":
              lambda: readme_pendulum(tube=TubeOptions(kind="rpi")),
              "examples/cstr.toml with tube='rpi'": lambda: cstr(tube="rpi")}
    designs = {n: f() for n, f in makers.items() if args.designs in n}
    rows = []
    for name, d in designs.items():
        rob = d.diagnostics["checks"]["robust_terminal"]
        for adv in ("theta", "W-vertex"):
            r = campaign(d, adv, args.runs, args.steps, args.seed)
            r.update(design=name, adversary=adv, terminal_set=rob.get("terminal_set"),
                     robust_terminal=bool(rob["holds"]))
            rows.append(r)
            print(f"{name} / {adv}: {r['runs']} runs, {r['steps']} steps, violations "
                  f"{r['state_violations']}/{r['input_violations']}, without guarantee "
                  f"{r['steps_without_guarantee']}, binding steps {r['binding_steps']}, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    total = sum(r["runs"] for r in rows)
    holds = (total >= 1000 and all(r["state_violations"] == r["input_violations"] ==
                                   r["steps_without_guarantee"] == r["failed_solves"] ==
                                   r["model_error_outside_W"] == 0 for r in rows)
             and all(r["binding_steps"] > 0 for r in rows))
    doc = {"command": "python examples/adversarial_terminal.py "
                      f"--runs {args.runs} --steps {args.steps} --seed {args.seed}"
                      + (f" --designs {args.designs}" if args.designs else ""),
           "criteria": "≥ 1000 runs from feasible starts; 0 state or input violations, "
                       "0 steps without the guarantee, 0 failed solves, 0 realized model "
                       "errors outside the design's W; every campaign "
                       "has steps whose plan comes within 1 % of a tightened set's width "
                       "of one of its bounds",
           "holds": bool(holds), "total_runs": total, "rows": rows,
           "seconds": time.perf_counter() - t0}
    Path(args.out).write_text(json.dumps(doc, indent=2, default=float) + "\n")
    print(json.dumps({k: v for k, v in doc.items() if k != "rows"}, indent=1))


if __name__ == "__main__":
    main()
