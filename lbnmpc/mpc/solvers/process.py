"""Process-level helpers of the back-ends: C stdout silencing and single-threaded BLAS.

qpOASES prints from C++ (its banner, its error messages) and OpenBLAS runs threads that on
these small matrices only synchronize; both are process state, so they live here, apart
from the solvers.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
from collections.abc import Iterator
from typing import Any


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Silence output written by C/C++ code to the process's stdout (fd 1).

    qpOASES prints its licence banner whenever a solver memory is created (a build, a
    reset, a QP solver renewed after a failure); CasADi sends it through Python's
    ``sys.stdout``, which is redirected as well.

    C++ writes to file descriptor 1 whatever ``sys.stdout`` is (under ipykernel it is a
    stream on another descriptor, under pytest a capture), so fd 1 itself is redirected.
    The C library's own stdout buffer is flushed on the way in and out: when fd 1 is a
    file or a pipe, C buffers fully, and text written while silenced would otherwise
    reach the real stdout at the next flush (a banner showed up in captured output so).

    Returns
    -------
    contextlib.AbstractContextManager
        Silences fd 1 while the ``with`` block runs.
    """
    fd = 1
    try:
        os.fstat(fd)
    except OSError:  # no fd 1 at all (a daemon): nothing to silence
        yield
        return
    for stream in (sys.stdout, sys.__stdout__):
        with contextlib.suppress(AttributeError, OSError, ValueError):
            stream.flush()
    c_flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
        # CasADi routes its own C++ output (and qpOASES's, through it) to Python's
        # sys.stdout, which under pytest or ipykernel is not fd 1: silence that too.
        with quiet_casadi_stdout():
            yield
    finally:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            sys.stdout.flush()
        c_flush()
        os.dup2(saved, fd)
        os.close(saved)


class _Discard(io.TextIOBase):
    """A text stream that drops what is written to it."""

    def write(self, text: str) -> int:
        """Drop ``text``; report it written."""
        return len(text)


#: the one sink (it keeps nothing)
_SINK = _Discard()


class _QuietStdout:
    """``sys.stdout`` swapped for a sink for the block (``contextlib.redirect_stdout``
    costs ~2.5 µs a use, a tenth of an RTI iteration on the manipulator)."""

    __slots__ = ("saved",)

    def __enter__(self) -> _QuietStdout:
        self.saved = sys.stdout
        sys.stdout = _SINK
        return self

    def __exit__(self, *exc: object) -> None:
        sys.stdout = self.saved


def quiet_casadi_stdout() -> contextlib.AbstractContextManager:
    """Drop what CasADi's plugins print through Python's ``sys.stdout`` (< 1 µs).

    qpOASES's messages ("ERROR: Premature homotopy termination ..." on an infeasible
    QP, its banner) reach Python this way, whatever ``printLevel`` says; the back-ends
    wrap their own QP calls in this (the controller reports failures itself). NLP
    solvers (IPOPT's iteration output, when asked for) are not silenced.

    Returns
    -------
    contextlib.AbstractContextManager
    """
    return _QuietStdout()


def c_flush() -> None:
    """``fflush(NULL)``: write out every C stdio buffer (no-op where libc is not found)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


class SingleThreadedBLAS:
    """A context manager that runs its block with every loaded OpenBLAS on one thread.

    The online problems are small (matrices of a few hundred rows): OpenBLAS's threads
    only add synchronization, and on a machine whose cores are busy (2 shared cores in
    ``benchmarks/bench_scale.py``) a 240 × 120 ``syrk`` took 11 ms instead of 0.1 ms
    and qpOASES's dense QP 5 ms instead of 0.3 ms. Both numpy's OpenBLAS and CasADi's
    (qpOASES, IPOPT's MUMPS) are found in ``/proc/self/maps`` once; entering sets their
    thread count to 1, leaving restores it (a few µs). A no-op where no OpenBLAS is
    found (other BLAS, other systems).
    """

    _setters: list[tuple[Any, Any]] | None = None

    @classmethod
    def _find(cls) -> list[tuple[Any, Any]]:
        if cls._setters is None:
            import ctypes

            found: list[tuple[Any, Any]] = []
            try:
                with open("/proc/self/maps") as fh:
                    paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()
                                    and ln.split()[-1].startswith("/")})
            except OSError:
                paths = []
            for path in paths:
                try:
                    lib = ctypes.CDLL(path)
                except OSError:
                    continue
                for pre, suf in (("openblas", ""), ("scipy_openblas", "64_"),
                                 ("openblas", "64_")):
                    get = getattr(lib, f"{pre}_get_num_threads{suf}", None)
                    put = getattr(lib, f"{pre}_set_num_threads{suf}", None)
                    if get is not None and put is not None:
                        get.restype = ctypes.c_int
                        put.argtypes = [ctypes.c_int]
                        found.append((get, put))
                        break
            cls._setters = found
        return cls._setters

    def __init__(self) -> None:
        self.setters = self._find()
        self.saved: list[int] = []

    def __enter__(self) -> SingleThreadedBLAS:
        self.saved = [get() for get, _ in self.setters]
        for (_, put), n in zip(self.setters, self.saved, strict=True):
            if n != 1:
                put(1)
        return self

    def __exit__(self, *exc: object) -> None:
        for (_, put), n in zip(self.setters, self.saved, strict=True):
            if n != 1:
                put(n)
