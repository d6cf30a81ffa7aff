"""A campaign's folder: ``runs.jsonl`` (appended run by run, read back to resume),
``campaign.json`` and the ``.lock`` that keeps a second campaign out."""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
import warnings
from pathlib import Path
from typing import Any

from .._atomic import write_text
from .errors import CampaignLockedError, CampaignWriteError, StaleLockWarning
from .records import is_failed

__all__ = ["LOCK_FILE", "META_FILE", "RUNS_FILE", "CampaignLock", "RunStore",
           "append_record", "prepare_out_dir", "read_runs", "saved_runs"]

#: The runs, one JSON record a line.
RUNS_FILE = "runs.jsonl"
#: The campaign's seed, design hash and settings.
META_FILE = "campaign.json"
#: The lock file of a running campaign.
LOCK_FILE = ".lock"


def read_runs(path: Path) -> dict[int, dict[str, Any]]:
    """Records of ``runs.jsonl`` by index: the first successful line of an index, else its
    last failed one; cut or unreadable lines are skipped.

    Parameters
    ----------
    path : Path
        ``runs.jsonl``.

    Returns
    -------
    dict
    """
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
            if i not in out or is_failed(out[i]):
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
    runs = read_runs(Path(out_dir) / RUNS_FILE)
    return sum((n_runs is None or i < n_runs) and not is_failed(r) for i, r in runs.items())


def append_record(fh: Any, line: str) -> None:
    """Append one line to ``runs.jsonl`` and push it to the disk (the write under test).

    Parameters
    ----------
    fh : file
        ``runs.jsonl`` opened for appending.
    line : str
        One JSON line.
    """
    fh.write(line)
    fh.flush()
    os.fsync(fh.fileno())


def _end_cut_line(path: Path) -> None:
    """A kill (or a full disk) can leave a partial last line: end it, so the next append
    starts clean (the cut line is then skipped by :func:`read_runs`)."""
    if not path.exists():
        return
    with open(path, "rb+") as fh:
        fh.seek(0, os.SEEK_END)
        if fh.tell() > 0:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                fh.write(b"\n")


def prepare_out_dir(out: Path, meta: dict[str, Any]
                     ) -> tuple[dict[int, dict[str, Any]], bool]:
    """``(records already saved, campaign.json to be written?)``; called under the lock.

    A folder holding another campaign's ``campaign.json`` is refused, unless none of its
    runs succeeded (nothing to lose): it is then free, its failed lines are discarded.

    Parameters
    ----------
    out : Path
        The campaign's folder.
    meta : dict
        The campaign's description.

    Returns
    -------
    records : dict
        Saved records by index.
    write_meta : bool
        Whether ``campaign.json`` is to be written.

    Raises
    ------
    ValueError
        If ``out`` holds the runs of a different campaign.
    """
    meta = json.loads(json.dumps(meta))  # compare JSON forms (tuples → lists)
    mpath, runs = out / META_FILE, out / RUNS_FILE
    try:
        old = json.loads(mpath.read_text()) if mpath.exists() else None
    except (OSError, json.JSONDecodeError):
        old = {}
    saved = read_runs(runs)
    if old is None:
        write_meta = True
    else:
        diff = [k for k in ("seed", "design_sha256", "config") if old.get(k) != meta.get(k)]
        write_meta = bool(diff)
        if diff and any(not is_failed(r) for r in saved.values()):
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


class RunStore:
    """Appends records to ``out/runs.jsonl``; writes ``campaign.json`` with the first one.

    Parameters
    ----------
    out : Path
        The campaign's folder.
    meta : dict
        The campaign's description (``campaign.json``).
    write_meta : bool
        Whether ``campaign.json`` is still to be written.
    n_runs : int
        Runs of the campaign.
    """

    def __init__(self, out: Path, meta: dict[str, Any], write_meta: bool, n_runs: int) -> None:
        self.out, self.path, self.n_runs = out, out / RUNS_FILE, n_runs
        self.meta = meta if write_meta else None
        self.fh: Any = None

    def count(self) -> tuple[int, int]:
        """``(successful, failed)`` runs of this campaign on disk (read back: exact even
        when a Ctrl-C or a failed write came in the middle of an append).

        Returns
        -------
        successful, failed : int
        """
        saved = [r for i, r in read_runs(self.path).items() if i < self.n_runs]
        n_failed = sum(is_failed(r) for r in saved)
        return len(saved) - n_failed, n_failed

    def append(self, rec: dict[str, Any]) -> None:
        """Append ``rec`` as one line (``campaign.json`` first, with the first record).

        Parameters
        ----------
        rec : dict
            A run record.

        Raises
        ------
        CampaignWriteError
            The write failed; the store is closed.
        """
        target = self.path
        try:
            if self.meta is not None:
                target = self.out / META_FILE
                write_text(target, json.dumps(self.meta, indent=2))
                self.meta, target = None, self.path
            if self.fh is None:
                self.fh = open(self.path, "a", encoding="utf-8")
            append_record(self.fh, json.dumps(rec) + "\n")
        except OSError as exc:
            self.close()
            raise CampaignWriteError(self.out, target, self.count()[0], exc) from exc

    def close(self) -> None:
        """Close ``runs.jsonl`` (idempotent; a failed flush leaves a cut line, skipped on read)."""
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


class CampaignLock:
    """``out/.lock``: created with O_EXCL, removed by ``release()`` if still ours.

    Parameters
    ----------
    out : Path
        The campaign's folder.
    """

    def __init__(self, out: Path) -> None:
        self.out, self.path = out, out / LOCK_FILE
        self.token = uuid.uuid4().hex
        self.held = False

    def acquire(self) -> None:
        """Take the lock, or take over a stale one (:class:`StaleLockWarning`).

        Raises
        ------
        CampaignLockedError
            A live process (or one on another host) holds it.
        """
        takeover = self.path.with_name(LOCK_FILE + ".takeover")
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
        """Remove the lock file if this object holds it and it is still ours."""
        if not self.held:
            return
        self.held = False
        info = _read_lock(self.path)
        if info is not None and info.get("token") == self.token:
            self.path.unlink(missing_ok=True)
