"""What the command line does around a command: its stderr, its signals, its words.

* :class:`PlainProgress` / :func:`progress_for_logs`: ``\\r``-redrawn progress collapsed
  into plain lines when stderr is a log, not a terminal;
* :func:`one_line_warnings`: a warning is one line ``warning: ...`` (``note: ...`` for
  the stale-lock notice of a campaign folder), without Python's source line;
* :func:`raise_interrupt`: the SIGTERM handler of :func:`lbnmpc.cli.main`, which stops
  a command as Ctrl-C does (a campaign saves its runs);
* :func:`user_error`: the one-line message of a user error (None: an internal error,
  which keeps its traceback);
* :func:`factory_note`: the line that says which module a spec's ``factory`` imports,
  printed before the spec is loaded (a spec with a factory runs code);
* :func:`cli_words`: a library message in the command line's terms (``--runs``, not
  ``n_runs``); :func:`capped_jobs`: the local workers worth starting.
"""

from __future__ import annotations

import re
import signal
import sys
import time
import tomllib
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

from ._atomic import OutputPathError

__all__ = ["CLI_NAMES", "CLI_VALUES", "SIGNALS", "PlainProgress", "UsageError",
           "capped_jobs", "cli_words", "factory_note", "on_signal", "one_line_warnings",
           "progress_for_logs", "raise_interrupt", "raised_by_lbnmpc", "terminated",
           "user_error"]


# --------------------------------------------------------------------------- stderr
class PlainProgress:
    """A stand-in for a non-terminal stderr: ``\\r``-redrawn progress lines collapse.

    A terminal shows only the text after the last carriage return of a line; a log
    file keeps every redraw. This stream writes what a terminal would end up showing:
    each progress line once, when it is finished (its newline), plus — for a long
    stage — its current state at most every ``interval`` seconds.
    """

    def __init__(self, stream: TextIO, interval: float = 60.0) -> None:
        self._stream = stream
        self._line = ""
        self._interval = interval
        self._last = time.monotonic()

    def write(self, text: str) -> int:
        for part in re.split(r"(\r\n|\r|\n)", text):
            if part in ("\n", "\r\n"):
                self._stream.write(self._line + "\n")
                self._line = ""
            elif part == "\r":
                now = time.monotonic()
                if self._line.strip() and now - self._last >= self._interval:
                    self._stream.write(self._line + "\n")
                    self._last = now
                self._line = ""
            else:
                self._line += part
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def close_line(self) -> None:
        """Write a pending unfinished line (at the end of the command)."""
        if self._line:
            self._stream.write(self._line + "\n")
            self._line = ""
        self._stream.flush()

    def isatty(self) -> bool:
        return False

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


@contextmanager
def progress_for_logs() -> Iterator[None]:
    """On a non-terminal stderr, collapse ``\\r`` progress into plain lines."""
    original = sys.stderr
    if original is None or original.isatty():
        yield
        return
    plain = PlainProgress(original)
    sys.stderr = plain
    try:
        yield
    finally:
        sys.stderr = original
        plain.close_line()


#: The signals that stopped the command (filled by :func:`raise_interrupt`).
SIGNALS: list[int] = []


def raise_interrupt(signum: int, frame: Any) -> None:
    """SIGTERM handler: stop as Ctrl-C does (the campaign saves its runs), remembering
    the signal for the exit code."""
    SIGNALS.append(signum)
    raise KeyboardInterrupt


def on_signal(signum: int, handler: Callable[[int, Any], None]) -> Any:
    """Install ``handler``; the previous handler, or None where none can be installed
    (not the main thread)."""
    try:
        return signal.signal(signum, handler)
    except ValueError:
        return None


def terminated() -> bool:
    """Did SIGTERM (not Ctrl-C) stop the command?"""
    return signal.SIGTERM in SIGNALS


@contextmanager
def one_line_warnings() -> Iterator[None]:
    """Warnings as one line each on stderr, without Python's source line: ``note:`` for
    the stale-lock notice of a campaign folder, ``warning:`` for the others."""

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        kind = "note" if category.__name__ == "StaleLockWarning" else "warning"
        stream = file if file is not None else sys.stderr
        if stream is not None:
            stream.write(f"{kind}: {' '.join(str(message).split())}\n")

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield


def factory_note(spec_path: str | Path | None, stream: TextIO | None = None) -> str | None:
    """Say which module a spec's ``[plant] factory`` imports, before anything imports it.

    A spec that names its own plant runs that module's code when it is loaded (see
    docs/security.md); the line makes that visible in the terminal and in logs. Only
    the TOML text is read here: a spec that does not parse gets its one-line error from
    :func:`lbnmpc.spec.load_spec` afterwards.

    Parameters
    ----------
    spec_path : str, Path or None
        The spec file (None: no spec, no line).
    stream : text stream, optional
        Where the line goes (default ``sys.stderr``).

    Returns
    -------
    str or None
        The line written, or None when the spec names no factory.
    """
    if spec_path is None:
        return None
    try:
        data = tomllib.loads(Path(spec_path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    plant = data.get("plant")
    factory = plant.get("factory") if isinstance(plant, dict) else None
    if not isinstance(factory, str):
        return None
    module = factory.split(":", 1)[0].strip() or factory
    line = (f"note: importing {module} (plant.factory of {spec_path}): a spec with a "
            f"factory runs that module's code")
    out = stream if stream is not None else sys.stderr
    if out is not None:
        out.write(line + "\n")
        out.flush()
    return line


# --------------------------------------------------------------------------- errors
class UsageError(ValueError):
    """A user error found by the command line itself (exit code 2, one line)."""


_PACKAGE_DIR = Path(__file__).resolve().parent


def raised_by_lbnmpc(exc: BaseException) -> bool:
    """Was ``exc`` raised by lbnmpc's own code (an argument check), not by a library
    it calls (numpy's 'negative dimensions are not allowed' is a missing check: a bug)?"""
    tb = exc.__traceback__
    if tb is None:
        return False
    while tb.tb_next is not None:
        tb = tb.tb_next
    try:
        return Path(tb.tb_frame.f_code.co_filename).resolve().is_relative_to(_PACKAGE_DIR)
    except (OSError, ValueError):
        return False


def user_error(exc: BaseException, spec: Any = None) -> str | None:
    """The one-line message of a user error, or None for an internal error (``spec``:
    the spec file of the command, named by a spec error that does not name it)."""
    from .design import DesignFileError
    from .spec import SpecError

    if isinstance(exc, SpecError):
        msg = str(exc)
        if spec is not None and str(spec) not in msg:
            msg = f"spec {spec}: {msg}"
        return msg
    if isinstance(exc, UsageError | DesignFileError | OutputPathError):
        return str(exc)
    if isinstance(exc, OSError):  # the file system: missing, permissions, full disk, ...
        if exc.filename is not None:
            where = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 else "")
            return f"{where}: {exc.strerror or exc}"
        return exc.strerror if exc.errno is not None and exc.strerror else str(exc)
    if isinstance(exc, ValueError) and raised_by_lbnmpc(exc):
        return str(exc)
    return None


# --------------------------------------------------------------------------- words
#: The campaign library's argument names and values, as the command line spells them.
CLI_NAMES = {"n_runs": "--runs", "n_steps": "--steps", "n_jobs": "--jobs",
              "x0_spread": "--x0-spread", "variant": "--controller", "solver": "--solver",
              "scenario": "--scenario", "seed": "--seed", "out_dir": "--out"}
CLI_VALUES = {"regulation": "stabilize"}


def cli_words(msg: str) -> str:
    """A library message in the command line's terms: ``scenario='regulation'`` becomes
    ``--scenario stabilize``, ``n_runs = 5`` ``--runs 5``, ``out_dir`` ``--out``; advice
    that has no command-line form (``backend='sequential'``, passing a Reference) is
    dropped. A bare name is replaced only when it is an identifier (``n_runs``), not a
    word of the prose (``solver``)."""
    for api_only in (" (or use backend='sequential')", " or pass a lbnmpc.reference.Reference"):
        msg = msg.replace(api_only, "")
    names = "|".join(CLI_NAMES)

    def option(m: re.Match) -> str:
        value = m.group(2).strip("'\"")
        return f"{CLI_NAMES[m.group(1)]} {CLI_VALUES.get(value, value)}"

    msg = re.sub(rf"(?<![-\w])({names}) ?= ?('[^']*'|[^\s,;)]+)", option, msg)
    idents = "|".join(n for n in CLI_NAMES if "_" in n)
    return re.sub(rf"(?<![-\w])({idents})\b", lambda m: CLI_NAMES[m.group(1)], msg)


def capped_jobs(jobs: int, runs: int) -> int:
    """The local worker processes for ``--jobs``: at most one per run and per CPU (a note
    line on stderr when that is fewer than asked for)."""
    from .resources import worker_count

    n = worker_count(jobs, runs)
    if jobs != -1 and n < jobs:
        print(f"note: --jobs {jobs} capped to {n} worker processes (at most one per run, "
              f"--runs {runs}, and per CPU, {worker_count(-1, 1 << 30)})", file=sys.stderr)
    return n


def guarantee_line(r: Any, m: dict, exit_violated: int) -> str | None:
    """The one-line stderr warning of a run without the guarantee or with violations (of
    X, U or the plant's path constraints)."""
    n_bad, sv, iv = m["steps_without_guarantee"], m["state_violations"], m["input_violations"]
    pv = m.get("path_violations", 0)
    if not (n_bad or sv or iv or pv):
        return None
    parts = []
    if n_bad:
        k0 = m["first_step_without_guarantee"]
        why = r.guarantee_reasons[k0] if k0 < len(r.guarantee_reasons) else ""
        parts.append(f"no tube guarantee on {n_bad} of {m['steps']} steps (first at k = {k0}"
                     + (f": {why})" if why else ")"))
    if sv or iv or pv:
        parts.append(f"true state outside X at {sv} samples (smallest margin "
                     f"{m['min_state_margin']:.3g}), input outside U at {iv}"
                     + (f", a path constraint violated at {pv} (smallest margin "
                        f"{m['min_path_margin']:.3g})" if pv else "")
                     + f"; exit code {exit_violated}")
    else:
        parts.append("X and U were not violated" if "path_violations" not in m else
                     "X, U and the path constraints were not violated")
    return "warning: " + "; ".join(parts)
