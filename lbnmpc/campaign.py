"""Robustness campaigns: many closed loops over random draws, in parallel, resumable.

:func:`campaign` runs ``n_runs`` closed loops of one controller variant on one
:class:`~lbnmpc.design.Design`. Run ``i`` draws *all* its randomness — the true θ, the
initial state, the additive disturbance sequence and the measurement-noise seed, in that
order — from ``np.random.SeedSequence(seed).spawn(n_runs)[i]``, and every worker rebuilds
the design from its serialized form, so a run's outcome depends only on ``(design,
settings, seed, i)``: identical whatever the backend (sequential, joblib/loky, Dask) and
the number of workers. Child ``i`` of a SeedSequence does not depend on how many children
are spawned, so a campaign can later be extended to more runs.

What is drawn (the premises of the tube guarantee, see DESIGN.md):

* θ uniformly in ``plant.theta_box`` (or by ``theta_sampler(rng, plant)``);
* the initial state uniformly in ``x_r(0) ± x0_spread``, clipped to X;
* an i.i.d. uniform additive disturbance in ``disturbance_scale ·`` :func:`extra_disturbance_box`,
  the part of W not used by the parametric error ``z(x,u)(θ − θ0)`` (W's margin plus the
  plant's D), so that the total one-step model error stays inside W;
* Gaussian measurement noise of ``noise_std`` (0 by default: noise on the measured state
  is *not* covered by the tube, whose initial error is zero).

W is bounded only over the region the design was told the loop visits (``W_region_x``), so
each record also checks the premises after the fact: ``model_error_outside_W`` counts
the steps whose realized model error ``x(k+1) − f(x(k), u(k))`` left W and
``steps_outside_W_region`` the states outside that region. A violation of X or U in a
run whose premises held would contradict the guarantee; one in a run where they failed
does not.

Incremental output: with ``out_dir``, each finished run is appended (and flushed) to
``out_dir/runs.jsonl`` by the calling process; ``out_dir/campaign.json`` records the seed,
the design's hash and the settings. Calling :func:`campaign` again with the same
``out_dir``, design, settings and seed skips the runs already in ``runs.jsonl`` (a killed
campaign resumes; a larger ``n_runs`` extends it).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._json import to_jsonable
from .design import Design
from .tubes import Box

__all__ = ["CampaignResult", "campaign", "extra_disturbance_box", "run_one", "summarize"]

BACKENDS = ("sequential", "loky", "dask")
DISTURBANCES = ("uniform", "adversarial")
SCENARIOS = ("tracking", "regulation")
ESTIMATORS = ("concurrent", "gradient", "rls", None)
#: Keys of a record that depend on the machine (excluded from determinism comparisons).
TIMING_KEY = "timing"
_RUNS = "runs.jsonl"
_META = "campaign.json"


# --------------------------------------------------------------------------- the design
def _without_timings(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k != "seconds"}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _design_hash(data: dict[str, Any]) -> str:
    """SHA-256 of the design's JSON without its wall times (a recomputed design matches)."""
    text = json.dumps(_without_timings(data), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _design_payload(design: Design | dict | str | os.PathLike) -> tuple[tuple[str, str], str]:
    """``((kind, value), sha256)`` of the design: its JSON text, or a file path."""
    if isinstance(design, str | os.PathLike):
        path = Path(design).resolve()
        return ("path", str(path)), _design_hash(Design.load(path).to_dict())
    if isinstance(design, Design):
        data = design.to_dict()
    elif isinstance(design, dict):
        data = design
    else:
        raise TypeError(f"design must be a Design, its dict or a path to a .lbn file, got "
                        f"{type(design).__name__}")
    return ("json", json.dumps(data, sort_keys=True)), _design_hash(data)


_DESIGN_CACHE: dict[tuple[str, str], Design] = {}
_CACHE_LOCK = threading.Lock()
# IPOPT with MUMPS is not thread-safe: a Dask worker with several threads runs one loop
# at a time (give workers ``nthreads=1`` and more processes instead).
_RUN_LOCK = threading.Lock()


def _get_design(payload: tuple[str, str]) -> Design:
    kind, value = payload
    key = (kind, hashlib.sha256(value.encode()).hexdigest())
    with _CACHE_LOCK:
        d = _DESIGN_CACHE.get(key)
        if d is None:
            d = Design.load(value) if kind == "path" else Design.from_dict(json.loads(value))
            if len(_DESIGN_CACHE) > 8:
                _DESIGN_CACHE.clear()
            _DESIGN_CACHE[key] = d
    return d


def extra_disturbance_box(design: Design) -> Box:
    """The additive disturbance that fits in W on top of the parametric error.

    ``[W.lb − raw.lb, W.ub − raw.ub]`` with ``raw`` the design's bound of
    ``z(x,u)(θ − θ0)`` over θ in the box and the W region (before margin and D): any
    ``d`` in it keeps ``z(θ − θ0) + d`` inside W. For a design made with an explicit W
    (no raw bound stored) it is the plant's D, or ``{0}``.
    """
    W = design.W
    wd = design.diagnostics.get("W", {}) if isinstance(design.diagnostics, dict) else {}
    if "raw_lb" in wd and "raw_ub" in wd:
        lo = np.minimum(np.asarray(W.lb, float) - np.asarray(wd["raw_lb"], float), 0.0)
        hi = np.maximum(np.asarray(W.ub, float) - np.asarray(wd["raw_ub"], float), 0.0)
        return Box(lo, hi)
    D = design.plant.D
    if D is not None:
        return D
    return Box(np.zeros(design.plant.nx), np.zeros(design.plant.nx))


# --------------------------------------------------------------------------- one run
def uniform_theta(rng: np.random.Generator, plant: Any) -> NDArray[np.float64]:
    """Default θ sampler: uniform in ``plant.theta_box`` (θ0 when there is none)."""
    if plant.theta_box is None:
        return np.asarray(plant.theta_nominal, float).copy()
    return rng.uniform(plant.theta_box.lb, plant.theta_box.ub)


def _reference(design: Design, scenario: Any, n_steps: int):
    from .reference import Reference, paper_reference

    plant = design.plant
    if isinstance(scenario, Reference):
        return scenario
    if scenario == "tracking":
        return paper_reference(plant, n_steps, design.N)
    if scenario == "regulation":
        return Reference.constant(plant.x_e, plant.u_e)
    raise ValueError(f"scenario must be one of {SCENARIOS} or a Reference, got {scenario!r}")


def _estimator(name: str | None, plant: Any):
    from .estimator import ConcurrentLearningEstimator, GradientEstimator, RLSEstimator

    if name is None:
        return None
    cls = {"concurrent": ConcurrentLearningEstimator, "gradient": GradientEstimator,
           "rls": RLSEstimator}.get(name)
    if cls is None:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {name!r}")
    return cls(plant)


def run_one(payload: tuple[str, str], config: dict[str, Any], index: int,
            seed_seq: np.random.SeedSequence,
            theta_sampler: Callable[[np.random.Generator, Any], Any] | None = None,
            scenario: Any = None, trajectory: bool = True
            ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """One closed loop of a campaign; runs in a worker. Returns ``(record, trajectory)``.

    ``payload`` is ``("json", text)`` or ``("path", file)``; the design is rebuilt (and
    cached per process) from it. ``scenario`` overrides ``config["scenario"]`` (for a
    :class:`~lbnmpc.reference.Reference`, which is not JSON).

    The controller's :class:`~lbnmpc.mpc.GuaranteeLostWarning` is silenced here (one per
    run would flood a campaign's stderr): the record counts the steps without the tube
    guarantee instead (``steps_without_guarantee``, ``first_step_without_guarantee``),
    and :func:`summarize` aggregates them.
    """
    from .mpc import LBNMPC, GuaranteeLostWarning
    from .simulation import adversarial_disturbance, simulate

    with _RUN_LOCK:
        t_wall, t_cpu = time.perf_counter(), time.process_time()
        d = _get_design(payload)
        plant = d.plant
        nx, T = plant.nx, int(config["n_steps"])
        rng = np.random.default_rng(seed_seq)
        sampler = uniform_theta if theta_sampler is None else theta_sampler
        theta = np.asarray(sampler(rng, plant), float).reshape(plant.ntheta)
        ref = _reference(d, config["scenario"] if scenario is None else scenario, T)
        spread = np.broadcast_to(np.asarray(config["x0_spread"], float), (nx,))
        x0 = ref.x[0] + rng.uniform(-spread, spread)
        Xb = plant.X.interval_hull()
        x0 = np.clip(x0, Xb.lb, Xb.ub)
        Dx = extra_disturbance_box(d)
        scale = float(config["disturbance_scale"])
        dist = rng.uniform(scale * Dx.lb, scale * Dx.ub, (T, nx)) if scale > 0 else None
        if config.get("disturbance", "uniform") == "adversarial":
            dist = adversarial_disturbance(d, theta=theta)
        noise_seed = int(rng.integers(0, 2 ** 63 - 1))
        est = _estimator(config["estimator"], plant)
        ctrl = LBNMPC(d, estimator=est, variant=config["variant"], solver=config["solver"],
                      reference=ref, **config["controller_options"])
        true_plant = plant.replace(theta_true=theta)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuaranteeLostWarning)
            r = simulate(ctrl, x0, T, plant=true_plant, disturbance=dist,
                         noise_std=float(config["noise_std"]), seed=noise_seed,
                         integrator=config["integrator"], label=f"run {index}")
        m = r.metrics()
        timing = {k: m.pop(k) for k in list(m) if k.startswith("solve_time")}
        m.pop("label", None)
        timing["wall_s"] = time.perf_counter() - t_wall
        timing["cpu_s"] = time.process_time() - t_cpu
        timing["pid"] = os.getpid()
        rec = {
            "index": int(index),
            "seed": {"entropy": to_jsonable(seed_seq.entropy),
                     "spawn_key": list(seed_seq.spawn_key)},
            "variant": config["variant"],
            "theta_true": theta.tolist(),
            "x0": x0.tolist(),
            **m,  # includes the guarantee's premises, checked by simulate()
            "max_abs_x": np.max(np.abs(r.x), axis=0).tolist(),
            "max_abs_u": np.max(np.abs(r.u), axis=0).tolist(),
            TIMING_KEY: timing,
        }
        # No W region (a W given explicitly) leaves only the model-error premise.
        rec["premises_held"] = (rec["model_error_outside_W"] == 0
                                and not rec["steps_outside_W_region"])
        traj = None
        if trajectory:
            traj = {"index": int(index), "t": r.t, "x": r.x, "u": r.u, "x_ref": r.x_ref,
                    "u_ref": r.u_ref, "theta_hat": r.theta_hat, "theta_true": theta,
                    "state_margin": r.state_margin, "input_margin": r.input_margin}
        return to_jsonable(rec), traj


# --------------------------------------------------------------------------- summary
def _stats(v: list[float]) -> dict[str, float]:
    a = np.asarray(v, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": math.nan, "median": math.nan, "p95": math.nan, "min": math.nan,
                "max": math.nan}
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "min": float(a.min()), "max": float(a.max())}


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate numbers over run records (JSON-compatible).

    Among them ``steps_without_guarantee`` (total over the runs) and
    ``runs_without_guarantee`` (runs with at least one step without the tube guarantee;
    records written before that was counted contribute 0).
    """
    n = len(records)
    if n == 0:
        return {"n_runs": 0}

    def col(k: str) -> list[Any]:
        return [r[k] for r in records]

    sm, im = np.asarray(col("min_state_margin")), np.asarray(col("min_input_margin"))
    prem = [r for r in records if r["premises_held"]]
    rmse = np.asarray(col("tracking_rmse"), float)
    est = np.asarray(col("final_estimation_error"), float)
    no_guar = [int(r.get("steps_without_guarantee", 0)) for r in records]
    return {
        "n_runs": n,
        "variants": sorted({r["variant"] for r in records}),
        "state_violations": int(sum(col("state_violations"))),
        "runs_with_state_violation": int(sum(v > 0 for v in col("state_violations"))),
        "input_violations": int(sum(col("input_violations"))),
        "runs_with_input_violation": int(sum(v > 0 for v in col("input_violations"))),
        "min_state_margin": float(sm.min()),
        "worst_state_run": int(records[int(np.argmin(sm))]["index"]),
        "min_input_margin": float(im.min()),
        "worst_input_run": int(records[int(np.argmin(im))]["index"]),
        "fallbacks": int(sum(col("fallbacks"))),
        "runs_with_fallback": int(sum(v > 0 for v in col("fallbacks"))),
        "max_slack": float(np.max(col("max_slack"))),
        "steps_without_guarantee": int(sum(no_guar)),
        "runs_without_guarantee": int(sum(v > 0 for v in no_guar)),
        "recovery_steps": int(sum(r.get("recovery_steps", 0) for r in records)),
        "total_cost": _stats(col("total_cost")),
        "tracking_rmse_mean": rmse.mean(axis=0).tolist() if rmse.ndim == 2 else [],
        "final_estimation_error_mean": est.mean(axis=0).tolist() if est.ndim == 2 else [],
        "final_estimation_error_max": est.max(axis=0).tolist() if est.ndim == 2 else [],
        "runs_premises_held": len(prem),
        "runs_model_error_outside_W": int(sum(r["model_error_outside_W"] > 0
                                              for r in records)),
        "runs_outside_W_region": int(sum(bool(r["steps_outside_W_region"]) for r in records)),
        "max_w_excess": float(np.max(col("max_w_excess"))),
        "max_w_utilization": float(np.max(col("w_utilization"))),
        "violations_with_premises_held": int(sum(r["state_violations"] + r["input_violations"]
                                                 for r in prem)),
        "max_abs_x": np.max(np.asarray(col("max_abs_x"), float), axis=0).tolist(),
        "solve_time_p95_ms_median": float(np.median(
            [r[TIMING_KEY].get("solve_time_p95_ms", math.nan) for r in records])),
        "run_wall_s_median": float(np.median([r[TIMING_KEY]["wall_s"] for r in records])),
    }


def _strip_timing(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k != TIMING_KEY}


@dataclass(frozen=True, eq=False)
class CampaignResult:
    """Records of every run (sorted by index) and their summary.

    Attributes
    ----------
    records : list of dict
        One JSON-compatible dict per run (see :func:`run_one`); ``record["timing"]`` holds
        the machine-dependent numbers, everything else is deterministic.
    summary : dict
        :func:`summarize` of the records plus the campaign's settings and wall times.
    worst : dict or None
        Trajectory of the run with the smallest state margin (arrays ``t, x, u, x_ref,
        u_ref, theta_hat, state_margin, input_margin``) and the sets ``X_lb/X_ub/U_lb/U_ub``.
    out_dir : Path or None
    """

    records: list[dict[str, Any]]
    summary: dict[str, Any]
    worst: dict[str, Any] | None = None
    out_dir: Path | None = None
    config: dict[str, Any] = field(default_factory=dict)

    def outcomes(self) -> list[dict[str, Any]]:
        """The records without their timing: identical across backends and workers."""
        return [_strip_timing(r) for r in self.records]

    def to_markdown(self) -> str:
        """The summary as a markdown table."""
        s = self.summary
        c = self.config or s.get("config", {})
        if not s.get("n_runs"):
            return "# Campaign\n\nno runs\n"
        tc = s["total_cost"]

        def g(v: Any) -> str:
            if isinstance(v, float):
                return f"{v:.4g}"
            if isinstance(v, list):
                return "[" + ", ".join(g(x) for x in v) + "]"
            return str(v)

        rows = [
            ("runs", s["n_runs"]),
            ("variant / solver", f"{c.get('variant')} / {c.get('solver')}"),
            ("steps per run", c.get("n_steps")),
            ("state violations (steps / runs)",
             f"{s['state_violations']} / {s['runs_with_state_violation']}"),
            ("input violations (steps / runs)",
             f"{s['input_violations']} / {s['runs_with_input_violation']}"),
            ("smallest state margin (run)", f"{g(s['min_state_margin'])} ({s['worst_state_run']})"),
            ("smallest input margin (run)", f"{g(s['min_input_margin'])} ({s['worst_input_run']})"),
            ("fallbacks (steps / runs)", f"{s['fallbacks']} / {s['runs_with_fallback']}"),
            ("largest terminal slack", g(s["max_slack"])),
            ("steps without the tube guarantee (steps / runs)",
             f"{s.get('steps_without_guarantee', 0)} / {s.get('runs_without_guarantee', 0)}"),
            ("total cost mean / median / p95 / max",
             f"{g(tc['mean'])} / {g(tc['median'])} / {g(tc['p95'])} / {g(tc['max'])}"),
            ("tracking RMSE (mean per state)", g(s["tracking_rmse_mean"])),
            ("final |θ̂ − θ| mean / max", f"{g(s['final_estimation_error_mean'])} / "
                                          f"{g(s['final_estimation_error_max'])}"),
            ("runs with premises held", f"{s['runs_premises_held']} / {s['n_runs']}"),
            ("runs with model error outside W", s["runs_model_error_outside_W"]),
            ("largest |w − c_W| / radius of W", g(s["max_w_utilization"])),
            ("runs leaving the W region", s["runs_outside_W_region"]),
            ("violations in runs with premises held", s["violations_with_premises_held"]),
            ("largest |x| per state", g(s["max_abs_x"])),
            ("median wall time per run [s]", g(s["run_wall_s_median"])),
        ]
        if "wall_s" in s:
            rows.append(("campaign wall time [s] (computed runs)",
                         f"{g(s['wall_s'])} ({s.get('n_computed')})"))
        from .plotting import markdown_table

        lines = ["# Campaign summary", "",
                 markdown_table(("quantity", "value"), rows).rstrip("\n")]
        lines += ["", f"seed {c.get('seed')}, θ drawn in the plant's box, disturbance "
                      f"scale {c.get('disturbance_scale')} of the slack of W, noise std "
                      f"{c.get('noise_std')}, x0 spread {c.get('x0_spread')}."]
        return "\n".join(lines) + "\n"

    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``summary.md``, ``summary.json``, ``runs.jsonl`` and the figures."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.md").write_text(self.to_markdown(), encoding="utf-8")
        (out / "summary.json").write_text(
            json.dumps({"summary": self.summary, "config": self.config}, indent=2),
            encoding="utf-8")
        tmp = out / (_RUNS + ".tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            for r in self.records:
                fh.write(json.dumps(r) + "\n")
        os.replace(tmp, out / _RUNS)
        if self.records:
            self._plots(out)
        if self.worst is not None:
            np.savez_compressed(out / "worst_trajectory.npz",
                                **{k: np.asarray(v) for k, v in self.worst.items()})
        return out

    def _plots(self, out: Path) -> None:
        from matplotlib.figure import Figure
        from matplotlib.ticker import MaxNLocator

        recs = self.records
        label = self.config.get("variant", "")
        fig = Figure(figsize=(5, 3.5), layout="constrained")
        ax = fig.add_subplot()
        ax.hist([r["total_cost"] for r in recs], bins=min(40, max(5, len(recs) // 5)))
        ax.set_xlabel("closed-loop cost Σ ℓ(x, u) [–]")
        ax.set_ylabel("runs")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(f"{label}: cost over {len(recs)} runs")
        fig.savefig(out / "hist_cost.png", dpi=120)

        fig = Figure(figsize=(9, 3.5), layout="constrained")
        for j, (key, name, S) in enumerate((("min_state_margin", "state", "X"),
                                            ("min_input_margin", "input", "U"))):
            ax = fig.add_subplot(1, 2, j + 1)
            ax.hist([r[key] for r in recs], bins=min(40, max(5, len(recs) // 5)))
            ax.axvline(0.0, color="r", lw=1)
            ax.set_xlabel(f"smallest {name} margin over the run [units of {S}'s rows]")
            ax.set_ylabel("runs")
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        fig.suptitle(f"{label}: constraint margins (< 0 = violated)")
        fig.savefig(out / "hist_margins.png", dpi=120)

        w = self.worst
        if w is None:
            return
        from .plotting import axis_label

        x, u, t = np.asarray(w["x"]), np.asarray(w["u"]), np.asarray(w["t"])
        nx, nu = x.shape[1], u.shape[1]
        # Files written before the names (or units) were stored fall back to x_i, u_i
        # (unitless).
        sn = [str(v) for v in w.get("state_names", [f"x{i + 1}" for i in range(nx)])]
        un = [str(v) for v in w.get("input_names", [f"u{j + 1}" for j in range(nu)])]
        su = [str(v) for v in w.get("state_units", [""] * nx)]
        uu = [str(v) for v in w.get("input_units", [""] * nu)]
        fig = Figure(figsize=(10, 2.2 * ((nx + nu + 1) // 2)), layout="constrained")
        for i in range(nx + nu):
            ax = fig.add_subplot((nx + nu + 1) // 2, 2, i + 1)
            if i < nx:
                ax.plot(t, x[:, i], label="state x (worst run)")
                ax.plot(t, np.asarray(w["x_ref"])[:, i], "k--", lw=0.8, label="reference x_r")
                lb, ub, ylab, what = w["X_lb"][i], w["X_ub"][i], axis_label(sn[i], su[i]), "X"
            else:
                j = i - nx
                ax.step(t[:-1], u[:, j], where="post", label="input u (worst run)")
                lb, ub, ylab, what = w["U_lb"][j], w["U_ub"][j], axis_label(un[j], uu[j]), "U"
            first = True
            for b in (lb, ub):
                if np.isfinite(b):
                    ax.axhline(b, color="r", lw=0.8,
                               label=f"bounds of {what}" if first else "_bound")
                    first = False
            ax.set_ylabel(ylab)
            ax.set_xlabel("t [s]")
            if i in (0, nx):
                ax.legend(loc="best", fontsize=8)
        fig.suptitle(f"{label}: worst run {int(w['index'])} (smallest state margin "
                     f"{float(np.min(w['state_margin'])):.4g})")
        fig.savefig(out / "worst_trajectory.png", dpi=120)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> CampaignResult:
        """Read a campaign directory (``runs.jsonl`` and, if present, the worst run)."""
        d = Path(directory)
        recs = _read_runs(d / _RUNS)
        meta = json.loads((d / _META).read_text()) if (d / _META).exists() else {}
        worst = None
        if (d / "worst_trajectory.npz").exists():
            with np.load(d / "worst_trajectory.npz") as z:
                worst = {k: z[k] for k in z.files}
        recs = [recs[i] for i in sorted(recs)]
        summary = summarize(recs)
        if worst is not None and int(worst["index"]) != summary.get("worst_state_run"):
            worst = None  # saved before more runs were appended
        config = dict(meta.get("config", {}))
        if "seed" in meta:
            config["seed"] = meta["seed"]
        return cls(records=recs, summary=summary, worst=worst, out_dir=d, config=config)


# --------------------------------------------------------------------------- storage
def _read_runs(path: Path) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return out
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill
            out.setdefault(int(rec["index"]), rec)
    return out


def _prepare_out_dir(out: Path, meta: dict[str, Any]) -> dict[int, dict[str, Any]]:
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads(json.dumps(meta))  # compare JSON forms (tuples → lists)
    mpath = out / _META
    if mpath.exists():
        old = json.loads(mpath.read_text())
        for key in ("seed", "design_sha256", "config"):
            if old.get(key) != meta.get(key):
                raise ValueError(
                    f"{out} holds a different campaign ({key} differs: {old.get(key)!r} vs "
                    f"{meta.get(key)!r}); use another out_dir or delete it")
    else:
        tmp = out / (_META + ".tmp")
        tmp.write_text(json.dumps(meta, indent=2))
        os.replace(tmp, mpath)
    runs = out / _RUNS
    if runs.exists():
        # A kill can leave a partial last line; end it so the next append starts clean.
        with open(runs, "rb+") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell() > 0:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    fh.write(b"\n")
    return _read_runs(runs)


# --------------------------------------------------------------------------- backends
Task = tuple[int, np.random.SeedSequence]


def _iter_sequential(payload, config, tasks, sampler, scenario) -> Iterator[tuple]:
    for i, ss in tasks:
        yield run_one(payload, config, i, ss, sampler, scenario)


def _iter_loky(payload, config, tasks, sampler, scenario, n_jobs) -> Iterator[tuple]:
    from joblib import Parallel, delayed

    par = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")
    yield from par(delayed(run_one)(payload, config, i, ss, sampler, scenario)
                   for i, ss in tasks)


def _iter_dask(payload, config, tasks, sampler, scenario, n_jobs, scheduler) -> Iterator[tuple]:
    from dask.distributed import Client, LocalCluster, as_completed

    own: list[Any] = []
    if scheduler is None:
        cluster = LocalCluster(n_workers=max(n_jobs, 1), threads_per_worker=1,
                               processes=True, dashboard_address=None)
        own.append(cluster)
        client = Client(cluster)
        own.insert(0, client)
    elif isinstance(scheduler, Client):
        client = scheduler
    elif isinstance(scheduler, str):
        client = Client(scheduler)
        own.append(client)
    elif hasattr(scheduler, "scheduler_address"):
        client = Client(scheduler)
        own.append(client)
    else:
        raise TypeError("scheduler must be an address, a dask.distributed Client or a cluster")
    try:
        if payload[0] == "path":
            # A cluster need not share the file system: ship the design itself.
            payload = ("json", json.dumps(Design.load(payload[1]).to_dict(), sort_keys=True))
        # hash=False: a unique key, so a release from a previous call cannot race this one.
        pf = client.scatter(payload, broadcast=True, hash=False)
        futs = [client.submit(run_one, pf, config, i, ss, sampler, scenario, pure=False)
                for i, ss in tasks]
        try:
            for fut in as_completed(futs):
                yield fut.result()
        finally:
            for f in futs:
                f.cancel()
    finally:
        for obj in own:
            obj.close()


# --------------------------------------------------------------------------- campaign
def campaign(design: Design | dict | str | os.PathLike, n_runs: int, seed: int = 0, *,
             variant: str = "lbnmpc", solver: str = "ipopt", n_steps: int = 300,
             scenario: str | Any = "tracking",
             theta_sampler: Callable[[np.random.Generator, Any], Any] | None = None,
             noise_std: float = 0.0, disturbance_scale: float = 0.5,
             disturbance: str = "uniform",
             x0_spread: float | Iterable[float] = 0.02, estimator: str | None = "concurrent",
             integrator: str = "model", controller_options: dict[str, Any] | None = None,
             backend: str | None = None, n_jobs: int = 1, scheduler: Any = None,
             out_dir: str | os.PathLike | None = None, progress: bool = True
             ) -> CampaignResult:
    """Run ``n_runs`` random closed loops of one controller on ``design``.

    Parameters
    ----------
    design : Design, dict or path
        The design, its :meth:`~lbnmpc.design.Design.to_dict`, or a ``.lbn`` file. Workers
        rebuild it (and the controller) locally.
    n_runs : int
    seed : int
        Run ``i`` uses ``np.random.SeedSequence(seed).spawn(n_runs)[i]``.
    variant : {"lbnmpc", "nmpc", "ampc"}
    solver : str
        Controller solver (``"ipopt"``; see :data:`lbnmpc.mpc.SOLVERS`).
    n_steps : int
        Closed-loop samples per run.
    scenario : {"tracking", "regulation"} or Reference
        The paper's reference (from ``x_r(0)``), the equilibrium, or a given reference.
    theta_sampler : callable, optional
        ``theta_sampler(rng, plant) -> θ``; default uniform in ``plant.theta_box``. Must
        be picklable for the parallel backends (a module-level function).
    noise_std : float
        Measurement noise (outside the guarantee; default 0).
    disturbance_scale : float
        Fraction of :func:`extra_disturbance_box` the additive disturbance is drawn in
        (0 = none; ≤ 1 keeps the total model error inside W).
    disturbance : {"uniform", "adversarial"}
        "uniform": i.i.d. in ``disturbance_scale ·`` :func:`extra_disturbance_box`.
        "adversarial": every step the total model error is the vertex of W that pushes
        the state towards its nearest facet of X
        (:func:`lbnmpc.simulation.adversarial_disturbance`): the worst case inside the
        guarantee's premise; ``disturbance_scale`` is then unused.
    x0_spread : float or array
        Half-widths of the box around ``x_r(0)`` the initial state is drawn in.
    estimator : {"concurrent", "gradient", "rls", None}
    integrator : {"model", "rk4", "euler"}
        True-plant integrator (see :meth:`~lbnmpc.plant.Plant.simulate_step`). "model"
        (the paper's setting) keeps the model error ``z(θ − θ0) + d``; "rk4" adds the
        discretization error, which W does not cover unless the design was made for it.
    controller_options : dict, optional
        Keywords for :class:`~lbnmpc.mpc.LBNMPC`; default ``{"soft": "terminal"}``.
    backend : {"loky", "sequential", "dask"}, optional
        joblib's process pool, the calling process, or Dask distributed. Default "loky",
        or "dask" when a ``scheduler`` is given.
    n_jobs : int
        Worker processes (loky; and a local Dask cluster when ``scheduler`` is None).
    scheduler : str, Client or cluster, optional
        Dask scheduler address (``"tcp://host:8786"``), an existing ``Client`` or a
        cluster object; None with ``backend="dask"`` starts a ``LocalCluster``. Workers
        should run one thread each (IPOPT is serialized within a process).
    out_dir : path, optional
        Append each finished run to ``out_dir/runs.jsonl`` and resume from it.
    progress : bool
        One status line on stderr per finished run.
    """
    from .mpc import SOLVERS, VARIANTS
    from .reference import Reference

    if not isinstance(n_runs, int | np.integer) or n_runs < 0:
        raise ValueError(f"n_runs must be a non-negative integer, got {n_runs!r}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if backend is None:
        backend = "loky" if scheduler is None else "dask"
    if scheduler is not None and backend != "dask":
        raise ValueError(f"a scheduler is given but backend={backend!r}; use backend='dask'")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    if not (isinstance(scenario, Reference) or scenario in SCENARIOS):
        raise ValueError(f"scenario must be one of {SCENARIOS} or a Reference, got "
                         f"{scenario!r}")
    if int(n_steps) < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if not (np.isfinite(disturbance_scale) and disturbance_scale >= 0):
        raise ValueError(f"disturbance_scale must be >= 0, got {disturbance_scale}")
    if disturbance not in DISTURBANCES:
        raise ValueError(f"disturbance must be one of {DISTURBANCES}, got {disturbance!r}")
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")
    if n_jobs == 0 or n_jobs < -1:
        raise ValueError(f"n_jobs must be >= 1 or -1, got {n_jobs}")
    if n_jobs == -1:
        n_jobs = os.cpu_count() or 1

    payload, sha = _design_payload(design)
    spread = np.asarray(x0_spread, float)
    config: dict[str, Any] = {
        "variant": variant, "solver": solver, "n_steps": int(n_steps),
        "scenario": scenario if isinstance(scenario, str) else "custom",
        "theta_sampler": "uniform" if theta_sampler is None else
        f"{getattr(theta_sampler, '__module__', '?')}."
        f"{getattr(theta_sampler, '__qualname__', repr(theta_sampler))}",
        "noise_std": float(noise_std), "disturbance_scale": float(disturbance_scale),
        "disturbance": disturbance,
        "x0_spread": spread.tolist(), "estimator": estimator, "integrator": integrator,
        "controller_options": to_jsonable(dict({"soft": "terminal"} if controller_options is None
                                      else controller_options)),
    }
    if not isinstance(scenario, str):
        config["scenario_sha256"] = hashlib.sha256(
            np.ascontiguousarray(scenario.x).tobytes()
            + np.ascontiguousarray(scenario.u).tobytes()).hexdigest()
    scen_obj = None if isinstance(scenario, str) else scenario
    meta = {"format": "lbnmpc-campaign", "seed": int(seed), "design_sha256": sha,
            "config": config}
    children = np.random.SeedSequence(int(seed)).spawn(int(n_runs))
    done: dict[int, dict[str, Any]] = {}
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        done = {i: r for i, r in _prepare_out_dir(out, meta).items() if i < n_runs}
    tasks = [(i, children[i]) for i in range(n_runs) if i not in done]
    n_resumed = len(done)

    if backend == "sequential" or not tasks:
        it = _iter_sequential(payload, config, tasks, theta_sampler, scen_obj)
    elif backend == "loky":
        it = _iter_loky(payload, config, tasks, theta_sampler, scen_obj, n_jobs)
    else:
        it = _iter_dask(payload, config, tasks, theta_sampler, scen_obj, n_jobs, scheduler)

    records = dict(done)
    worst: dict[str, Any] | None = None
    t0 = time.perf_counter()
    fh = open(out / _RUNS, "a", encoding="utf-8") if out is not None else None
    try:
        for n_done, (rec, traj) in enumerate(it, start=1):
            records[rec["index"]] = rec
            if fh is not None:
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            if traj is not None and (worst is None or _worse(rec, records[worst["index"]])):
                worst = traj
            if progress:
                el = time.perf_counter() - t0
                rate = n_done / el if el > 0 else math.nan
                eta = (len(tasks) - n_done) / rate if rate > 0 else math.nan
                sys.stderr.write(f"\r[campaign {variant}] {n_done + n_resumed}/{n_runs} runs "
                                 f"({n_resumed} resumed) {rate:.2f} runs/s, ETA {eta:.0f} s")
                sys.stderr.flush()
    finally:
        if fh is not None:
            fh.close()
        if progress and tasks:
            sys.stderr.write("\n")
    wall = time.perf_counter() - t0
    recs = [records[i] for i in sorted(records)]
    summary = summarize(recs)
    summary.update({"n_computed": len(tasks), "n_resumed": n_resumed, "wall_s": wall,
                    "runs_per_s": len(tasks) / wall if tasks and wall > 0 else math.nan,
                    "backend": backend, "n_jobs": int(n_jobs), "seed": int(seed)})
    if recs:
        wi = summary["worst_state_run"]
        if worst is None or worst["index"] != wi:
            # The worst run was resumed from disk: it is deterministic, so run it again.
            _, worst = run_one(payload, config, wi, children[wi], theta_sampler, scen_obj)
        d = _get_design(payload)
        X, U = d.plant.X.interval_hull(), d.plant.U.interval_hull()
        worst = dict(worst, X_lb=X.lb, X_ub=X.ub, U_lb=U.lb, U_ub=U.ub,
                     state_names=np.array(d.plant.state_names),
                     input_names=np.array(d.plant.input_names),
                     state_units=np.array(d.plant.state_units),
                     input_units=np.array(d.plant.input_units))
    config = dict(config, seed=int(seed))
    result = CampaignResult(records=recs, summary=summary, worst=worst, out_dir=out,
                            config=config)
    if out is not None:
        result.save(out)
    return result


def _worse(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Is run ``a`` worse (smaller state margin; ties: smaller index) than ``b``?"""
    return (a["min_state_margin"], a["index"]) < (b["min_state_margin"], b["index"])
