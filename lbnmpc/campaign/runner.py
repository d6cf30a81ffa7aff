"""The :func:`campaign` entry: checks every option, then runs the tasks on a backend into
the store, and reports (see the package's notes)."""

from __future__ import annotations

import hashlib
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._json import to_jsonable
from ..design import Design
from ..resources import (
    campaign_disk_estimate,
    campaign_memory_estimate,
    check_disk,
    check_memory,
    controller_memory_estimate,
    worker_count,
)
from .backends import BACKENDS, Task, check_backend, iterate
from .errors import CampaignInterrupted, CampaignWriteError, FailedRunsWarning
from .records import is_failed
from .report import CampaignResult, summarize
from .store import RUNS_FILE, CampaignLock, RunStore, prepare_out_dir
from .worker import (
    DISTURBANCES,
    ESTIMATORS,
    INTEGRATORS,
    SCENARIOS,
    design_payload,
    get_design,
    make_estimator,
    reference_for,
    run_one,
)

__all__ = ["campaign"]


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
    from ..mpc import LBNMPC, GuaranteeLostWarning
    from ..simulation import adversarial_disturbance

    plant = d.plant
    name = scenario if isinstance(scenario, str) else "a Reference"
    try:
        ref = reference_for(d, scenario, n_steps)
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
        est = make_estimator(estimator, plant)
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



def _check_resources(d: Design, n_runs: int, n_steps: int, n_workers: int,
                     out: Path | None) -> None:
    """Disk space for the output and memory for the records and the workers'
    controllers, estimated before anything starts (:mod:`lbnmpc.resources`)."""
    p = d.plant
    what = f"n_runs = {n_runs} (n_steps = {n_steps}, nx = {p.nx}, nu = {p.nu})"
    if out is not None:
        check_disk(campaign_disk_estimate(n_runs, n_steps, p.nx, p.nu, p.ntheta), out,
                   f"a campaign of {what}", "lower n_runs, free space or use another "
                   "out_dir")
    need = (campaign_memory_estimate(n_runs, p.nx, p.nu, p.ntheta)
            + n_workers * controller_memory_estimate(d.N, p.nx, p.nu))
    check_memory(need, f"a campaign of {what} on {n_workers} workers, each building the "
                 f"controller of N = {d.N}", "lower n_runs (or split the campaign), n_jobs "
                 "or use a design with a smaller N")


# --------------------------------------------------------------------------- campaign
def campaign(design: Design | dict | str | os.PathLike, n_runs: int, seed: int = 0, *,
             variant: str = "lbnmpc", solver: str = "auto", n_steps: int = 300,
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
        Controller solver (default ``"auto"``, as :class:`~lbnmpc.LBNMPC`; see
        :data:`lbnmpc.mpc.SOLVERS`).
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
        Worker processes (loky; and a local Dask cluster when ``scheduler`` is None),
        capped at ``min(n_jobs, n_runs, CPUs)`` (:func:`lbnmpc.resources.worker_count`;
        the summary's ``n_jobs`` is the number used); -1: one per CPU.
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
        reference for (``"tracking"``: see
        :func:`lbnmpc.reference.paper_reference_problem`), a controller that cannot be
        built with these settings, a ``theta_sampler`` a parallel backend cannot pickle;
        or an ``out_dir`` holding another campaign's saved runs.
    ResourceError
        A ``ValueError``: the estimated output does not fit in the free disk space of
        ``out_dir``, or the records and the workers' controllers not in the available
        memory (:mod:`lbnmpc.resources`); checked before anything starts.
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

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import design
    >>> from lbnmpc.design_options import VerifyOptions
    >>> from lbnmpc.plants import pendulum
    >>> d = design(pendulum(), np.eye(2), 0.1, 10, verification=VerifyOptions(verify=False))
    >>> from lbnmpc.campaign import campaign
    >>> r = campaign(d, 2, n_steps=5, scenario="regulation", backend="sequential", progress=False)
    >>> len(r.records), r.summary["state_violations"], r.summary["n_failed"]
    (2, 0, 0)
    """
    from ..mpc import SOLVERS, VARIANTS
    from ..reference import Reference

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

    payload, sha = design_payload(design)
    d = get_design(payload)
    spread = _check_spread(x0_spread, d.plant.nx)
    if backend != "sequential" and scheduler is None:  # local workers: no idle ones
        n_jobs = worker_count(n_jobs, max(n_runs, 1))
    _check_resources(d, n_runs, n_steps, 1 if backend == "sequential" else n_jobs, out)
    opts = dict({"soft": "terminal"} if controller_options is None else controller_options)
    _check_run_setup(d, scenario, n_steps, estimator, variant, solver, opts, disturbance,
                     integrator)
    scen_obj = None if isinstance(scenario, str) else scenario
    check_backend(backend, theta_sampler, scen_obj)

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

    lock: CampaignLock | None = None
    store: RunStore | None = None
    records: dict[int, dict[str, Any]] = {}
    beyond: list[dict[str, Any]] = []
    try:
        saved: dict[int, dict[str, Any]] = {}
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            lock = CampaignLock(out)
            lock.acquire()
            saved, write_meta = prepare_out_dir(out, meta)
            store = RunStore(out, meta, write_meta, n_runs)
            # Runs of an earlier, larger call are kept on disk (never dropped), but are
            # not part of this call's statistics.
            beyond = [saved[i] for i in sorted(saved) if i >= n_runs]
            saved = {i: r for i, r in saved.items() if i < n_runs}
        done = {i: r for i, r in saved.items() if not is_failed(r)}
        n_retried = len(saved) - len(done)
        tasks = [(i, children[i]) for i in range(n_runs) if i not in done]
        n_resumed = len(done)
        records.update(done)
        worst, wall = _run_tasks(tasks, records, store, payload, config, theta_sampler,
                                 scen_obj, backend, n_jobs, scheduler,
                                 progress and bool(tasks), n_runs, n_resumed)

        recs = [records[i] for i in sorted(records) if not is_failed(records[i])]
        failures = [records[i] for i in sorted(records) if is_failed(records[i])]
        summary = summarize(recs + failures)
        summary.update({"n_computed": len(tasks), "n_resumed": n_resumed,
                        "n_retried": n_retried, "wall_s": wall,
                        "runs_per_s": len(tasks) / wall if tasks and wall > 0 else math.nan,
                        "backend": backend, "n_jobs": n_jobs, "seed": seed,
                        "n_requested": n_runs, "n_beyond": len(beyond)})
        if recs:
            worst = _worst_trajectory(d, payload, config, summary["worst_state_run"], worst,
                                      children, theta_sampler, scen_obj)
        result = CampaignResult(records=recs, summary=summary, worst=worst, out_dir=out,
                                config=dict(config, seed=seed), failures=failures,
                                beyond=beyond)
        if out is not None:
            try:
                result.save(out)
            except OSError as exc:
                path = Path(exc.filename) if exc.filename else out
                n_saved = store.count()[0] if store is not None else 0
                raise CampaignWriteError(out, path, n_saved, exc) from exc
        if failures:
            f0 = failures[0]
            where = (f"saved as failed in {out / RUNS_FILE}; rerun the same call to retry them"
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


def _run_tasks(tasks: list[Task], records: dict[int, dict[str, Any]], store: RunStore | None,
               payload: tuple[str, str], config: dict[str, Any], sampler: Any, scen_obj: Any,
               backend: str, n_jobs: int, scheduler: Any, progress: bool, n_runs: int,
               n_resumed: int) -> tuple[dict[str, Any] | None, float]:
    """Compute ``tasks`` into ``records`` (and ``store``); ``(worst trajectory, wall)``."""
    it = iterate(backend, payload, config, tasks, sampler, scen_obj, n_jobs, scheduler)
    worst: dict[str, Any] | None = None
    n_failed = 0
    t0 = time.perf_counter()
    try:
        for n_done, (rec, traj) in enumerate(it, start=1):
            i = int(rec["index"])
            records[i] = rec
            if store is not None:
                store.append(rec)
            if is_failed(rec):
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
    plant = d.plant
    X, U = plant.X.interval_hull(), plant.U.interval_hull()
    # A plant without units (the README's Plant.from_continuous) has empty tuples: one
    # empty unit per state and input, so the arrays match the names.
    return dict(worst, X_lb=X.lb, X_ub=X.ub, U_lb=U.lb, U_ub=U.ub,
                state_names=np.array(plant.state_names),
                input_names=np.array(plant.input_names),
                state_units=np.array(plant.state_units or ("",) * plant.nx),
                input_units=np.array(plant.input_units or ("",) * plant.nu))


def _worse(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Is run ``a`` worse (smaller state margin; ties: smaller index) than ``b``?"""
    return (a["min_state_margin"], a["index"]) < (b["min_state_margin"], b["index"])
