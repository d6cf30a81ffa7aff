"""One closed loop of a campaign, as a worker runs it.

The design travels to the workers as a *payload* (its JSON text or a file path) and is
rebuilt and cached once per process (:func:`get_design`); :func:`run_one` draws the run's
randomness from its ``SeedSequence`` and simulates; :func:`run_safe` turns an exception
into a failed record.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._json import to_jsonable
from ..design import Design
from ..sets import Box
from .records import TIMING_KEY, failure_record, seed_json

__all__ = ["DISTURBANCES", "ESTIMATORS", "INTEGRATORS", "SCENARIOS", "design_payload",
           "extra_disturbance_box", "get_design", "interrupted_by", "make_estimator",
           "reference_for", "run_one", "run_safe", "uniform_theta"]

DISTURBANCES = ("uniform", "adversarial")
SCENARIOS = ("tracking", "regulation")
ESTIMATORS = ("concurrent", "gradient", "rls", None)
INTEGRATORS = ("model", "rk4", "euler")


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


def design_payload(design: Design | dict | str | os.PathLike) -> tuple[tuple[str, str], str]:
    """``((kind, value), sha256)`` of the design: its JSON text, or a file path.

    Parameters
    ----------
    design : Design, dict, str or os.PathLike
        The design, its document, or its file.

    Returns
    -------
    payload : tuple of str
        ``(kind, value)``.
    sha256 : str
        The design's hash.

    Raises
    ------
    TypeError
        If ``design`` is none of these.
    """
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


def get_design(payload: tuple[str, str]) -> Design:
    """The design of ``payload`` (see :func:`design_payload`), rebuilt once per process.

    Parameters
    ----------
    payload : tuple of str
        From :func:`design_payload`.

    Returns
    -------
    Design
    """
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

    Parameters
    ----------
    design : Design
        The design whose W and parametric bound are compared.

    Returns
    -------
    Box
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
    """Default θ sampler: uniform in ``plant.theta_box`` (θ0 when there is none).

    Parameters
    ----------
    rng : numpy.random.Generator
        The run's random source.
    plant : Plant
        The plant.

    Returns
    -------
    ndarray
    """
    if plant.theta_box is None:
        return np.asarray(plant.theta_nominal, float).copy()
    return rng.uniform(plant.theta_box.lb, plant.theta_box.ub)


def reference_for(design: Design, scenario: Any, n_steps: int):
    """The :class:`~lbnmpc.reference.Reference` of ``scenario`` (a name or a Reference).

    Parameters
    ----------
    design : Design
        The design (its plant and horizon).
    scenario : str or Reference
        A scenario name or a reference.
    n_steps : int
        Samples of the closed loop.

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        If the scenario is unknown or the plant has no reference for it.
    """
    from ..reference import Reference, paper_reference, paper_reference_problem

    plant = design.plant
    if isinstance(scenario, Reference):
        return scenario
    if scenario == "tracking":
        problem = paper_reference_problem(plant)
        if problem is not None:
            raise ValueError(problem)
        return paper_reference(plant, n_steps, design.N)
    if scenario == "regulation":
        return Reference.constant(plant.x_e, plant.u_e)
    raise ValueError(f"scenario must be one of {SCENARIOS} or a Reference, got {scenario!r}")


def make_estimator(name: str | None, plant: Any):
    """A fresh estimator named in :data:`ESTIMATORS` for ``plant`` (None: no estimator).

    Parameters
    ----------
    name : str or None
        A key of :data:`ESTIMATORS`.
    plant : Plant
        The plant.

    Returns
    -------
    EstimatorBase or None

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`ESTIMATORS`.
    """
    from ..estimator import ConcurrentLearningEstimator, GradientEstimator, RLSEstimator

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

    Parameters
    ----------
    payload : tuple of str
        From :func:`design_payload`.
    config : dict
        The campaign's settings (``n_steps``, ``scenario``, estimator, noise, ...).
    index : int
        The run's index.
    seed_seq : numpy.random.SeedSequence
        The run's seed.
    theta_sampler : callable, optional
        ``theta_sampler(rng, plant) -> θ`` (default :func:`uniform_theta`).
    scenario : str or Reference, optional
        Overrides ``config["scenario"]``.
    trajectory : bool
        Return the trajectory as well.

    Returns
    -------
    record : dict
        The run's JSON-compatible record.
    trajectory : dict or None
        Its states and inputs (None unless asked for).
    """
    from ..mpc import LBNMPC, GuaranteeLostWarning
    from ..simulation import adversarial_disturbance, simulate

    with _RUN_LOCK:
        t_wall, t_cpu = time.perf_counter(), time.process_time()
        d = get_design(payload)
        plant = d.plant
        nx, T = plant.nx, int(config["n_steps"])
        rng = np.random.default_rng(seed_seq)
        sampler = uniform_theta if theta_sampler is None else theta_sampler
        theta = np.asarray(sampler(rng, plant), float).reshape(plant.ntheta)
        ref = reference_for(d, config["scenario"] if scenario is None else scenario, T)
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
        est = make_estimator(config["estimator"], plant)
        ctrl = LBNMPC(d, estimator=est, variant=config["variant"], solver=config["solver"],
                      reference=ref, **config["controller_options"])
        true_plant = plant.replace(theta_true=theta)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuaranteeLostWarning)
            r = simulate(ctrl, x0, T, plant=true_plant, disturbance=dist,
                         noise_std=float(config["noise_std"]), seed=noise_seed,
                         integrator=config["integrator"], label=f"run {index}")
        m = r.metrics()
        timing = {k: m.pop(k) for k in list(m) if k.startswith(("solve_time", "loop_time"))}
        m.pop("label", None)
        timing["wall_s"] = time.perf_counter() - t_wall
        timing["cpu_s"] = time.process_time() - t_cpu
        timing["pid"] = os.getpid()
        rec = {
            "index": int(index),
            "seed": seed_json(seed_seq),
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


def run_safe(payload: tuple[str, str], config: dict[str, Any], index: int,
              seed_seq: np.random.SeedSequence,
              theta_sampler: Callable[[np.random.Generator, Any], Any] | None = None,
              scenario: Any = None, trajectory: bool = True
              ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """:func:`run_one`, with an exception turned into a failed record (see the module).

    ``KeyboardInterrupt`` and ``SystemExit`` are not caught, nor an exception caused by
    a ``KeyboardInterrupt`` (:func:`interrupted_by`; re-raised as one).

    Parameters
    ----------
    payload, config, index, seed_seq, theta_sampler, scenario, trajectory
        As in :func:`run_one`.

    Returns
    -------
    record : dict
        The run's record (a failed one if it raised).
    trajectory : dict or None

    Raises
    ------
    KeyboardInterrupt
        When the run's exception was a Ctrl-C in disguise (:func:`interrupted_by`).
    """
    t0 = time.perf_counter()
    try:
        return run_one(payload, config, index, seed_seq, theta_sampler, scenario, trajectory)
    except Exception as exc:  # noqa: BLE001 - any error of one run is that run's failure
        if interrupted_by(exc):  # Ctrl-C inside CasADi: not this run's failure
            raise KeyboardInterrupt from exc
        return failure_record(index, seed_seq, config, exc, time.perf_counter() - t0), None


def interrupted_by(exc: BaseException) -> bool:
    """Is ``exc`` a Ctrl-C in disguise? CasADi turns a ``KeyboardInterrupt`` raised in
    its callbacks (or a SIGINT during IPOPT) into a ``SystemError`` (or a
    ``RuntimeError``) whose cause or context is the ``KeyboardInterrupt``.

    Parameters
    ----------
    exc : BaseException
        What a run raised.

    Returns
    -------
    bool
    """
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
