"""The compiled-by-default solver core (issue 26): compiled where a C compiler exists,
the interpreted functions with one warning where it does not, the same results."""

import warnings

import numpy as np
import pytest

from lbnmpc.mpc import LBNMPC
from lbnmpc.mpc.solvers.compile import CompileFallbackWarning, compiler, resolve_jit


def _external(c: LBNMPC) -> bool:
    """The core's linearization compiled, and with it Lemma 1's candidate (on every step's
    path; the arm's is small), not the rollouts and the feedback start (cold paths)."""
    core = "External" in c.solver.function.lin.fn.class_name()
    assert ("External" in c._cand.guess_buf.fn.class_name()) == core
    assert not any("External" in b.fn.class_name()
                   for b in (c._cand.roll_buf, c._cand.feedback_buf))
    return core


def test_resolve_jit(monkeypatch):
    monkeypatch.setenv("LBNMPC_JIT", "auto")
    assert resolve_jit(None) is (compiler() is not None)
    monkeypatch.setenv("LBNMPC_JIT", "0")
    assert resolve_jit(None) is False and resolve_jit(True) is True
    monkeypatch.setenv("LBNMPC_JIT", "1")
    assert resolve_jit(None) is True and resolve_jit(False) is False
    monkeypatch.setenv("LBNMPC_JIT", "auto")
    monkeypatch.setenv("CC", "no-such-compiler")
    monkeypatch.setenv("PATH", "/nonexistent")
    assert compiler() is None and resolve_jit(None) is False


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_default_compiles_and_matches_the_interpreted_core(arm_design, monkeypatch, tmp_path):
    monkeypatch.setenv("LBNMPC_JIT", "auto")
    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    c = LBNMPC(arm_design)  # solver="auto", jit=None: compiled
    i = LBNMPC(arm_design, jit=False)
    assert _external(c) and not _external(i)
    assert list(tmp_path.glob("*.so"))
    x = np.array([0.05, -0.02, 0.0, 0.1])
    for k in range(5):
        u, ui = c.step(x, k), i.step(x, k)
        np.testing.assert_allclose(u, ui, atol=1e-8)
        x = arm_design.plant.simulate_step(x, u)


def test_a_failed_build_falls_back_with_one_warning(arm_design, monkeypatch, tmp_path):
    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    with pytest.warns(CompileFallbackWarning, match="interpreted"):
        c = LBNMPC(arm_design, jit=True)
    assert not _external(c)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CompileFallbackWarning)
        x = np.array([0.05, -0.02, 0.0, 0.1])
        assert np.all(np.isfinite(c.step(x, 0)))


def test_the_fallback_notice_is_one_message(arm_design, monkeypatch, tmp_path):
    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("default")
        LBNMPC(arm_design, jit=True)
    msgs = {str(w.message) for w in got if w.category is CompileFallbackWarning}
    assert len(msgs) == 1


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_a_design_read_from_a_file_is_not_compiled_unless_asked(arm_design, monkeypatch,
                                                                tmp_path):
    """Data files are data: the default compiles a design built in code, never one loaded
    from a file (its graphs came from the file); jit=True, said in code, still does."""
    from lbnmpc import Design

    monkeypatch.setenv("LBNMPC_JIT", "auto")
    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path / "cache"))
    loaded = Design.load(arm_design.save(tmp_path / "arm.lbn"))
    assert loaded.plant.from_data and not arm_design.plant.from_data
    assert loaded.plant.replace(name="copy").from_data
    assert _external(LBNMPC(arm_design))            # built in code: compiled
    assert not _external(LBNMPC(loaded))            # read from a file: interpreted
    assert _external(LBNMPC(loaded, jit=True))      # asked for in code: compiled


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_code_larger_than_the_l2_cache_is_interpreted(monkeypatch, tmp_path):
    """The numeric core's linearization is compiled only when its straight-line code fits
    the L2 cache (in the closed loop at nx = 48 the compiled one was slower)."""
    import casadi as ca

    from lbnmpc.mpc.solvers import compile as comp

    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 3)
    fn = ca.Function("probe_l2", [x], [ca.sin(x) * ca.dot(x, x)])
    opts = comp.jit_options(True)
    assert comp.fits_l2(fn.expand())
    assert "External" in comp.sx(fn, opts, cache_bound=True).class_name()
    tiny = fn.expand().n_instructions() * comp.CODE_BYTES_PER_INSTRUCTION - 1
    monkeypatch.setattr(comp, "l2_cache_bytes", lambda: tiny)
    assert not comp.fits_l2(fn.expand())
    assert comp.sx(fn, opts, cache_bound=True).class_name() == "SXFunction"
    assert "External" in comp.sx(fn, opts).class_name()  # without the bound: compiled


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_a_function_beyond_the_compile_cap_is_interpreted(arm_design, monkeypatch, tmp_path):
    """``"sqp"``'s QP data of nx = 12, N = 20 (27 MB of C: minutes of gcc at 8 GB) is not
    compiled; the small linearization still is."""
    from lbnmpc.mpc.solvers import compile as comp

    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    core = LBNMPC(arm_design, solver="sqp", jit=True).solver.function
    assert "External" in core.qpd.fn.class_name()
    interpreted = LBNMPC(arm_design, solver="sqp", jit=False).solver.function
    monkeypatch.setattr(comp, "COMPILE_MAX_INSTRUCTIONS",
                        interpreted.qpd.fn.n_instructions() - 1)
    core = LBNMPC(arm_design, solver="sqp", jit=True).solver.function
    assert core.qpd.fn.class_name() == "SXFunction"
    assert "External" in core.lin.fn.class_name()


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_a_compiler_past_its_time_is_stopped_and_the_function_interpreted(monkeypatch,
                                                                          tmp_path):
    """gcc spent 13.7 GB and 9 minutes, unfinished, on one generated file: a compilation
    past COMPILE_TIMEOUT_S is killed (its process group), the function stays
    interpreted with one warning, and the failure is recorded so the next build does
    not wait again."""
    import casadi as ca

    from lbnmpc.mpc.solvers import compile as comp

    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    cc = tmp_path / "slow-cc"
    cc.write_text("#!/bin/sh\nsleep 30 &\nwait\n")  # a child that outlives the driver
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setattr(comp, "COMPILE_TIMEOUT_S", 0.5)
    x = ca.SX.sym("x")
    fn = ca.Function("slow_to_build", [x], [ca.sin(x) * 2])
    import time

    t0 = time.perf_counter()
    with pytest.warns(CompileFallbackWarning, match="stopped after"):
        out = comp.sx(fn, comp.jit_options(True))
    assert time.perf_counter() - t0 < 10  # the child was killed too (it holds the pipes)
    assert out.class_name() == "SXFunction" and float(out(0.5)) == pytest.approx(
        2 * np.sin(0.5))
    assert list(tmp_path.glob("slow_to_build_*.failed"))
    assert not list(tmp_path.glob("*.tmp"))
    t0 = time.perf_counter()  # not waited for again: the record answers
    with pytest.warns(CompileFallbackWarning, match="earlier build"):
        comp.sx(fn, comp.jit_options(True))
    assert time.perf_counter() - t0 < 0.4
    monkeypatch.setattr(comp, "COMPILE_TIMEOUT_S", 0.6)  # larger caps: tried again
    with pytest.warns(CompileFallbackWarning, match="stopped after"):
        comp.sx(fn, comp.jit_options(True))


@pytest.mark.skipif(compiler() is None, reason="no C compiler on this machine")
def test_a_failed_build_is_recorded_and_not_repeated(monkeypatch, tmp_path):
    import casadi as ca

    from lbnmpc.mpc.solvers import compile as comp

    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    calls = tmp_path / "calls"
    cc = tmp_path / "failing-cc"
    cc.write_text(f"#!/bin/sh\necho x >> {calls}\necho 'virtual memory exhausted' >&2\n"
                  f"exit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    x = ca.SX.sym("x")
    fn = ca.Function("fails_to_build", [x], [ca.cos(x)])
    with pytest.warns(CompileFallbackWarning, match="status 1"):
        comp.sx(fn, comp.jit_options(True))
    rec = next(tmp_path.glob("fails_to_build_*.failed")).read_text()
    assert "virtual memory exhausted" in rec
    with pytest.warns(CompileFallbackWarning, match="earlier build"):
        comp.sx(fn, comp.jit_options(True))
    assert calls.read_text().count("x") == 1


def test_an_interrupt_stops_the_whole_compiler_group(tmp_path):
    # its own session does not get the terminal's Ctrl-C: run_bounded must kill it
    import signal
    import time

    from lbnmpc.mpc.solvers.compile import run_bounded

    marker = tmp_path / "still-running"
    script = tmp_path / "cc.sh"
    script.write_text(f"#!/bin/sh\n(sleep 2; touch {marker}) &\nwait\n")
    script.chmod(0o755)

    def interrupt(*_):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.3)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_bounded([str(script)], timeout=30)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    time.sleep(2.5)
    assert not marker.exists()  # the child was killed with the group


def test_run_bounded_caps_memory():
    import subprocess
    import sys

    from lbnmpc.mpc.solvers.compile import run_bounded

    with pytest.raises(subprocess.CalledProcessError):
        run_bounded([sys.executable, "-c", "b = bytearray(2 ** 31)"], memory=2 ** 30)
    run_bounded([sys.executable, "-c", "b = bytearray(2 ** 20)"], memory=2 ** 30)
