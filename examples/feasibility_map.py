"""Feasibility map: when is the hard terminal constraint feasible from the paper's x0?

Run: ``python examples/feasibility_map.py [--quick] [--spec examples/two_link.toml]
[--horizon 4.0] [--max-steps 2000] [--json docs/results/feasibility_map.json]
[--figure docs/figures/feasibility_map.png]``.

The paper's experiment (two-link manipulator, N = 7, our Ts = 0.01 s) starts at
``x0 = (0.5, 0.2, 0.05, 0.1)``, from where the nominal plan cannot reach the terminal set
Ω (around the reference, or around 0) within the 0.07 s horizon: the hard problem is
infeasible at the start. This script maps that over a grid of sampling periods Ts and
horizons N. For every cell it

1. builds the design from the spec with only ``plant.Ts`` and ``design.N`` changed
   (:func:`lbnmpc.spec.design_from_spec`); a design that raises (an empty tightened set
   ``X ⊖ T_k`` or a diverging remainder fixed point: the tube outgrows X) is recorded
   with its message and drawn as "design fails";
2. runs the LBNMPC closed loop with ``soft="terminal"`` (exact L1 penalty on the terminal
   constraint only; X and U stay hard) and the concurrent-learning estimator from the
   paper's x0 for a fixed simulated time (default 4 s, i.e. ``4 / Ts`` steps, at most
   ``--max-steps``), for two scenarios: *tracking* the paper's reference
   (:func:`lbnmpc.reference.paper_reference`) and *stabilization* to the origin;
3. records the first hard-feasible step (:meth:`SimulationResult.first_hard_feasible_step
   <lbnmpc.simulation.SimulationResult.first_hard_feasible_step>`: from there on no step
   needed terminal slack and no step fell back) and its time ``k·Ts`` in seconds, whether
   the true state left X or the input left U, and the design's α;
4. evaluates a necessary condition for the hard problem at x0 (:func:`start_reach_bound`:
   with the tightened velocity bounds the plan's positions cannot reach Ω in fewer than
   ``necessary_N`` steps), which explains the map without a solver.

The "sqp" solver is used; a run in which some step's solve failed (a fallback step,
which would count as not hard-feasible) is repeated with "ipopt" and the IPOPT run is
kept. Criteria: a cell is *hard-feasible from the start* when its first hard-feasible
step is 0; *never* when the slack is still needed at the last simulated step; *violated*
when any true state or input is outside X or U by more than 1e-9.

Measured on this 2-core machine: a design takes 0.3–1.7 s, a closed loop 1–10 ms per step
(N = 30 at Ts = 0.002 s is the slowest cell, about 40 s for both scenarios); the default
5 × 7 grid runs in about 3 minutes, ``--quick`` (2 × 2 cells) in about 10 s. Writes the
JSON (every cell, the settings, the criteria; atomically) and the figure: one heat map
per scenario, x = N, y = Ts, colour = time to the first hard-feasible step.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import lbnmpc
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC, GuaranteeLostWarning
from lbnmpc.reference import Reference, paper_reference
from lbnmpc.simulation import simulate
from lbnmpc.spec import design_from_spec, load_spec

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SPEC = ROOT / "examples" / "two_link.toml"
DEFAULT_JSON = ROOT / "docs" / "results" / "feasibility_map.json"
DEFAULT_FIGURE = ROOT / "docs" / "figures" / "feasibility_map.png"

#: The default grid (about 1–2 min); the paper's cell is Ts = 0.01 s, N = 7.
TS_GRID = (0.002, 0.005, 0.01, 0.02, 0.05)
N_GRID = (3, 5, 7, 10, 15, 20, 30)
#: ``--quick``: two Ts × two N, one feasible design, one failing (for the test).
QUICK_TS = (0.01, 0.02)
QUICK_N = (5, 7)
SCENARIOS = ("tracking", "stabilization")
PAPER_X0 = (0.5, 0.2, 0.05, 0.1)
PAPER_CELL = (0.01, 7)
HORIZON_S = 4.0
MAX_STEPS = 2000
SLACK_TOL = 1e-6
VIOLATION_TOL = 1e-9
SOLVER = "sqp"
FALLBACK_SOLVER = "ipopt"

CRITERIA = {
    "slack": ("the terminal slack of a step, s >= (x̄_N − x_r)ᵀ (P/α) (x̄_N − x_r) − 1 "
              "(dimensionless; 0: the nominal plan ends in Ω)"),
    "first_hard_feasible_step": (
        "SimulationResult.first_hard_feasible_step(tol=1e-6): the first step k from which "
        "every later step of the run had terminal slack <= 1e-6 and no solver fallback; "
        "0 = the hard problem is feasible from the first step"),
    "first_hard_feasible_time_s": "first_hard_feasible_step * Ts (seconds)",
    "hard_feasible_from_start": "first_hard_feasible_step == 0",
    "never": ("first_hard_feasible_step is None: the last simulated step still needed "
              "terminal slack (or fell back)"),
    "violated": "some true state outside X or some input outside U by more than 1e-9",
    "design_fails": ("design_from_spec raised (e.g. an empty tightened set X ⊖ T_k, or no "
                     "fixed point of the linearization remainder); no closed loop is run"),
    "solver": (f"'{SOLVER}'; a run with a failed solve (fallback step) is repeated with "
               f"'{FALLBACK_SOLVER}' and that run is kept"),
}


# ----------------------------------------------------------------------------- cells
def _failure_kind(exc: BaseException) -> str:
    """A short name of why a design failed, from the exception chain."""
    names = {type(e).__name__ for e in (exc, exc.__cause__) if e is not None}
    if "EmptyTighteningError" in names:
        return "empty tightened set"
    if "RemainderDivergenceError" in names:
        return "remainder diverges"
    return "error"


def _closed_loop(d: Any, scenario: str, x0: np.ndarray, steps: int, solver: str,
                 sim: dict[str, Any]):
    """One soft-terminal LBNMPC closed loop with learning; returns the SimulationResult."""
    plant = d.plant
    if scenario == "tracking":
        ref = paper_reference(plant, steps, d.N)
    else:
        ref = Reference.constant(plant.x_e, plant.u_e)
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(plant), solver=solver,
               reference=ref, soft="terminal", penalty=float(sim.get("penalty", 1e3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuaranteeLostWarning)
        return simulate(c, x0, steps, integrator=sim.get("integrator", "model"),
                        seed=int(sim.get("seed", 0)), label=scenario)


def start_reach_bound(d: Any, scenario: str, x0, *, max_s: float = 10.0) -> dict[str, Any]:
    """A necessary condition for the hard problem at ``x0``: can the positions reach Ω?

    The Euler model moves a position by ``Ts·q̇`` per step, and the nominal plan's
    velocities at stages ``k >= 1`` are bounded by the tightened sets ``X ⊖ T_k``. So the
    plan's ``q_i(N)`` lies within ``Ts (|q̇_i(0)| + (N − 1) v_i)`` of ``x0``, ``v_i`` the
    largest velocity bound over the stages, while the terminal ellipsoid
    ``(x − x_r)ᵀ P (x − x_r) <= α`` confines ``q_i`` to ``x_r,i ± sqrt(α (P⁻¹)_ii)``.
    With ``n`` steps it is necessary that, for both positions,
    ``|x0_i − x_r,i(n)| − sqrt(α (P⁻¹)_ii) <= Ts (|q̇_i(0)| + (n − 1) v_i)``.

    Parameters
    ----------
    d : Design
    scenario : {"tracking", "stabilization"}
        The terminal set is around ``x_r(n)`` of the paper's reference, or around 0.
    x0 : array_like
        Start state.
    max_s : float
        Longest horizon (s) searched.

    Returns
    -------
    dict
        ``omega_position_halfwidth`` (rad), ``velocity_bound`` (rad/s),
        ``necessary_N`` and ``necessary_horizon_s`` (the smallest horizon meeting the
        condition at this Ts and these bounds; None beyond ``max_s``) and
        ``reach_allows_start`` (the condition holds at the design's N).
    """
    plant, Ts = d.plant, float(d.plant.Ts)
    x0 = np.asarray(x0, float)
    w = np.sqrt(float(d.alpha) * np.diag(np.linalg.inv(np.asarray(d.P, float))))[:2]
    eye = np.eye(plant.nx)
    v = np.array([max(float(max(S.support(eye[i]), S.support(-eye[i])))
                      for S in d.X_tight[1:]) for i in (2, 3)])
    n_max = int(np.ceil(max_s / Ts))
    if scenario == "tracking":
        xr = paper_reference(plant, n_max).x[:, :2]
    else:
        xr = np.zeros((n_max + 1, 2))
    n = np.arange(1, n_max + 1)
    gap = np.abs(x0[:2] - xr[1:]) - w
    reach = Ts * (np.abs(x0[2:4]) + (n[:, None] - 1) * v)
    ok = np.all(gap <= reach, axis=1)
    first = int(n[np.argmax(ok)]) if ok.any() else None
    return {"omega_position_halfwidth": w.tolist(), "velocity_bound": v.tolist(),
            "necessary_N": first,
            "necessary_horizon_s": None if first is None else round(first * Ts, 10),
            "reach_allows_start": bool(ok[d.N - 1]) if d.N <= n_max else None}


def _run_record(r, Ts: float) -> dict[str, Any]:
    """The numbers of one closed loop the map needs."""
    m = r.metrics()
    k = r.first_hard_feasible_step(tol=SLACK_TOL)
    sv = int(np.sum(r.state_margin < -VIOLATION_TOL))
    iv = int(np.sum(r.input_margin < -VIOLATION_TOL))
    slack = np.asarray(r.slack, float)
    used = np.flatnonzero(slack > SLACK_TOL)
    zero = np.flatnonzero(slack <= SLACK_TOL)
    return {
        "first_hard_feasible_step": k,
        "first_hard_feasible_time_s": None if k is None else round(k * Ts, 10),
        "hard_feasible_from_start": k == 0,
        "never": k is None,
        "slack_at_start": float(slack[0]),
        "slack_at_end": float(slack[-1]),
        "first_zero_slack_step": int(zero[0]) if zero.size else None,
        "first_zero_slack_time_s": round(int(zero[0]) * Ts, 10) if zero.size else None,
        "last_step_with_slack": int(used[-1]) if used.size else None,
        "max_slack": float(np.max(slack, initial=0.0)),
        "steps_with_slack": int(np.sum(slack > SLACK_TOL)),
        "state_violations": sv,
        "input_violations": iv,
        "violated": bool(sv or iv),
        "min_state_margin": float(np.min(r.state_margin)),
        "min_input_margin": float(np.min(r.input_margin)),
        "fallbacks": int(np.sum(r.fallback)),
        "recovery_steps": int(np.sum(r.recovery)),
        "steps_without_guarantee": int(r.steps_without_guarantee),
        "model_error_outside_W": m.get("model_error_outside_W"),
        "steps_outside_W_region": m.get("steps_outside_W_region"),
        "solve_time_median_ms": m["solve_time_median_ms"],
    }


def run_cell(spec: dict[str, Any], Ts: float, N: int, *, horizon: float = HORIZON_S,
             max_steps: int = MAX_STEPS, x0=PAPER_X0,
             scenarios: tuple[str, ...] = SCENARIOS) -> list[dict[str, Any]]:
    """Design at ``(Ts, N)`` and run every scenario; one record per scenario.

    Parameters
    ----------
    spec : dict
        The parsed base spec (:func:`lbnmpc.spec.load_spec`); only ``plant.Ts`` and
        ``design.N`` are changed, on a copy.
    Ts : float
        Sampling period (s).
    N : int
        Prediction horizon (steps).
    horizon : float
        Simulated time (s); the run has ``round(horizon / Ts)`` steps, at most
        ``max_steps``.
    max_steps : int
        Cap on the number of closed-loop steps.
    x0 : array_like
        Initial true state of both scenarios.
    scenarios : tuple of {"tracking", "stabilization"}

    Returns
    -------
    list of dict
        Per scenario: the grid point, ``status`` ("ok" or "design fails", then ``error``
        and ``failure`` hold the message and its kind), the design's ``alpha`` and the
        fields of the closed loop (see ``CRITERIA``).
    """
    s = copy.deepcopy(spec)
    s["plant"]["Ts"] = float(Ts)
    s["design"]["N"] = int(N)
    steps = int(min(max(round(horizon / Ts), 1), max_steps))
    base = {"Ts": float(Ts), "N": int(N), "horizon_length_s": round(N * Ts, 10),
            "steps": steps, "simulated_s": round(steps * Ts, 10)}
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d = design_from_spec(s)
    except Exception as exc:  # noqa: BLE001 - every failure is a result of the map
        msg = str(exc)
        rec = {**base, "status": "design fails", "failure": _failure_kind(exc),
               "error": msg, "alpha": None, "design_s": time.perf_counter() - t0}
        return [{**rec, "scenario": sc} for sc in scenarios]
    design_s = time.perf_counter() - t0
    checks = d.diagnostics.get("checks", {})
    failed = sorted(k for k, v in checks.items() if isinstance(v, dict) and not v.get("holds"))
    out = []
    x0 = np.asarray(x0, float)
    for sc in scenarios:
        t1 = time.perf_counter()
        r = _closed_loop(d, sc, x0, steps, SOLVER, s.get("simulation", {}))
        solver, sqp_fallbacks = SOLVER, int(np.sum(r.fallback))
        if sqp_fallbacks:
            r = _closed_loop(d, sc, x0, steps, FALLBACK_SOLVER, s.get("simulation", {}))
            solver = FALLBACK_SOLVER
        out.append({**base, "scenario": sc, "status": "ok", "failure": None, "error": None,
                    "alpha": float(d.alpha), "design_checks_failed": failed,
                    "design_s": design_s, "solver": solver,
                    "sqp_fallback_steps": sqp_fallbacks, **_run_record(r, Ts),
                    "start_reach": start_reach_bound(d, sc, x0),
                    "run_s": time.perf_counter() - t1})
    return out


# ----------------------------------------------------------------------------- figure
def _cell_text(c: dict[str, Any]) -> str:
    horizon = f"\nN·Ts = {c['horizon_length_s']:g} s"
    if c["status"] != "ok":
        return "design fails\n(" + c["failure"].replace(" ", "\n", 1) + ")" + horizon
    if c["never"]:
        txt = f"never\nend slack {c['slack_at_end']:.2g}"
    else:
        txt = f"{c['first_hard_feasible_time_s']:.2f} s\nk = {c['first_hard_feasible_step']}"
    txt += f"\nα = {c['alpha']:.3g}" + horizon
    if c["violated"]:
        txt += "\nX/U VIOLATED"
    return txt


def _headline(cells: list[dict[str, Any]], sc: str) -> tuple[str, str]:
    """(cells hard-feasible from k = 0, what reaching Ω needs) of one scenario, in words."""
    ok = [c for c in cells if c["scenario"] == sc and c["status"] == "ok"]
    start = [c for c in ok if c["hard_feasible_from_start"]]
    first = ("none" if not start else
             ", ".join(f"N = {c['N']}, Ts = {c['Ts']:g} s" for c in start))
    need = [c["start_reach"]["necessary_horizon_s"] for c in ok
            if c["start_reach"]["necessary_horizon_s"] is not None]
    return first, (f"N·Ts ≥ {min(need):.2f} s" if need else "—")


def plot_map(cells: list[dict[str, Any]], path: str | Path, *, horizon: float) -> Path:
    """Two heat maps (tracking, stabilization) of the time to the first hard-feasible step.

    Parameters
    ----------
    cells : list of dict
        Records of :func:`run_cell`.
    path : str or Path
        Where the PNG goes (written via a temporary file, then renamed).
    horizon : float
        Simulated time (s): the upper end of the colour scale.

    Returns
    -------
    Path
    """
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Rectangle

    Ts_vals = sorted({c["Ts"] for c in cells})
    N_vals = sorted({c["N"] for c in cells})
    norm = Normalize(0.0, horizon)
    cmap = __import__("matplotlib").colormaps["viridis"]
    fig = Figure(figsize=(max(2.5 + 2.0 * len(N_vals), 12.0), 2.6 + 0.85 * len(Ts_vals)),
                 layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    titles = {"tracking": "tracking the paper's reference",
              "stabilization": "stabilization to the origin"}
    for ax, sc in zip(axes, SCENARIOS, strict=True):
        grid = np.full((len(Ts_vals), len(N_vals)), np.nan)
        for c in cells:
            if c["scenario"] != sc:
                continue
            i, j = Ts_vals.index(c["Ts"]), N_vals.index(c["N"])
            if c["status"] == "ok" and not c["never"]:
                grid[i, j] = c["first_hard_feasible_time_s"]
            if c["status"] != "ok":
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, facecolor="white",
                                       edgecolor="0.6", hatch="///", lw=0))
            elif c["never"]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, facecolor="0.55",
                                       edgecolor="0.3", hatch="xx", lw=0))
            val = grid[i, j]
            dark = c["status"] == "ok" and (c["never"] or norm(val) < 0.6)
            box = None
            if c["status"] != "ok":
                box = {"facecolor": "white", "edgecolor": "none", "pad": 1}
            elif c["never"]:
                box = {"facecolor": "0.45", "edgecolor": "none", "pad": 1}
            ax.text(j, i, _cell_text(c), ha="center", va="center", fontsize=7.5,
                    color="white" if dark else "black", bbox=box,
                    fontweight="bold" if c["status"] == "ok" and
                    c.get("first_hard_feasible_step") == 0 else "normal")
            if c["status"] == "ok" and c["violated"]:
                ax.add_patch(Rectangle((j - 0.42, i - 0.42), 0.84, 0.84, fill=False,
                                       edgecolor="orange", lw=2.5, ls="--", zorder=4))
        im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, norm=norm, origin="lower",
                       aspect="auto", zorder=0)
        if PAPER_CELL[0] in Ts_vals and PAPER_CELL[1] in N_vals:
            i, j = Ts_vals.index(PAPER_CELL[0]), N_vals.index(PAPER_CELL[1])
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="red",
                                   lw=3, zorder=5))
        ax.set_xticks(range(len(N_vals)), [str(n) for n in N_vals])
        ax.set_yticks(range(len(Ts_vals)), [f"{t:g}" for t in Ts_vals])
        ax.set_xlim(-0.5, len(N_vals) - 0.5)
        ax.set_ylim(-0.5, len(Ts_vals) - 0.5)
        ax.set_xlabel("prediction horizon N (steps)")
        first, _ = _headline(cells, sc)
        ax.set_title(f"{titles[sc]}\nhard-feasible from the first step: {first}",
                     fontsize=10.5)
        ax.tick_params(length=0)
    axes[0].set_ylabel("sampling period Ts (s)")
    cb = fig.colorbar(im, ax=list(axes), shrink=0.9, pad=0.01)
    cb.set_label("time to the first hard-feasible step, k·Ts (s)")
    legend = [
        Patch(facecolor="none", edgecolor="red", lw=3,
              label=f"paper's setup (N = {PAPER_CELL[1]}, Ts = {PAPER_CELL[0]:g} s)"),
        Patch(facecolor="0.55", edgecolor="0.3", hatch="xx",
              label=f"never: terminal slack still > 0 at the end ({horizon:g} s)"),
        Patch(facecolor="white", edgecolor="0.6", hatch="///",
              label="design fails: the tube outgrows X ∩ W region (no closed loop)"),
        Patch(facecolor=cmap(0.0), edgecolor="none",
              label="0.00 s (bold): hard-feasible from the first step (Ω reached at k = 0)"),
        Patch(facecolor="none", edgecolor="orange", ls="--", lw=2.5,
              label="true state left X or input left U"
              + ("" if any(c.get("violated") for c in cells) else " (no cell)")),
    ]
    fig.legend(handles=legend, loc="outside lower center", ncol=2, fontsize=8.5,
               frameon=False)
    x0 = ", ".join(f"{v:g}" for v in PAPER_X0)
    needs = "; ".join(f"{sc} {_headline(cells, sc)[1]}" for sc in SCENARIOS)
    designed = [c["horizon_length_s"] for c in cells if c["status"] == "ok"]
    longest = f"{max(designed):g} s" if designed else "—"
    fig.suptitle("Soft-terminal LBNMPC on the two-link manipulator from the paper's "
                 f"x0 = ({x0}): time until the terminal constraint holds without slack for "
                 f"the rest of the {horizon:g} s run\n"
                 f"Reaching Ω from x0 needs (velocity bound, every designed cell): {needs}; "
                 f"the longest horizon with a design is N·Ts = {longest}.  "
                 "α: the design's terminal level", fontsize=10.5)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=130)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


# ----------------------------------------------------------------------------- main
def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True,
                             text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.rstrip("\n")


def _provenance() -> dict[str, Any]:
    """The commit the run used and the tracked files that differed from it."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": (_git("rev-parse", "HEAD") or "").strip() or None,
            "modified_tracked_files": None if status is None else
            [line[3:] for line in status.splitlines()]}


def _write_json(obj: dict[str, Any], path: Path) -> Path:
    """Write ``obj`` to ``path`` atomically (temporary file in the same folder, rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".json", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(obj, fh, indent=1, ensure_ascii=False)
            fh.write("\n")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _summary(cells: list[dict[str, Any]]) -> dict[str, Any]:
    """Per scenario: which (Ts, N) are hard-feasible from the start, never, failing."""
    out: dict[str, Any] = {}
    for sc in SCENARIOS:
        cs = [c for c in cells if c["scenario"] == sc]
        if not cs:
            continue
        ok = [c for c in cs if c["status"] == "ok"]
        out[sc] = {
            "hard_feasible_from_start": [[c["Ts"], c["N"]] for c in ok
                                         if c["hard_feasible_from_start"]],
            "never": [[c["Ts"], c["N"]] for c in ok if c["never"]],
            "design_fails": [[c["Ts"], c["N"]] for c in cs if c["status"] != "ok"],
            "violated": [[c["Ts"], c["N"]] for c in ok if c["violated"]],
            "earliest_hard_feasible_s": min((c["first_hard_feasible_time_s"] for c in ok
                                             if not c["never"]), default=None),
            "paper_cell_first_hard_feasible_s": next(
                (c["first_hard_feasible_time_s"] for c in ok
                 if (c["Ts"], c["N"]) == PAPER_CELL), None),
            "necessary_horizon_s_range": [
                min((c["start_reach"]["necessary_horizon_s"] or np.inf) for c in ok),
                max((c["start_reach"]["necessary_horizon_s"] or np.inf) for c in ok)]
            if ok else None,
            "longest_designed_horizon_s": max((c["horizon_length_s"] for c in ok),
                                              default=None),
            "runs_with_ipopt": sum(c["solver"] == FALLBACK_SOLVER for c in ok),
        }
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the map, write the JSON and the figure; returns the JSON document.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``); see ``--help``.

    Returns
    -------
    dict
        ``settings``, ``criteria``, ``cells`` (one per Ts × N × scenario), ``summary``
        and ``seconds``.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"a 2 x 2 grid (Ts {QUICK_TS}, N {QUICK_N}) for tests")
    ap.add_argument("--spec", default=str(DEFAULT_SPEC), help="base TOML spec")
    ap.add_argument("--horizon", type=float, default=HORIZON_S,
                    help="simulated time per run (s)")
    ap.add_argument("--max-steps", type=int, default=MAX_STEPS,
                    help="cap on the closed-loop steps per run")
    ap.add_argument("--json", default=str(DEFAULT_JSON), help="results file")
    ap.add_argument("--figure", default=str(DEFAULT_FIGURE), help="heat-map PNG")
    args = ap.parse_args(argv)
    if not args.horizon > 0 or args.max_steps < 1:
        ap.error("--horizon must be > 0 and --max-steps >= 1")
    Ts_grid, N_grid = (QUICK_TS, QUICK_N) if args.quick else (TS_GRID, N_GRID)
    spec = load_spec(args.spec)
    t0 = time.perf_counter()
    cells: list[dict[str, Any]] = []
    for Ts in Ts_grid:
        for N in N_grid:
            tc = time.perf_counter()
            recs = run_cell(spec, Ts, N, horizon=args.horizon, max_steps=args.max_steps)
            cells += recs
            what = "; ".join(
                f"{r['scenario']}: design fails ({r['failure']})" if r["status"] != "ok"
                else f"{r['scenario']}: "
                + ("never" if r["never"] else f"k = {r['first_hard_feasible_step']}")
                + (" VIOLATED" if r["violated"] else "") for r in recs)
            print(f"[feasibility_map] Ts = {Ts:g} s, N = {N:2d}: {what} "
                  f"({time.perf_counter() - tc:.1f} s)", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    sim = spec.get("simulation", {})
    doc = {
        "description": ("First hard-feasible step of the soft-terminal LBNMPC from the "
                        "paper's x0, over sampling period Ts x horizon N, for tracking and "
                        "stabilization (examples/feasibility_map.py)"),
        "settings": {
            "spec": str(Path(args.spec).resolve().relative_to(ROOT)
                        if Path(args.spec).resolve().is_relative_to(ROOT) else args.spec),
            "changed_keys": ["plant.Ts", "design.N"],
            "Ts_grid": list(Ts_grid), "N_grid": list(N_grid),
            "scenarios": list(SCENARIOS), "x0": list(PAPER_X0),
            "simulated_time_s": args.horizon, "max_steps": args.max_steps,
            "soft": "terminal", "penalty": float(sim.get("penalty", 1e3)),
            "estimator": "ConcurrentLearningEstimator (learning on)",
            "integrator": sim.get("integrator", "model"), "seed": int(sim.get("seed", 0)),
            "solver": SOLVER, "fallback_solver": FALLBACK_SOLVER,
            "slack_tol": SLACK_TOL, "violation_tol": VIOLATION_TOL, "quick": args.quick,
            "package_version": lbnmpc.__version__, **_provenance(),
        },
        "criteria": CRITERIA,
        "cells": cells,
        "summary": _summary(cells),
        "seconds": seconds,
    }
    _write_json(doc, Path(args.json))
    plot_map(cells, args.figure, horizon=args.horizon)
    print(f"[feasibility_map] {len(cells)} cells in {seconds:.0f} s; wrote {args.json} and "
          f"{args.figure}", file=sys.stderr)
    return doc


if __name__ == "__main__":
    main()
