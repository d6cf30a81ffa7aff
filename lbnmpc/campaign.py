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

Robustness of a long campaign:

* every option is checked (and the reference, the estimator and the controller built once
  in the calling process) *before* anything is written; ``campaign.json`` itself is only
  written with the first saved run, and a folder with no saved run (``runs.jsonl`` absent,
  empty or holding only failed runs) is free: a corrected rerun takes it over;
* ``out_dir/.lock`` (created with ``O_EXCL``, holding the pid, host and start time) keeps a
  second campaign out of the folder (:class:`CampaignLockedError`); a lock left by a
  process that no longer exists is taken over with a :class:`StaleLockWarning`;
* Ctrl-C stops the workers, closes ``runs.jsonl`` and releases the lock, then raises
  :class:`CampaignInterrupted` (a ``KeyboardInterrupt``) with the number of saved runs;
* a run that raises (in the controller, the simulation or ``theta_sampler``) or whose
  worker process dies is saved as a *failed* record (``"failed": true``, ``error_type``,
  ``error_message``, no metrics) and the campaign goes on; :func:`summarize` and the
  report list them, and the next call with the same ``out_dir`` retries them. Until the
  final report rewrites ``runs.jsonl`` (one line per run, sorted), a retried run has a
  failed line followed by its new one; the first successful line of an index counts;
* a write that fails (a full disk) stops the campaign with :class:`CampaignWriteError`;
  the lines already written stay valid and a rerun resumes from them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._atomic import write_text
from ._json import to_jsonable
from .design import Design
from .sets import Box

__all__ = ["BackendUnavailableError", "CampaignInterrupted", "CampaignLockedError",
           "CampaignResult", "CampaignWriteError", "FailedRunsWarning", "StaleLockWarning",
           "campaign", "extra_disturbance_box", "run_one", "saved_runs", "summarize"]

BACKENDS = ("sequential", "loky", "dask")
DISTURBANCES = ("uniform", "adversarial")
SCENARIOS = ("tracking", "regulation")
ESTIMATORS = ("concurrent", "gradient", "rls", None)
#: Keys of a record that depend on the machine (excluded from determinism comparisons).
TIMING_KEY = "timing"
_RUNS = "runs.jsonl"
_META = "campaign.json"
_LOCK = ".lock"
INTEGRATORS = ("model", "rk4", "euler")
#: What each parallel backend needs installed, and how to get it.
_BACKEND_NEEDS = {"loky": ("joblib", "joblib", "pip install joblib"),
                  "dask": ("dask.distributed", "dask[distributed]",
                           "pip install 'dask[distributed]'")}


# --------------------------------------------------------------------------- exceptions
class BackendUnavailableError(ImportError, ValueError):
    """The requested backend's package is not installed.

    An ``ImportError`` (what is missing) and a ``ValueError`` (a bad option: choose
    another backend). ``backend`` names the backend, ``name`` the missing module.
    """

    def __init__(self, backend: str, module: str, extra: str, install: str) -> None:
        super().__init__(f"backend {backend!r} needs {extra}: {install} (or use "
                         f"backend='sequential')", name=module)
        self.backend = backend


class CampaignLockedError(RuntimeError):
    """Another campaign holds ``out_dir``'s lock file.

    Attributes
    ----------
    out_dir : Path
        The folder.
    lock_path : Path
        ``out_dir/.lock``; delete it by hand only if no campaign is running there.
    pid : int or None
        Process holding the lock (None if the lock file could not be read).
    host : str or None
        Host name of that process.
    started : str or None
        When it took the lock (local time, ISO 8601).
    """

    def __init__(self, out_dir: Path, lock_path: Path, info: dict[str, Any] | None) -> None:
        info = info or {}
        self.out_dir, self.lock_path = Path(out_dir), Path(lock_path)
        self.pid: int | None = info.get("pid")
        self.host: str | None = info.get("host")
        self.started: str | None = info.get("started")
        who = ("a process whose lock file cannot be read" if self.pid is None else
               f"pid {self.pid} on {self.host or '?'}, started {self.started or '?'}")
        super().__init__(
            f"{self.out_dir} is in use by another campaign ({who}); wait for it to finish or "
            f"use another out_dir. If no campaign is running on it (a stale lock, e.g. "
            f"from another machine), delete {self.lock_path}")


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a campaign; what was finished is saved and resumable.

    Attributes
    ----------
    n_saved : int
        Successful runs in ``out_dir/runs.jsonl`` (resumed ones included); 0 without
        ``out_dir``.
    n_failed : int
        Failed runs saved (retried by the next call).
    n_runs : int
        Runs requested.
    out_dir : Path or None
    """

    def __init__(self, n_saved: int, out_dir: Path | None, n_runs: int,
                 n_failed: int = 0) -> None:
        self.n_saved, self.n_failed, self.n_runs = int(n_saved), int(n_failed), int(n_runs)
        self.out_dir = None if out_dir is None else Path(out_dir)
        if self.out_dir is None:
            msg = "interrupted: no out_dir, nothing saved"
        else:
            msg = (f"interrupted: {self.n_saved} of {self.n_runs} runs saved in "
                   f"{self.out_dir}; rerun the same command to resume")
        super().__init__(msg)


class CampaignWriteError(OSError):
    """Writing to ``out_dir`` failed (e.g. the disk is full); the campaign stopped.

    ``errno``/``strerror`` are those of the failed write. The runs saved before it stay
    valid: free the space and rerun the same call to resume.

    Attributes
    ----------
    out_dir : Path
    path : Path
        The file that could not be written.
    n_saved : int
        Successful runs in ``runs.jsonl``.
    """

    def __init__(self, out_dir: Path, path: Path, n_saved: int, cause: OSError) -> None:
        self.out_dir, self.path, self.n_saved = Path(out_dir), Path(path), int(n_saved)
        msg = (f"cannot write {self.path} ({cause.strerror or cause}); the campaign stopped "
               f"with {self.n_saved} runs saved in {self.out_dir}, which stay valid: free "
               f"the space and rerun the same command to resume")
        if cause.errno is None:
            super().__init__(msg)
        else:
            super().__init__(cause.errno, msg)


class StaleLockWarning(UserWarning):
    """The lock of a campaign process that no longer exists was taken over."""


class FailedRunsWarning(UserWarning):
    """Some runs of a campaign failed (saved as failed; the next call retries them)."""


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
            "seed": _seed_json(seed_seq),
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


def _seed_json(seed_seq: np.random.SeedSequence) -> dict[str, Any]:
    """A run's seed as stored in its record (success or failure alike)."""
    return {"entropy": to_jsonable(seed_seq.entropy), "spawn_key": list(seed_seq.spawn_key)}


def _failure_record(index: int, seed_seq: np.random.SeedSequence, config: dict[str, Any],
                    exc: BaseException, wall_s: float = math.nan) -> dict[str, Any]:
    """The record of run ``index`` that raised ``exc`` (no metrics; retried on resume)."""
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return to_jsonable({
        "index": int(index),
        "seed": _seed_json(seed_seq),
        "variant": config["variant"],
        "failed": True,
        "error_type": type(exc).__name__,
        "error_message": str(exc)[:2000],
        "traceback": tb[-4000:],
        TIMING_KEY: {"wall_s": wall_s, "pid": os.getpid()},
    })


def _run_safe(payload: tuple[str, str], config: dict[str, Any], index: int,
              seed_seq: np.random.SeedSequence,
              theta_sampler: Callable[[np.random.Generator, Any], Any] | None = None,
              scenario: Any = None, trajectory: bool = True
              ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """:func:`run_one`, with an exception turned into a failed record (see the module).

    ``KeyboardInterrupt`` and ``SystemExit`` are not caught.
    """
    t0 = time.perf_counter()
    try:
        return run_one(payload, config, index, seed_seq, theta_sampler, scenario, trajectory)
    except Exception as exc:  # noqa: BLE001 - any error of one run is that run's failure
        return _failure_record(index, seed_seq, config, exc, time.perf_counter() - t0), None


def _is_failed(rec: dict[str, Any]) -> bool:
    return bool(rec.get("failed", False))


# --------------------------------------------------------------------------- summary
def _stats(v: list[float]) -> dict[str, float]:
    a = np.asarray(v, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"mean": math.nan, "median": math.nan, "p95": math.nan, "min": math.nan,
                "max": math.nan}
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "min": float(a.min()), "max": float(a.max())}


def _failures_summary(failed: list[dict[str, Any]]) -> dict[str, Any]:
    failed = sorted(failed, key=lambda r: r["index"])
    return {"n_failed": len(failed),
            "failed_runs": [int(r["index"]) for r in failed],
            "failures": [{"index": int(r["index"]), "error_type": r.get("error_type", "?"),
                          "error_message": str(r.get("error_message", ""))[:300]}
                         for r in failed]}


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate numbers over run records (JSON-compatible).

    Among them ``steps_without_guarantee`` (total over the runs) and
    ``runs_without_guarantee`` (runs with at least one step without the tube guarantee;
    records written before that was counted contribute 0).

    Failed records (``"failed": true``) are not in the statistics: ``n_runs`` counts the
    successful runs, ``n_failed``, ``failed_runs`` (indices) and ``failures`` (index, error
    type and message of each) the failed ones.
    """
    failed = [r for r in records if _is_failed(r)]
    records = [r for r in records if not _is_failed(r)]
    n = len(records)
    if n == 0:
        return {"n_runs": 0, **_failures_summary(failed)}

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
        **_failures_summary(failed),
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
    config : dict
        The campaign's settings and seed.
    failures : list of dict
        The failed runs' records (``"failed": true``, ``error_type``, ``error_message``,
        ``traceback``; no metrics), sorted by index; not in ``records``. A call with the
        same ``out_dir`` retries them.
    """

    records: list[dict[str, Any]]
    summary: dict[str, Any]
    worst: dict[str, Any] | None = None
    out_dir: Path | None = None
    config: dict[str, Any] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)

    def outcomes(self) -> list[dict[str, Any]]:
        """The records without their timing: identical across backends and workers."""
        return [_strip_timing(r) for r in self.records]

    def to_markdown(self) -> str:
        """The summary as a markdown table."""
        s = self.summary
        c = self.config or s.get("config", {})
        failed = s.get("failures", [])
        fail_lines = [f"- run {f['index']}: {f['error_type']}: {f['error_message']}"
                      for f in failed]
        if fail_lines:
            fail_lines = ["", f"## Failed runs ({len(failed)}; retried by the next call with "
                              f"the same out_dir)", "", *fail_lines]
        if not s.get("n_runs"):
            return "\n".join(["# Campaign", "", "no successful runs", *fail_lines]) + "\n"
        tc = s["total_cost"]

        def g(v: Any) -> str:
            if isinstance(v, float):
                return f"{v:.4g}"
            if isinstance(v, list):
                return "[" + ", ".join(g(x) for x in v) + "]"
            return str(v)

        rows = [
            ("runs", s["n_runs"] if not failed else
             f"{s['n_runs']} (and {len(failed)} failed, not in the statistics)"),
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
        lines += fail_lines
        return "\n".join(lines) + "\n"

    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``summary.md``, ``summary.json``, ``runs.jsonl`` and the figures.

        ``runs.jsonl`` is replaced atomically (written to a temporary file first) by the
        successful and the failed records, one line per run sorted by index.
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / _RUNS, "".join(
            json.dumps(r) + "\n"
            for r in sorted(self.records + self.failures, key=lambda r: r["index"])))
        (out / "summary.md").write_text(self.to_markdown(), encoding="utf-8")
        (out / "summary.json").write_text(
            json.dumps({"summary": self.summary, "config": self.config}, indent=2),
            encoding="utf-8")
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
        runs = _read_runs(d / _RUNS)
        meta = json.loads((d / _META).read_text()) if (d / _META).exists() else {}
        worst = None
        if (d / "worst_trajectory.npz").exists():
            with np.load(d / "worst_trajectory.npz") as z:
                worst = {k: z[k] for k in z.files}
        recs = [runs[i] for i in sorted(runs) if not _is_failed(runs[i])]
        failures = [runs[i] for i in sorted(runs) if _is_failed(runs[i])]
        summary = summarize(recs + failures)
        if worst is not None and int(worst["index"]) != summary.get("worst_state_run"):
            worst = None  # saved before more runs were appended
        config = dict(meta.get("config", {}))
        if "seed" in meta:
            config["seed"] = meta["seed"]
        return cls(records=recs, summary=summary, worst=worst, out_dir=d, config=config,
                   failures=failures)

    def _repr_html_(self) -> str:
        """Jupyter's rich display: the summary's key numbers (see
        :func:`lbnmpc.display.campaign_html`); ``repr`` is unchanged."""
        from .display import campaign_html

        return campaign_html(self)


# --------------------------------------------------------------------------- storage
def _read_runs(path: Path) -> dict[int, dict[str, Any]]:
    """Records of ``runs.jsonl`` by index: the first successful line of an index, else its
    last failed one; cut or unreadable lines are skipped."""
    out: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return out
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
                i = int(rec["index"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                continue  # a line cut by a kill or a full disk
            if i not in out or _is_failed(out[i]):
                out[i] = rec
    return out


def saved_runs(out_dir: str | os.PathLike, n_runs: int | None = None) -> int:
    """How many runs below ``n_runs`` (all, if None) ``out_dir/runs.jsonl`` holds
    successfully — what a resume would skip.

    Parameters
    ----------
    out_dir : path
        A campaign folder.
    n_runs : int, optional
        Count only runs with an index below it.

    Returns
    -------
    int
    """
    runs = _read_runs(Path(out_dir) / _RUNS)
    return sum((n_runs is None or i < n_runs) and not _is_failed(r) for i, r in runs.items())


def _append_record(fh: Any, line: str) -> None:
    """Append one line to ``runs.jsonl`` and push it to the disk (the write under test)."""
    fh.write(line)
    fh.flush()
    os.fsync(fh.fileno())


def _end_cut_line(path: Path) -> None:
    """A kill (or a full disk) can leave a partial last line: end it, so the next append
    starts clean (the cut line is then skipped by :func:`_read_runs`)."""
    if not path.exists():
        return
    with open(path, "rb+") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() > 0:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                fh.write(b"\n")


def _prepare_out_dir(out: Path, meta: dict[str, Any]
                     ) -> tuple[dict[int, dict[str, Any]], bool]:
    """``(records already saved, campaign.json to be written?)``; called under the lock.

    A folder holding another campaign's ``campaign.json`` is refused, unless none of its
    runs succeeded (nothing to lose): it is then free, its failed lines are discarded.
    """
    meta = json.loads(json.dumps(meta))  # compare JSON forms (tuples → lists)
    mpath, runs = out / _META, out / _RUNS
    try:
        old = json.loads(mpath.read_text()) if mpath.exists() else None
    except (OSError, json.JSONDecodeError):
        old = {}
    saved = _read_runs(runs)
    if old is None:
        write_meta = True
    else:
        diff = [k for k in ("seed", "design_sha256", "config") if old.get(k) != meta.get(k)]
        write_meta = bool(diff)
        if diff and any(not _is_failed(r) for r in saved.values()):
            k = diff[0]
            raise ValueError(
                f"{out} holds a different campaign ({k} differs: {old.get(k)!r} vs "
                f"{meta.get(k)!r}); use another out_dir or delete it")
        if diff and saved:
            warnings.warn(f"{out}: discarding the {len(saved)} failed runs of a different "
                          f"campaign (no run of it succeeded)", UserWarning, stacklevel=3)
            runs.unlink()
            saved = {}
    _end_cut_line(runs)
    return saved, write_meta


class _RunStore:
    """Appends records to ``out/runs.jsonl``; writes ``campaign.json`` with the first one."""

    def __init__(self, out: Path, meta: dict[str, Any], write_meta: bool, n_runs: int) -> None:
        self.out, self.path, self.n_runs = out, out / _RUNS, n_runs
        self.meta = meta if write_meta else None
        self.fh: Any = None

    def count(self) -> tuple[int, int]:
        """``(successful, failed)`` runs of this campaign on disk (read back: exact even
        when a Ctrl-C or a failed write came in the middle of an append)."""
        saved = [r for i, r in _read_runs(self.path).items() if i < self.n_runs]
        n_failed = sum(_is_failed(r) for r in saved)
        return len(saved) - n_failed, n_failed

    def append(self, rec: dict[str, Any]) -> None:
        target = self.path
        try:
            if self.meta is not None:
                target = self.out / _META
                write_text(target, json.dumps(self.meta, indent=2))
                self.meta, target = None, self.path
            if self.fh is None:
                self.fh = open(self.path, "a", encoding="utf-8")
            _append_record(self.fh, json.dumps(rec) + "\n")
        except OSError as exc:
            self.close()
            raise CampaignWriteError(self.out, target, self.count()[0], exc) from exc

    def close(self) -> None:
        fh, self.fh = self.fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError:
                pass  # the buffered rest of a failed write: the cut line is skipped


# --------------------------------------------------------------------------- the lock
def _read_lock(path: Path) -> dict[str, Any] | None:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def _process_start(pid: int) -> float | None:
    """Start time (Unix seconds) of process ``pid`` on Linux, else None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text()
                     .splitlines() if line.startswith("btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _holder_alive(info: dict[str, Any]) -> bool:
    """Is the lock's process still running? Another host's lock counts as alive."""
    if info.get("host") != socket.gethostname():
        return True
    try:
        pid = int(info["pid"])
    except (KeyError, TypeError, ValueError):
        return True
    if pid <= 0:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process
    except OSError:
        return True
    # The pid may have been reused by a process started after the lock was taken.
    start, taken = _process_start(pid), info.get("started_unix")
    if start is not None and isinstance(taken, int | float) and start > taken + 2.0:
        return False
    return True


class _Lock:
    """``out/.lock``: created with O_EXCL, removed by :meth:`release` if still ours."""

    def __init__(self, out: Path) -> None:
        self.out, self.path = out, out / _LOCK
        self.token = uuid.uuid4().hex
        self.held = False

    def acquire(self) -> None:
        takeover = self.path.with_name(_LOCK + ".takeover")
        for _ in range(200):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                pass
            else:
                info = {"pid": os.getpid(), "host": socket.gethostname(),
                        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                        "started_unix": time.time(), "token": self.token}
                try:
                    os.write(fd, json.dumps(info).encode())
                    os.fsync(fd)
                finally:
                    os.close(fd)
                self.held = True
                return
            info = _read_lock(self.path)
            if info is None:
                # Being written by its owner, gone meanwhile, or garbage left by a kill.
                try:
                    age = time.time() - self.path.stat().st_mtime
                except FileNotFoundError:
                    continue
                if age < 5.0:
                    time.sleep(0.05)
                    continue
            elif _holder_alive(info):
                raise CampaignLockedError(self.out, self.path, info)
            # Stale: remove it under a takeover lock, so that two processes taking over
            # at once cannot remove a lock the other one just created.
            try:
                tfd = os.open(takeover, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    if time.time() - takeover.stat().st_mtime > 30.0:
                        takeover.unlink(missing_ok=True)
                except FileNotFoundError:
                    pass
                time.sleep(0.05)
                continue
            try:
                if _read_lock(self.path) == info:
                    self.path.unlink(missing_ok=True)
                    who = ("an unreadable lock file" if info is None else
                           f"pid {info.get('pid')}, started {info.get('started')}")
                    warnings.warn(f"{self.out}: took over the stale lock of a campaign that "
                                  f"is no longer running ({who})", StaleLockWarning,
                                  stacklevel=3)
            finally:
                os.close(tfd)
                takeover.unlink(missing_ok=True)
        raise CampaignLockedError(self.out, self.path, _read_lock(self.path))

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        info = _read_lock(self.path)
        if info is not None and info.get("token") == self.token:
            self.path.unlink(missing_ok=True)


# --------------------------------------------------------------------------- backends
Task = tuple[int, np.random.SeedSequence]
Outcome = tuple[dict[str, Any], dict[str, Any] | None]


def _iter_sequential(payload, config, tasks, sampler, scenario) -> Iterator[Outcome]:
    for i, ss in tasks:
        yield _run_safe(payload, config, i, ss, sampler, scenario)


#: Thread pools limited in loky's workers, as joblib does (cpu_count // n_jobs each).
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS",
                "NUMEXPR_NUM_THREADS")


def _loky_executor(n_jobs: int) -> Any:
    """joblib's reusable loky pool (a new one if the previous one broke)."""
    from joblib.externals.loky import cpu_count, get_reusable_executor

    default = str(max(cpu_count() // n_jobs, 1))
    env = {v: os.environ.get(v, default) for v in _THREAD_VARS}
    if "ENABLE_IPC" not in os.environ:
        env["ENABLE_IPC"] = "1"
    return get_reusable_executor(max_workers=n_jobs, timeout=300, env=env)


def _collect(fut: Future, task: Task, config: dict[str, Any]) -> Outcome | None:
    """A finished future's outcome; None when its worker died (the pool is broken)."""
    from concurrent.futures.process import BrokenProcessPool

    exc = fut.exception()
    if exc is None:
        return fut.result()
    if isinstance(exc, KeyboardInterrupt):  # Ctrl-C reached the worker first
        raise KeyboardInterrupt
    if isinstance(exc, BrokenProcessPool):
        return None
    return _failure_record(task[0], task[1], config, exc), None  # e.g. a pickling error


def _iter_loky(payload, config, tasks, sampler, scenario, n_jobs) -> Iterator[Outcome]:
    """At most ``n_jobs`` runs in flight on loky's pool.

    When a worker dies (``TerminatedWorkerError``: a segfault, ``os._exit``, the OOM
    killer) every run in flight is lost with it and the pool breaks: those runs are then
    run again one at a time on a new pool, so the run that kills its worker again is
    the one recorded as failed; the others are computed normally.
    """
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(reversed(tasks))
    running: dict[Future, Task] = {}
    suspects: list[Task] = []
    ex = _loky_executor(n_jobs)
    n_refused = 0  # submissions refused in a row by a pool broken before they ran

    def submit(task: Task) -> Future | None:
        nonlocal ex, n_refused
        try:
            fut = ex.submit(_run_safe, payload, config, task[0], task[1], sampler, scenario)
        except BrokenProcessPool:
            n_refused += 1
            if n_refused > 3:
                raise
            ex = _loky_executor(n_jobs)  # a new pool; the task did not run
            return None
        n_refused = 0
        running[fut] = task
        return fut

    finished = False
    try:
        while queue or running or suspects:
            if suspects:
                fut = submit(suspects[0])
                if fut is None:
                    continue
                task = suspects.pop(0)
                wait([fut])
                del running[fut]
                out = _collect(fut, task, config)
                if out is None:  # it killed its worker again: its failure
                    out = _failure_record(task[0], task[1], config, fut.exception()), None
                    ex = _loky_executor(n_jobs)
                yield out
                continue
            while queue and len(running) < n_jobs:
                if submit(queue[-1]) is None:
                    break
                queue.pop()
            if not running:
                continue
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            broken: list[Task] = []
            for fut in sorted(done, key=lambda f: running[f][0]):
                task = running.pop(fut)
                out = _collect(fut, task, config)
                if out is None:
                    broken.append(task)
                else:
                    yield out
            if broken:
                wait(list(running))  # a broken pool fails every pending future
                for fut in sorted(running, key=lambda f: running[f][0]):
                    out = _collect(fut, running[fut], config)
                    if out is None:
                        broken.append(running[fut])
                    else:
                        yield out  # finished before the worker died
                running.clear()
                suspects = sorted(broken, key=lambda t: t[0])
                ex = _loky_executor(n_jobs)
        finished = True
    finally:
        if not finished:  # interrupted, or the caller stopped (a failed write)
            for fut in running:
                fut.cancel()
            ex.shutdown(wait=True, kill_workers=True)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while child processes are started (they inherit it); main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _iter_dask(payload, config, tasks, sampler, scenario, n_jobs, scheduler
               ) -> Iterator[Outcome]:
    from dask.distributed import Client, LocalCluster, as_completed

    own: list[Any] = []
    if scheduler is None:
        with _sigint_ignored():  # Ctrl-C is the caller's: no traceback from each worker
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
        futs = {client.submit(_run_safe, pf, config, i, ss, sampler, scenario, pure=False):
                (i, ss) for i, ss in tasks}
        try:
            for fut in as_completed(list(futs)):
                i, ss = futs[fut]
                try:
                    out = fut.result()
                except KeyboardInterrupt:
                    raise
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost, cancelled...
                    out = _failure_record(i, ss, config, exc), None
                yield out
        finally:
            for f in futs:
                f.cancel()
    finally:
        for obj in own:
            obj.close()


# --------------------------------------------------------------------------- checks
def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_nonneg(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def _check_spread(x0_spread: Any, nx: int) -> NDArray[np.float64]:
    try:
        spread = np.asarray(x0_spread, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"x0_spread must be a number or {nx} numbers (one per state), got "
                         f"{x0_spread!r}") from None
    if not (spread.ndim == 0 or (spread.ndim == 1 and spread.size in (1, nx))):
        raise ValueError(f"x0_spread must be one number or {nx} numbers (one per state), "
                         f"got {spread.size} numbers of shape {spread.shape}")
    if not np.all(np.isfinite(spread)) or np.any(spread < 0):
        raise ValueError(f"x0_spread must be finite and >= 0 (half-widths of the box around "
                         f"x_r(0)), got {spread.tolist()}")
    return spread


def _callable_name(f: Any) -> str:
    """``module.qualname`` of a function, else of the callable's type."""
    if not hasattr(f, "__qualname__"):
        f = type(f)
    return f"{getattr(f, '__module__', '?')}.{f.__qualname__}"


def _check_run_setup(d: Design, scenario: Any, n_steps: int, estimator: str | None,
                     variant: str, solver: str, opts: dict[str, Any], disturbance: str,
                     integrator: str) -> None:
    """Build once here what every run builds (a systematic error is an option error)."""
    from .mpc import LBNMPC, GuaranteeLostWarning
    from .simulation import adversarial_disturbance

    plant = d.plant
    name = scenario if isinstance(scenario, str) else "a Reference"
    try:
        ref = _reference(d, scenario, n_steps)
        if ref.nx != plant.nx or ref.nu != plant.nu:
            raise ValueError(f"the reference has (nx, nu) = ({ref.nx}, {ref.nu}), the plant "
                             f"({plant.nx}, {plant.nu})")
    except Exception as exc:
        raise ValueError(f"scenario={name!r} is not available for this design's plant "
                         f"({exc}); use scenario='regulation' or pass a "
                         f"lbnmpc.reference.Reference") from exc
    if integrator != "model" and (plant.rhs is None or plant.Ts is None):
        raise ValueError(f"integrator={integrator!r} needs a plant built with "
                         f"Plant.from_continuous; use integrator='model'")
    try:
        est = _estimator(estimator, plant)
    except Exception as exc:
        raise ValueError(f"estimator={estimator!r} cannot be built for this plant: "
                         f"{exc}") from exc
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuaranteeLostWarning)
            # No JIT compilation for a check (the workers compile their own).
            LBNMPC(d, estimator=est, variant=variant, solver=solver, reference=ref,
                   **dict(opts, jit=False))
    except Exception as exc:
        raise ValueError(f"the controller cannot be built with variant={variant!r}, "
                         f"solver={solver!r}, controller_options={opts!r}: "
                         f"{type(exc).__name__}: {exc}") from exc
    if disturbance == "adversarial":
        try:
            adversarial_disturbance(d, theta=plant.theta_nominal)
        except Exception as exc:
            raise ValueError(f"disturbance='adversarial' is not available for this design: "
                             f"{exc}") from exc


def _check_backend(backend: str, sampler: Any, scenario: Any) -> None:
    """The backend's package importable, and what it ships to workers picklable."""
    import importlib

    if backend not in _BACKEND_NEEDS:
        return
    module, extra, install = _BACKEND_NEEDS[backend]
    try:
        importlib.import_module(module)
        import cloudpickle  # what loky and Dask pickle with
    except ImportError as exc:
        raise BackendUnavailableError(backend, module, extra, install) from exc
    try:
        cloudpickle.dumps((sampler, scenario))
    except Exception as exc:
        raise ValueError(f"backend {backend!r} ships theta_sampler and scenario to its "
                         f"workers, but they cannot be pickled ({type(exc).__name__}: "
                         f"{exc}); use a module-level function or backend='sequential'"
                         ) from exc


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
        Append each finished run to ``out_dir/runs.jsonl`` and resume from it (see the
        module's notes: the lock, failed runs, a folder with no saved run is free).
    progress : bool
        One status line on stderr per finished run.

    Returns
    -------
    CampaignResult
        The successful runs in ``records``, the failed ones in ``failures`` (a
        :class:`FailedRunsWarning` is emitted when there are any).

    Raises
    ------
    ValueError
        A bad option, found before anything is written: among others an ``x0_spread``
        that is not one number or ``nx`` non-negative ones, a ``scenario`` the plant has no
        reference for (``"tracking"`` is the 4-state manipulator's), a controller that
        cannot be built with these settings, a ``theta_sampler`` a parallel backend cannot
        pickle; or an ``out_dir`` holding another campaign's saved runs.
    BackendUnavailableError
        The backend's package is missing (an ``ImportError`` and a ``ValueError``).
    CampaignLockedError
        Another live process holds ``out_dir/.lock``.
    CampaignInterrupted
        Ctrl-C (a ``KeyboardInterrupt``): the workers were stopped, the finished runs are
        saved and the lock released; the same call resumes.
    CampaignWriteError
        A write to ``out_dir`` failed (an ``OSError``, e.g. a full disk); the runs saved
        before it stay valid and the same call resumes.
    """
    from .mpc import SOLVERS, VARIANTS
    from .reference import Reference

    # Every option is checked before anything is written.
    n_runs = _check_int("n_runs", n_runs, 0)
    seed = _check_int("seed", seed, 0)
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
    n_steps = _check_int("n_steps", n_steps, 1)
    disturbance_scale = _check_nonneg("disturbance_scale", disturbance_scale)
    if disturbance not in DISTURBANCES:
        raise ValueError(f"disturbance must be one of {DISTURBANCES}, got {disturbance!r}")
    noise_std = _check_nonneg("noise_std", noise_std)
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int | np.integer) or \
            not (n_jobs >= 1 or n_jobs == -1):
        raise ValueError(f"n_jobs must be an integer >= 1 or -1 (all CPUs), got {n_jobs!r}")
    n_jobs = (os.cpu_count() or 1) if n_jobs == -1 else int(n_jobs)
    if controller_options is not None and not isinstance(controller_options, dict):
        raise ValueError(f"controller_options must be a dict, got "
                         f"{type(controller_options).__name__}")
    if theta_sampler is not None and not callable(theta_sampler):
        raise ValueError(f"theta_sampler must be callable(rng, plant), got {theta_sampler!r}")
    out = None if out_dir is None else Path(out_dir)
    if out is not None and out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {out} exists and is not a folder")

    payload, sha = _design_payload(design)
    d = _get_design(payload)
    spread = _check_spread(x0_spread, d.plant.nx)
    opts = dict({"soft": "terminal"} if controller_options is None else controller_options)
    _check_run_setup(d, scenario, n_steps, estimator, variant, solver, opts, disturbance,
                     integrator)
    scen_obj = None if isinstance(scenario, str) else scenario
    _check_backend(backend, theta_sampler, scen_obj)

    config: dict[str, Any] = {
        "variant": variant, "solver": solver, "n_steps": n_steps,
        "scenario": scenario if isinstance(scenario, str) else "custom",
        "theta_sampler": "uniform" if theta_sampler is None else _callable_name(theta_sampler),
        "noise_std": noise_std, "disturbance_scale": disturbance_scale,
        "disturbance": disturbance,
        "x0_spread": spread.tolist(), "estimator": estimator, "integrator": integrator,
        "controller_options": to_jsonable(opts),
    }
    if scen_obj is not None:
        config["scenario_sha256"] = hashlib.sha256(
            np.ascontiguousarray(scen_obj.x).tobytes()
            + np.ascontiguousarray(scen_obj.u).tobytes()).hexdigest()
    meta = {"format": "lbnmpc-campaign", "seed": seed, "design_sha256": sha,
            "config": config}
    children = np.random.SeedSequence(seed).spawn(n_runs)

    lock: _Lock | None = None
    store: _RunStore | None = None
    records: dict[int, dict[str, Any]] = {}
    try:
        saved: dict[int, dict[str, Any]] = {}
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            lock = _Lock(out)
            lock.acquire()
            saved, write_meta = _prepare_out_dir(out, meta)
            store = _RunStore(out, meta, write_meta, n_runs)
            saved = {i: r for i, r in saved.items() if i < n_runs}
        done = {i: r for i, r in saved.items() if not _is_failed(r)}
        n_retried = len(saved) - len(done)
        tasks = [(i, children[i]) for i in range(n_runs) if i not in done]
        n_resumed = len(done)
        records.update(done)
        worst, wall = _run_tasks(tasks, records, store, payload, config, theta_sampler,
                                 scen_obj, backend, n_jobs, scheduler,
                                 progress and bool(tasks), n_runs, n_resumed)

        recs = [records[i] for i in sorted(records) if not _is_failed(records[i])]
        failures = [records[i] for i in sorted(records) if _is_failed(records[i])]
        summary = summarize(recs + failures)
        summary.update({"n_computed": len(tasks), "n_resumed": n_resumed,
                        "n_retried": n_retried, "wall_s": wall,
                        "runs_per_s": len(tasks) / wall if tasks and wall > 0 else math.nan,
                        "backend": backend, "n_jobs": n_jobs, "seed": seed})
        if recs:
            worst = _worst_trajectory(d, payload, config, summary["worst_state_run"], worst,
                                      children, theta_sampler, scen_obj)
        result = CampaignResult(records=recs, summary=summary, worst=worst, out_dir=out,
                                config=dict(config, seed=seed), failures=failures)
        if out is not None:
            try:
                result.save(out)
            except OSError as exc:
                path = Path(exc.filename) if exc.filename else out
                n_saved = store.count()[0] if store is not None else 0
                raise CampaignWriteError(out, path, n_saved, exc) from exc
        if failures:
            f0 = failures[0]
            where = (f"saved as failed in {out / _RUNS}; rerun the same call to retry them"
                     if out is not None else "give out_dir to keep and retry them")
            warnings.warn(f"{len(failures)} of {n_runs} runs failed (first: run {f0['index']}, "
                          f"{f0['error_type']}: {f0['error_message'][:200]}); {where}",
                          FailedRunsWarning, stacklevel=2)
        return result
    except KeyboardInterrupt as exc:
        if isinstance(exc, CampaignInterrupted):
            raise
        # _run_tasks closed the store on its way out; the count is read back from disk.
        n_saved, n_failed = store.count() if store is not None else (0, 0)
        raise CampaignInterrupted(n_saved, out, n_runs, n_failed) from None
    finally:
        if store is not None:
            store.close()
        if lock is not None:
            lock.release()


def _run_tasks(tasks: list[Task], records: dict[int, dict[str, Any]], store: _RunStore | None,
               payload: tuple[str, str], config: dict[str, Any], sampler: Any, scen_obj: Any,
               backend: str, n_jobs: int, scheduler: Any, progress: bool, n_runs: int,
               n_resumed: int) -> tuple[dict[str, Any] | None, float]:
    """Compute ``tasks`` into ``records`` (and ``store``); ``(worst trajectory, wall)``."""
    if backend == "sequential" or not tasks:
        it = _iter_sequential(payload, config, tasks, sampler, scen_obj)
    elif backend == "loky":
        it = _iter_loky(payload, config, tasks, sampler, scen_obj, n_jobs)
    else:
        it = _iter_dask(payload, config, tasks, sampler, scen_obj, n_jobs, scheduler)
    worst: dict[str, Any] | None = None
    n_failed = 0
    t0 = time.perf_counter()
    try:
        for n_done, (rec, traj) in enumerate(it, start=1):
            i = int(rec["index"])
            records[i] = rec
            if store is not None:
                store.append(rec)
            if _is_failed(rec):
                n_failed += 1
            elif traj is not None and (worst is None or _worse(rec, records[worst["index"]])):
                worst = traj
            if progress:
                el = time.perf_counter() - t0
                rate = n_done / el if el > 0 else math.nan
                eta = (len(tasks) - n_done) / rate if rate > 0 else math.nan
                failed = f", {n_failed} failed" if n_failed else ""
                sys.stderr.write(f"\r[campaign {config['variant']}] {n_done + n_resumed}/"
                                 f"{n_runs} runs ({n_resumed} resumed{failed}) {rate:.2f} "
                                 f"runs/s, ETA {eta:.0f} s")
                sys.stderr.flush()
    finally:
        it.close()  # stops the workers when leaving early (Ctrl-C, a failed write)
        if store is not None:
            store.close()
        if progress:
            sys.stderr.write("\n")
    return worst, time.perf_counter() - t0


def _worst_trajectory(d: Design, payload: tuple[str, str], config: dict[str, Any], wi: int,
                      worst: dict[str, Any] | None, children: list[np.random.SeedSequence],
                      sampler: Any, scen_obj: Any) -> dict[str, Any] | None:
    """The worst run's trajectory with the plant's sets and names (None if unavailable)."""
    if worst is None or worst["index"] != wi:
        # The worst run was resumed from disk: it is deterministic, so run it again.
        try:
            _, worst = run_one(payload, config, wi, children[wi], sampler, scen_obj)
        except Exception as exc:  # noqa: BLE001 - the records are complete without it
            warnings.warn(f"the worst run {wi} could not be recomputed for its trajectory "
                          f"({type(exc).__name__}: {exc}); no worst_trajectory files",
                          RuntimeWarning, stacklevel=3)
            return None
    X, U = d.plant.X.interval_hull(), d.plant.U.interval_hull()
    return dict(worst, X_lb=X.lb, X_ub=X.ub, U_lb=U.lb, U_ub=U.ub,
                state_names=np.array(d.plant.state_names),
                input_names=np.array(d.plant.input_names),
                state_units=np.array(d.plant.state_units),
                input_units=np.array(d.plant.input_units))


def _worse(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Is run ``a`` worse (smaller state margin; ties: smaller index) than ``b``?"""
    return (a["min_state_margin"], a["index"]) < (b["min_state_margin"], b["index"])
