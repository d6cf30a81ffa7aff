"""Generated C for the back-ends' SX functions, compiled once and cached on disk.

Only code this package generates is compiled; the cache directory is the user's
(``$LBNMPC_CACHE``, else ``$XDG_CACHE_HOME/lbnmpc`` or ``~/.cache/lbnmpc``), keyed by a hash
of the generated source, the flags and the CasADi version.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path
from typing import Any

import casadi as ca

#: Free space the cache directory must have before a library is compiled into it.
MIN_FREE_BYTES = 64 * 2**20
#: Wall time and address space one compilation may take; beyond, it is stopped (its whole
#: process group) and the function stays interpreted. gcc took 13.7 GB and 9 minutes,
#: unfinished, on a 1.7 MB generated file (lbnmpc.mpc.readout's note).
COMPILE_TIMEOUT_S = 180.0
COMPILE_MEMORY_BYTES = 4 * 2**30

#: Machine code per SX instruction of the generated C at -O2, measured on the core's
#: linearization of the chain: 68 145 instructions gave a 946 KB library (nx = 32,
#: N = 20), 114 989 gave 1.54 MB (nx = 48, N = 20): about 14 bytes.
CODE_BYTES_PER_INSTRUCTION = 14
#: The L2 size assumed where sysfs does not give it.
L2_FALLBACK_BYTES = 2**20
#: Largest function (SX instructions) compiled whatever the cache: the symbolic
#: condensing's QP data of the chain nx = 2, N = 50 (113 837 instructions) took gcc 24 s
#: once and then ran 0.234 ms a step against 0.332 interpreted; that of nx = 12, N = 20
#: (1 025 024 instructions, 27 MB of C) had gcc at 4 min 50 s of CPU and 8 GB resident,
#: unfinished, when it was killed.
COMPILE_MAX_INSTRUCTIONS = 500_000


class CompileFallbackWarning(UserWarning):
    """Compiling failed (no C compiler, a failed build, a full disk): the interpreted
    functions are used instead, with the same results, slower."""


def compiler() -> str | None:
    """The C compiler the cache would use (``$CC``, else ``gcc``, else ``cc``), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


def resolve_jit(jit: bool | None) -> bool:
    """Whether to compile: ``jit`` when given; else ``$LBNMPC_JIT`` ("0"/"1"); else
    (the default, "auto") whenever a C compiler is found.

    Examples
    --------
    >>> resolve_jit(False)
    False
    """
    if jit is not None:
        return bool(jit)
    env = os.environ.get("LBNMPC_JIT", "auto").strip().lower()
    if env in ("0", "false", "no", "off"):
        return False
    if env in ("1", "true", "yes", "on"):
        return True
    return compiler() is not None


def cache_dir() -> Path:
    """Where compiled solvers are cached (``$LBNMPC_CACHE`` or ``~/.cache/lbnmpc``).

    Returns
    -------
    Path
    """
    root = os.environ.get("LBNMPC_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "lbnmpc")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def compile_cached(fn: ca.Function, flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """``fn`` generated as C, compiled to a shared library, cached by the code's hash.

    The first call generates and compiles (seconds); later calls with the same function
    (same generated code, same flags, same CasADi version) load the cached library.

    Parameters
    ----------
    fn : casadi.Function
        The function to compile.
    flags : tuple of str, optional
        Compiler flags.

    Returns
    -------
    casadi.Function
        The compiled function (loaded from the cache when there).

    Raises
    ------
    OSError
        If no C compiler is found or the cache's disk is nearly full.
    """
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{fn.name()}.c"
        cg = ca.CodeGenerator(cname, {"with_header": False})
        cg.add(fn)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        code = Path(tmp, cname).read_bytes()
    key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode()
                         ).hexdigest()[:16]
    lib = cache_dir() / f"{fn.name()}_{key}.so"
    if not lib.exists():
        free = shutil.disk_usage(cache_dir()).free
        if free < MIN_FREE_BYTES:
            raise OSError(f"the compiled-solver cache {cache_dir()} has {free / 2**20:.0f} MB "
                          f"free (< {MIN_FREE_BYTES // 2**20} MB): clear it or set "
                          f"$LBNMPC_CACHE")
        cc = compiler()
        if cc is None:
            raise OSError("no C compiler found ($CC, gcc, cc)")
        # A failed build is recorded with the compiler and the caps it had: not tried
        # again on every build, but again with another compiler or larger caps (or
        # after deleting the record).
        failed = lib.with_suffix(".failed")
        caps = f"{cc} {COMPILE_TIMEOUT_S:g} s {COMPILE_MEMORY_BYTES} B"
        if failed.exists() and failed.read_text().startswith(caps + ":"):
            raise OSError(f"an earlier build of this function failed "
                          f"({failed.read_text()[:160]}); {failed} records it")
        src = cache_dir() / f"{fn.name()}_{key}.c"
        src.write_bytes(code)
        tmp_lib = lib.with_suffix(f".{os.getpid()}.tmp")
        try:
            run_bounded([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(tmp_lib), "-lm"])
        except subprocess.TimeoutExpired as exc:
            tmp_lib.unlink(missing_ok=True)
            failed.write_text(f"{caps}: stopped after {exc.timeout:.0f} s")
            raise OSError(f"the compiler was stopped after {exc.timeout:.0f} s") from exc
        except subprocess.CalledProcessError as exc:  # a compile error or the memory cap
            tmp_lib.unlink(missing_ok=True)
            why = " ".join((exc.stderr or b"").decode(errors="replace").split())[-120:]
            failed.write_text(f"{caps}: exit status {exc.returncode} {why}")
            raise
        os.replace(tmp_lib, lib)  # atomic: concurrent builders never see a partial file
    return ca.external(fn.name(), str(lib))


def run_bounded(cmd: list[str], timeout: float | None = None,
                memory: int | None = None) -> None:
    """Run ``cmd`` with at most ``timeout`` seconds (default :data:`COMPILE_TIMEOUT_S`)
    and ``memory`` bytes of address space per process (default
    :data:`COMPILE_MEMORY_BYTES`; POSIX ``RLIMIT_AS``, which gcc's ``cc1`` inherits).

    On the timeout, or any exception while waiting (Ctrl-C), the whole process group is
    killed (the compiler driver's children too) and the exception raised
    (``subprocess.TimeoutExpired`` for the timeout); a non-zero exit raises
    ``subprocess.CalledProcessError`` (an exhausted memory cap ends so).

    Parameters
    ----------
    cmd : list of str
    timeout : float, optional
    memory : int, optional

    Examples
    --------
    >>> run_bounded(["true"])
    >>> import subprocess
    >>> try:
    ...     run_bounded(["sleep", "5"], timeout=0.2)
    ... except subprocess.TimeoutExpired:
    ...     print("stopped")
    stopped
    """
    import signal

    timeout = COMPILE_TIMEOUT_S if timeout is None else timeout
    memory = COMPILE_MEMORY_BYTES if memory is None else memory
    try:  # imported here, not in the forked child (an import there can deadlock)
        import resource
    except ImportError:
        resource = None

    def limit() -> None:  # in the child, before exec
        try:
            resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
        except (ValueError, OSError):
            pass

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True,
                            preexec_fn=limit if resource is not None else None)
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException:  # the timeout, and Ctrl-C: its own session does not get that
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError, AttributeError):
            proc.kill()
        try:
            proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        raise
    if proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, cmd, out, err)


def jit_options(jit: bool) -> dict[str, Any]:
    """The function options that ask :func:`sx` to compile (empty: interpreted)."""
    if not jit:
        return {}
    return {"jit": True, "compiler": "shell",
            "jit_options": {"flags": ["-O2"], "verbose": False}}


def l2_cache_bytes() -> int:
    """The L2 cache of one core in bytes (Linux sysfs), else :data:`L2_FALLBACK_BYTES`.

    Returns
    -------
    int

    Examples
    --------
    >>> l2_cache_bytes() > 0
    True
    """
    base = Path("/sys/devices/system/cpu/cpu0/cache")
    try:
        for idx in sorted(base.glob("index*")):
            if (idx / "level").read_text().strip() == "2":
                size = (idx / "size").read_text().strip().upper()
                mult = {"K": 2**10, "M": 2**20}.get(size[-1:], 1)
                return int(size.rstrip("KM")) * mult
    except (OSError, ValueError):
        pass
    return L2_FALLBACK_BYTES


def fits_l2(fn: ca.Function) -> bool:
    """Whether ``fn``'s generated code (:data:`CODE_BYTES_PER_INSTRUCTION` an
    instruction) fits one core's L2 cache.

    Generated SX code is straight-line: a call runs every instruction once, so code larger
    than the L2 is fetched from L3 or memory on every call, between which the solver's
    large matrices evict it. Measured in the chain's closed loop (``solver="auto"``, 60
    steps; this machine's L2 is 1 MiB): the linearization of nx = 32, N = 20 (946 KB)
    took 49 µs a call compiled against 102 µs interpreted; that of nx = 48, N = 20
    (1.54 MB) 344–403 µs compiled against 190 µs interpreted (the same library, called
    200 times in a row, 45 µs).

    Parameters
    ----------
    fn : casadi.Function
        An SX function.

    Returns
    -------
    bool

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> fits_l2(ca.Function("f", [x], [ca.sin(x)]))
    True
    """
    return fn.n_instructions() * CODE_BYTES_PER_INSTRUCTION <= l2_cache_bytes()


def sx(fn: ca.Function, fopts: dict[str, Any], *, cache_bound: bool = False,
       max_instructions: int | None = None) -> ca.Function:
    """``fn`` expanded to SX; with ``fopts`` (jit requested) generated as C, compiled and
    cached by :func:`compile_cached` (seconds once, milliseconds on later builds).

    Not compiled (interpreted, the same values) beyond ``max_instructions`` (default
    :data:`COMPILE_MAX_INSTRUCTIONS`; a caller whose function gcc handles badly, or whose
    call is a small share of the step, gives less), and with ``cache_bound`` when its code
    does not fit the L2 cache (:func:`fits_l2`) — for functions called between large
    matrix operations, which evict it."""
    fx = fn.expand()
    cap = COMPILE_MAX_INSTRUCTIONS if max_instructions is None else max_instructions
    if not fopts or fx.n_instructions() > cap or (cache_bound and not fits_l2(fx)):
        return fx
    flags = tuple(fopts.get("jit_options", {}).get("flags", ["-O2"]))
    try:
        return compile_cached(fx, flags)
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        # One message for every function of a build (the default warning filter then
        # shows it once): the reason, not the file names.
        why = (f"the compiler exited with status {exc.returncode}"
               if isinstance(exc, subprocess.CalledProcessError) else
               " ".join(str(exc).split())[:200])
        warnings.warn(f"compiling the solver core failed ({why}); using the interpreted "
                      f"functions (same results, slower). Set LBNMPC_JIT=0 to skip "
                      f"compiling.", CompileFallbackWarning, stacklevel=3)
        return fx
