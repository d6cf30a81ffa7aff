"""Resource checks made before the resources are spent: memory, disk space, workers.

Every estimate here is an upper-end guess of what a computation will use, calibrated
on measured peaks (see the constants' comments); a check refuses only when the estimate
exceeds what the machine has available *now* (``MemAvailable`` of ``/proc/meminfo``,
the free space of the output's file system), so a refusal names the number, the input
that drives it and how to reduce it. Where the machine cannot be asked (no
``/proc/meminfo`` and no ``os.sysconf``), nothing is refused.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = ["ResourceError", "available_memory", "campaign_disk_estimate",
           "campaign_memory_estimate", "check_design_memory", "check_disk", "check_memory",
           "controller_memory_estimate", "design_memory_estimate", "format_bytes",
           "free_disk", "sample_memory_estimate", "worker_count"]

#: Bytes of one run's line in ``runs.jsonl``: a fixed part (keys, seed, timing) plus
#: about 24 bytes per number of its per-dimension entries (measured: 1052 bytes for the
#: pendulum, nx = 2, nu = 1, one θ; ~1200 for the manipulator).
RECORD_FIXED_BYTES = 600
RECORD_BYTES_PER_NUMBER = 24
#: A run record held in memory as Python objects is ~4.4x its JSON line (measured with
#: tracemalloc); saving adds the joined text, and every run has a SeedSequence child.
RECORD_MEMORY_FACTOR = 6
RUN_OVERHEAD_BYTES = 1024
#: The report's figures and summary files (a few PNGs): a generous constant.
REPORT_BYTES = 2 * 2 ** 20
#: Sampled checks hold a few float64 arrays of (x, u, θ) per sample at once (measured
#: on the manipulator: +450 MB for design.verify_samples = 10⁶, +175 MB for
#: design.W_samples = 10⁶; the estimate gives 480 MB for both).
SAMPLE_COPIES = 5


class ResourceError(ValueError):
    """A computation would need more memory or disk space than is available.

    A ``ValueError`` (the input asked for too much): the message names the estimate,
    what is available, the input that drives it and how to reduce it.
    """


def format_bytes(n: float) -> str:
    """``n`` bytes as ``"1.5 GB"`` (powers of 1024, one decimal).

    Parameters
    ----------
    n : float
        Bytes.

    Returns
    -------
    str
    """
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1024 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PB"  # pragma: no cover


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation without swapping, or None.

    ``MemAvailable`` of ``/proc/meminfo`` (Linux); else the free physical pages of
    ``os.sysconf``; None when neither can be read.

    Returns
    -------
    int or None
        Bytes, None when the system cannot say.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def free_disk(path: str | os.PathLike) -> int | None:
    """Free bytes on the file system ``path`` is (or would be created) on, or None.

    Parameters
    ----------
    path : str or os.PathLike
        A path (it need not exist yet).

    Returns
    -------
    int or None
        Bytes, None when the file system cannot say.
    """
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return int(shutil.disk_usage(p).free)
    except OSError:
        return None


def check_memory(need: float, what: str, fix: str) -> None:
    """Refuse (before allocating) when ``need`` bytes exceed the available memory.

    Parameters
    ----------
    need : float
        The estimate, in bytes.
    what : str
        What needs it and which inputs drive it (``"the design with design.N = 1000,
        nx = 24"``).
    fix : str
        How to reduce it, named in the message.

    Raises
    ------
    ResourceError
        When the estimate exceeds :func:`available_memory`.
    """
    avail = available_memory()
    if avail is not None and need > avail:
        raise ResourceError(f"{what} needs about {format_bytes(need)} of memory (estimate), "
                            f"but only {format_bytes(avail)} is available; {fix}")


def check_disk(need: float, path: str | os.PathLike, what: str, fix: str) -> None:
    """Refuse when ``need`` bytes exceed the free space of ``path``'s file system.

    Parameters
    ----------
    need : float
        Bytes to be written.
    path : str or os.PathLike
        Where.
    what, fix : str
        What needs the space and how to need less, for the message.

    Raises
    ------
    ResourceError
        When the estimate exceeds :func:`free_disk` of ``path``.
    """
    free = free_disk(path)
    if free is not None and need > free:
        raise ResourceError(f"{what} writes about {format_bytes(need)} to {path} (estimate), "
                            f"but its file system has only {format_bytes(free)} free; {fix}")


def sample_memory_estimate(n_samples: int, nx: int, nu: int, ntheta: int) -> float:
    """Bytes of a sampled check over ``n_samples`` points of (x, u, θ).

    Parameters
    ----------
    n_samples : int
        Sampled points.
    nx, nu, ntheta : int
        The plant's dimensions.

    Returns
    -------
    float
        Bytes.
    """
    return float(n_samples) * 8 * (2 * nx + nu + ntheta) * SAMPLE_COPIES


def design_memory_estimate(N: int, nx: int, nu: int) -> float:
    """Bytes the offline design of horizon ``N`` adds beyond the sampled checks.

    The tube sets, tightened constraints and their certificates of every stage, each
    growing with the stage: ``O(N² (nx + nu)²)``, plus ~20 MB at any size; calibrated
    on the chain of pendula, see ``DESIGN_BYTES_PER_STAGE``.

    Parameters
    ----------
    N : int
        The horizon.
    nx, nu : int
        The plant's dimensions.

    Returns
    -------
    float
        Bytes.
    """
    return 2.0e7 + DESIGN_BYTES_PER_STAGE * N ** 2 * (nx + nu) ** 2


def check_design_memory(N: int, nx: int, nu: int, ntheta: int, samples: dict[str, int],
                        horizon_key: str = "N") -> None:
    """Refuse a design whose sampled checks or per-stage data would not fit in memory.

    Parameters
    ----------
    N, nx, nu, ntheta : int
        The horizon and the plant's dimensions.
    samples : dict
        The sample counts of the sampled checks by the name the user gave them
        (``{"design.verify_samples": 20000, ...}``), named by the error.
    horizon_key : str
        The name of ``N`` for the error (``"design.N"``).

    Raises
    ------
    ResourceError
        Naming the key, the estimate and the available memory.
    """
    for key, n in samples.items():
        check_memory(sample_memory_estimate(n, nx, nu, ntheta),
                     f"{key} = {n} (nx = {nx}, nu = {nu})", f"lower {key}")
    check_memory(design_memory_estimate(N, nx, nu),
                 f"the design with {horizon_key} = {N} at nx = {nx}, nu = {nu}",
                 f"lower {horizon_key} (or use a smaller plant)")


def controller_memory_estimate(N: int, nx: int, nu: int) -> float:
    """Bytes of building the controller's NLP and its solvers for horizon ``N``.

    The condensed symbolic problem has ``O(N² nx (nx + nu))`` expression nodes (the
    states of every stage depend on every earlier input); calibrated on the chain of
    pendula, see ``CONTROLLER_BYTES_PER_NODE``.

    Parameters
    ----------
    N : int
        The horizon.
    nx, nu : int
        The plant's dimensions.

    Returns
    -------
    float
        Bytes.
    """
    return 1.0e7 + CONTROLLER_BYTES_PER_NODE * N ** 2 * nx * (nx + nu)


#: Bytes per N² (nx + nu)² of the design (peak RSS of the chain of pendula: 29-38 B at
#: nx = 4..24, N = 40, 80; N 40 -> 80 at nx = 24 took 60 -> 263 MB, the N² growth).
DESIGN_BYTES_PER_STAGE = 40.0
#: Bytes per N² nx (nx + nu) of building the controller (peak RSS of the chain of
#: pendula: 423-447 B at nx = 4, 8 and N = 40, 80; the N² growth measured).
CONTROLLER_BYTES_PER_NODE = 500.0


def campaign_record_bytes(nx: int, nu: int, ntheta: int) -> int:
    """Bytes of one run's line in ``runs.jsonl``."""
    numbers = 4 * nx + 2 * nu + 3 * ntheta
    return RECORD_FIXED_BYTES + RECORD_BYTES_PER_NUMBER * numbers


def campaign_disk_estimate(n_runs: int, n_steps: int, nx: int, nu: int,
                           ntheta: int) -> float:
    """Bytes a campaign writes: ``runs.jsonl`` twice (the final rewrite goes to a
    temporary file first), the worst run's trajectory and the report.

    Parameters
    ----------
    n_runs, n_steps : int
        Runs and samples per run.
    nx, nu, ntheta : int
        The plant's dimensions.

    Returns
    -------
    float
        Bytes.
    """
    traj = 8.0 * (n_steps + 1) * (3 * nx + 2 * nu + ntheta + 3)
    return 2.0 * n_runs * campaign_record_bytes(nx, nu, ntheta) + traj + REPORT_BYTES


def campaign_memory_estimate(n_runs: int, nx: int, nu: int, ntheta: int) -> float:
    """Bytes the calling process of a campaign holds for ``n_runs`` records.

    Parameters
    ----------
    n_runs : int
        Runs.
    nx, nu, ntheta : int
        The plant's dimensions.

    Returns
    -------
    float
        Bytes.
    """
    per_run = RECORD_MEMORY_FACTOR * campaign_record_bytes(nx, nu, ntheta)
    return float(n_runs) * (per_run + RUN_OVERHEAD_BYTES)


def worker_count(n_jobs: int, n_tasks: int) -> int:
    """Worker processes worth starting: ``min(n_jobs, n_tasks, CPUs)``, at least 1.

    ``n_jobs = -1`` means one per CPU. The CPUs are those this process may run on
    (``os.sched_getaffinity``), else ``os.cpu_count()``.

    Parameters
    ----------
    n_jobs : int
        Workers asked for (``-1``: all CPUs).
    n_tasks : int
        Tasks to run.

    Returns
    -------
    int
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    jobs = cpus if n_jobs == -1 else n_jobs
    return max(1, min(jobs, n_tasks, cpus))
