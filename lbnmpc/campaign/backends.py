"""Where the runs are computed: the calling process, joblib's loky pool or Dask.

Each backend is an iterator of ``(record, trajectory)`` outcomes over the tasks
``(index, SeedSequence)``; :func:`iterate` picks one. Closing the iterator early (Ctrl-C,
a failed write) stops its workers.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import Future
from typing import Any

import numpy as np

from ..design import Design
from .errors import BackendUnavailableError
from .records import failure_record
from .worker import run_safe

__all__ = ["BACKENDS", "check_backend", "iterate"]

BACKENDS = ("sequential", "loky", "dask")
#: What each parallel backend needs installed, and how to get it.
_BACKEND_NEEDS = {"loky": ("joblib", "joblib", "pip install joblib"),
                  "dask": ("dask.distributed", "dask[distributed]",
                           "pip install 'dask[distributed]'")}

Task = tuple[int, np.random.SeedSequence]
Outcome = tuple[dict[str, Any], dict[str, Any] | None]


def _iter_sequential(payload, config, tasks, sampler, scenario) -> Iterator[Outcome]:
    for i, ss in tasks:
        yield run_safe(payload, config, i, ss, sampler, scenario)


#: Thread pools limited in loky's workers, as joblib does (cpu_count // n_jobs each).
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS",
                "NUMEXPR_NUM_THREADS")


def _worker_ignores_sigint() -> None:
    """loky worker initializer: Ctrl-C (SIGINT to the process group) is the parent's to
    handle — it saves the finished runs and kills the workers. A worker interrupted
    between two tasks would otherwise print a traceback from multiprocessing's bootstrap
    (seen in 1 of 4 CI runs of test_sigint_to_a_loky_campaign)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _loky_executor(n_jobs: int) -> Any:
    """joblib's reusable loky pool (a new one if the previous one broke)."""
    from joblib.externals.loky import cpu_count, get_reusable_executor

    default = str(max(cpu_count() // n_jobs, 1))
    env = {v: os.environ.get(v, default) for v in _THREAD_VARS}
    if "ENABLE_IPC" not in os.environ:
        env["ENABLE_IPC"] = "1"
    return get_reusable_executor(max_workers=n_jobs, timeout=300, env=env,
                                 initializer=_worker_ignores_sigint)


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
    return failure_record(task[0], task[1], config, exc), None  # e.g. a pickling error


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
            fut = ex.submit(run_safe, payload, config, task[0], task[1], sampler, scenario)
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
                    out = failure_record(task[0], task[1], config, fut.exception()), None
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
        futs = {client.submit(run_safe, pf, config, i, ss, sampler, scenario, pure=False):
                (i, ss) for i, ss in tasks}
        try:
            for fut in as_completed(list(futs)):
                i, ss = futs[fut]
                try:
                    out = fut.result()
                except KeyboardInterrupt:
                    raise
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost, cancelled...
                    out = failure_record(i, ss, config, exc), None
                yield out
        finally:
            for f in futs:
                f.cancel()
    finally:
        for obj in own:
            obj.close()




def check_backend(backend: str, sampler: Any, scenario: Any) -> None:
    """The backend's package importable, and what it ships to workers picklable.

    Parameters
    ----------
    backend : str
        The backend's name.
    sampler, scenario : object
        What is shipped to the workers.

    Raises
    ------
    BackendUnavailableError
        If the backend's package is missing.
    """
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


def iterate(backend: str, payload: tuple[str, str], config: dict[str, Any],
            tasks: list[Task], sampler: Any, scenario: Any, n_jobs: int = 1,
            scheduler: Any = None) -> Iterator[Outcome]:
    """The outcomes of ``tasks`` computed on ``backend``, in the order they finish.

    Parameters
    ----------
    backend : {"sequential", "loky", "dask"}
    payload : tuple of str
        The design's payload (see :func:`~lbnmpc.campaign.worker.design_payload`).
    config : dict
        The campaign's settings, passed to every run.
    tasks : list of (int, SeedSequence)
        The runs to compute.
    sampler, scenario
        ``theta_sampler`` and the Reference object (or None), shipped to the workers.
    n_jobs : int
        Worker processes (loky; a local Dask cluster).
    scheduler : optional
        Dask scheduler address, Client or cluster.

    Returns
    -------
    iterator of (dict, dict or None)
        ``(record, trajectory)`` per run; a failed run's record has ``"failed": true``.
        Close it to stop the workers early.

    Raises
    ------
    ValueError
        If ``backend`` is not one of :data:`BACKENDS`.
    """
    if backend == "sequential" or not tasks:
        return _iter_sequential(payload, config, tasks, sampler, scenario)
    if backend == "loky":
        return _iter_loky(payload, config, tasks, sampler, scenario, n_jobs)
    if backend == "dask":
        return _iter_dask(payload, config, tasks, sampler, scenario, n_jobs, scheduler)
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
