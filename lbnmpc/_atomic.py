"""Atomic file output and early checks of output paths.

Every file the command line and :func:`lbnmpc.reproduce.reproduce` write goes through
here: the bytes are written to a temporary file in the destination's folder and moved
onto the destination with :func:`os.replace`, so a reader (or a crash, a full disk, a
Ctrl-C) never sees a half-written file under the final name. Output paths are checked
by :func:`check_output_dir` and :func:`check_output_file` *before* long work starts.
"""

from __future__ import annotations

import errno
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

__all__ = ["OutputPathError", "atomic_dir", "atomic_path", "check_output_dir",
           "check_output_file", "write_bytes", "write_text"]


class OutputPathError(OSError):
    """An output path that cannot be written (exists as the wrong kind, no permission).

    A subclass of :class:`OSError` whose message names the path and, when given, the
    command-line option it came from.
    """


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path for ``path``; on success move what was written onto it.

    Parameters
    ----------
    path : str or path-like
        The destination. Its folder must exist.

    Yields
    ------
    Path
        ``<folder>/.lbnmpc-<random>.tmp/<name of path>``: the same name (so writers that
        pick the format from the suffix, such as ``Figure.savefig``, behave the same)
        in a fresh hidden folder next to the destination, on the same file system. The
        caller creates the file there.

    Notes
    -----
    When the body raises (or is interrupted), the temporary folder is removed and
    ``path`` is left as it was. A body that creates no file leaves ``path`` untouched.
    """
    dest = Path(path)
    tmpdir = dest.parent / f".lbnmpc-{secrets.token_hex(6)}.tmp"
    tmpdir.mkdir()
    tmp = tmpdir / dest.name
    try:
        yield tmp
        if tmp.exists():
            os.replace(tmp, dest)
    finally:
        with suppress(OSError):
            tmp.unlink()
        with suppress(OSError):
            tmpdir.rmdir()


@contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder for the folder ``path``; on success move its files there.

    Parameters
    ----------
    path : str or path-like
        The destination folder; it may exist (files of the same names are replaced,
        others are kept) or not (its parent must then exist, or is created).

    Yields
    ------
    Path
        ``<parent>/.lbnmpc-<random>.tmp``, a fresh hidden folder next to ``path`` on the
        same file system. The caller writes its files there.

    Notes
    -----
    When the body raises (or is interrupted: Ctrl-C), the temporary folder is removed
    and ``path`` is left as it was — no mix of new and old files. On success a missing
    ``path`` is the temporary folder renamed (one atomic step); an existing one gets
    each entry moved in with :func:`os.replace` (a sub-folder of the same name is
    replaced whole), in sorted order.
    """
    import shutil

    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = dest.parent / f".lbnmpc-{secrets.token_hex(6)}.tmp"
    tmpdir.mkdir()
    try:
        yield tmpdir
        if not dest.exists():
            os.replace(tmpdir, dest)
            return
        for entry in sorted(tmpdir.iterdir()):
            target = dest / entry.name
            if entry.is_dir() and target.is_dir():
                old = dest / f".lbnmpc-{secrets.token_hex(6)}.old"
                os.replace(target, old)
                os.replace(entry, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(entry, target)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`, with an fsync).

    Parameters
    ----------
    path : str or path-like
        The destination; its folder must exist.
    data : bytes

    Returns
    -------
    Path
        ``path``.
    """
    dest = Path(path)
    if dest.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(dest))
    with atomic_path(dest) as tmp:
        # os.open with 0o666 lets the umask decide the permissions, as open() would.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return dest


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`write_bytes`."""
    return write_bytes(path, text.encode("utf-8"))


def _label(path: Path, option: str | None) -> str:
    return f"{option} {path}" if option else str(path)


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(folder: Path, label: str) -> None:
    """Create and remove a file in ``folder``: the only reliable test of writability
    (``os.access`` is wrong for root, ACLs and read-only mounts)."""
    probe = folder / f".lbnmpc-write-test-{secrets.token_hex(6)}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise OutputPathError(f"{label}: cannot write in {folder} "
                              f"({exc.strerror or exc})") from exc
    os.close(fd)
    with suppress(OSError):
        os.unlink(probe)


def check_output_dir(path: str | os.PathLike, option: str | None = None) -> Path:
    """Check, without creating anything, that ``path`` can become an output folder.

    Parameters
    ----------
    path : str or path-like
        The folder; it may not exist yet (then its nearest existing ancestor must be a
        writable folder).
    option : str, optional
        The command-line option the path came from (``"--out"``), named by the error.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputPathError
        When ``path`` exists and is not a folder, an ancestor is a file, or the folder
        (or the ancestor it would be created in) is not writable.
    """
    p = Path(path)
    label = _label(p, option)
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{label}: exists and is not a folder; give a folder (it is "
                              f"created if missing)")
    _check_parent(p, label)
    return p


def _check_parent(p: Path, label: str) -> None:
    """The nearest existing ancestor of ``p`` (or ``p``) is a writable folder."""
    anc = _nearest_existing(p)
    if not anc.is_dir():
        raise OutputPathError(f"{label}: cannot be created, {anc} is a file")
    _probe(anc, label)


def check_output_file(path: str | os.PathLike, option: str | None = None) -> Path:
    """Check, without creating anything, that a file can be written at ``path``.

    Parameters
    ----------
    path : str or path-like
        The file; it may exist (it is replaced) but must not be a folder.
    option : str, optional
        The command-line option the path came from (``"-o"``), named by the error.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputPathError
        When ``path`` is a folder or its folder cannot be created or written.
    """
    p = Path(path)
    label = _label(p, option)
    if p.is_dir():
        raise OutputPathError(f"{label}: is an existing folder; give a file name (e.g. "
                              f"{p / 'design.lbn'})")
    _check_parent(p.parent, label)
    return p
