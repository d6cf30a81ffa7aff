"""What can go wrong in a campaign: its exceptions and warnings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["BackendUnavailableError", "CampaignInterrupted", "CampaignLockedError",
           "CampaignWriteError", "FailedRunsWarning", "StaleLockWarning"]


class BackendUnavailableError(ImportError, ValueError):
    """The requested backend's package is not installed.

    An ``ImportError`` (what is missing) and a ``ValueError`` (a bad option: choose
    another backend). ``backend`` names the backend, ``name`` the missing module.

    Parameters
    ----------
    backend : str
        The backend asked for.
    module : str
        The missing module (``name`` of the ImportError).
    extra : str
        The package extra that provides it.
    install : str
        The command that installs it.
    """

    def __init__(self, backend: str, module: str, extra: str, install: str) -> None:
        super().__init__(f"backend {backend!r} needs {extra}: {install} (or use "
                         f"backend='sequential')", name=module)
        self.backend = backend


class CampaignLockedError(RuntimeError):
    """Another campaign holds ``out_dir``'s lock file.

    Parameters
    ----------
    info : dict or None
        What the lock file says (``pid``, ``host``, ``started``), None if unreadable.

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

    Parameters
    ----------
    cause : OSError
        The failed write's error (its ``errno`` and ``strerror`` are taken over).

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
