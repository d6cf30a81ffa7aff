"""lbnmpc.testing: the assertions pass on the shipped design and fail, naming the point and
the margin, on a broken one; the strategies draw what they say; the plugin loads a design
for a user's test file and fails that file on a design whose W is 10 % too small."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import lbnmpc.testing as lt
from lbnmpc.design import design
from lbnmpc.design_options import WOptions
from lbnmpc.sets import Box, Ellipsoid, HPolytope, Zonotope
from lbnmpc.testing import strategies
from lbnmpc.testing.plugin import design_path

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def readme():
    """The README's pendulum (the contraction tube, the default)."""
    from conftest import load_example

    return load_example("guarantee_table").readme_pendulum(verification=False)


@pytest.fixture(scope="module")
def readme_remainder():
    """The README's pendulum with the remainder tube (and its terminal polytope)."""
    from conftest import load_example

    return load_example("guarantee_table").readme_pendulum(tube="remainder",
                                                           verification=False)


def shrunk_W(d, factor=0.9):
    """The same design, redesigned with W shrunk by ``factor`` (a consistent file: its
    tube and tightening follow the smaller W, so it loads with the integrity check)."""
    rx, ru = d.W_region
    return design(d.plant, d.Q, d.R, d.N, W=WOptions(bound=Box(factor * d.W.lb,
                                                               factor * d.W.ub),
                                                     region_x=rx, region_u=ru),
                  verification=False)


# ----------------------------------------------------------------------------- assertions
def test_every_assertion_holds_on_the_shipped_designs(readme, readme_remainder):
    for d in (readme, readme_remainder):
        outs = (lt.assert_terminal_invariant(d) + lt.assert_error_in_W(d)
                + lt.assert_tube_contains(d) + lt.assert_tightening_recomputed(d))
        assert all(o.margin >= 0 for o in outs)
        assert {o.label.split(" ")[0] for o in outs} == {"sampled", "certified", "exact"}
    assert lt.assert_remainder_in_R(readme_remainder)[0].margin >= 0


def test_W_shrunk_10_percent_fails_at_a_point_that_really_leaves_W(readme):
    # Comparing against a wider box than W lets this pass (seen); the point is
    # re-evaluated from the message itself, so a message naming another point fails it.
    small = replace(readme, W=Box(0.9 * readme.W.lb, 0.9 * readme.W.ub))
    with pytest.raises(AssertionError) as exc:
        lt.assert_error_in_W(small, samples=2000, seed=3)
    msg = str(exc.value)
    assert msg.startswith("W covers the model error: FAILS — sampled (2000 points, seed 3)")
    margin = float(re.search(r"margin: (\S+)", msg).group(1))
    nums = {k: np.array([float(v) for v in re.search(rf"{k} = \[([^\]]*)\]", msg).group(1)
                         .split(",")]) for k in ("x", "u", "θ")}
    p = readme.plant
    w = np.asarray(p.f_learned(nums["x"], nums["u"], nums["θ"])
                   - p.f_nominal(nums["x"], nums["u"])).ravel()
    room = np.minimum(small.W.ub - w, w - small.W.lb)
    assert margin < 0 and np.isclose(room.min(), margin, rtol=1e-4, atol=1e-9)


def test_the_model_error_is_sampled_where_it_is_extreme(readme):
    # W (5 % margin) shrunk 6 % is 1.3 % short of the largest model error, reached at a
    # corner of Θ: drawing θ uniformly only (no corners) passes this (seen, seed 3).
    small = replace(readme, W=Box(0.94 * readme.W.lb, 0.94 * readme.W.ub))
    with pytest.raises(AssertionError, match="θ = \\[0.5\\]"):
        lt.assert_error_in_W(small, samples=1000, seed=3)


def test_assert_terminal_invariant_fails_on_a_too_large_alpha(readme):
    big = replace(readme, terminal=readme.terminal.with_alpha(50 * readme.alpha))
    with pytest.raises(AssertionError) as exc:
        lt.assert_terminal_invariant(big, samples=1000, robust=False)
    msg = str(exc.value)
    # the contraction terminal set's (ii) holds at any level; κ_f(Ω) leaves U_N instead
    assert "terminal invariance (nominal, under κ_f): FAILS — sampled" in msg
    assert re.search(r"margin: -\d", msg) and "violating point: x = [" in msg
    assert "room in U ⊖ K_tube T_N -" in msg


def test_assert_terminal_invariant_finds_the_counterexample_of_ii(readme_remainder):
    d = readme_remainder
    big = replace(d, terminal=d.terminal.with_alpha(20 * d.alpha))
    with pytest.raises(AssertionError) as exc:
        lt.assert_terminal_invariant(big, samples=1000, robust=False)
    msg = str(exc.value)
    assert "terminal decrease (ii) on Ω, proven: FAILS — not certified (counterexample" in msg
    x = np.array([float(v) for v in re.search(
        r"proven: FAILS(?s:.*?)violating point: x = \[([^\]]*)\]", msg).group(1).split(",")])
    from lbnmpc.terminal import decrease_function

    t = d.terminal
    assert float(decrease_function(d.plant, t.P, t.K, t.Q, t.R)(x)) > 0  # a real violation


def test_assert_remainder_in_R_checks_R_alone(readme, readme_remainder):
    d = readme_remainder
    half = replace(d, remainder=Box(0.5 * d.remainder.lb, 0.5 * d.remainder.ub))
    # W ⊕ R of `half` still holds where W has room: r ∈ R alone must fail (comparing r
    # with W ⊕ R instead passes this, seen).
    with pytest.raises(AssertionError, match=r"remainder in R: FAILS(?s:.*)r = \["):
        lt.assert_remainder_in_R(half, samples=2000)
    with pytest.raises(ValueError, match="no remainder bound R \\(the contraction tube\\)"):
        lt.assert_remainder_in_R(readme)


@pytest.mark.parametrize("which", ["readme", "readme_remainder"])
def test_assert_tube_contains_fails_on_a_thinner_tube(which, request):
    # Each kind of section (ellipsoids of the contraction tube, zonotopes of the remainder
    # tube) is checked; measuring the room of 0 instead of the error passes this (seen).
    d = request.getfixturevalue(which)
    thin = replace(d, tube=tuple(0.9 * T for T in d.tube))
    with pytest.raises(AssertionError, match=r"outside T_\d+ \(relative room 1 − γ = -"):
        lt.assert_tube_contains(thin, trajectories=100)


def test_assert_tightening_recomputed_names_the_changed_row(readme, tmp_path):
    tg = readme.tightening
    k = readme.N - 2
    X = list(tg.X)
    X[k] = HPolytope(X[k].H, X[k].h + np.r_[0.0, 0.01, np.zeros(len(X[k].h) - 2)])
    bad = replace(readme, tightening=replace(tg, X=tuple(X)))
    with pytest.raises(AssertionError, match=rf"X_{k}\.h\[1\]: stored"):
        lt.assert_tightening_recomputed(bad)
    # a file is read without Design.load's own check, so the assertion reports it
    with pytest.raises(AssertionError, match=rf"X_{k}\.h\[1\]"):
        lt.assert_tightening_recomputed(bad.save(tmp_path / "bad.lbn"))


def test_bad_arguments_are_named(readme):
    with pytest.raises(TypeError, match="path of a .lbn file, got list"):
        lt.assert_error_in_W([1, 2])
    with pytest.raises(ValueError, match="samples must be an integer >= 1, got True"):
        lt.assert_error_in_W(readme, samples=True)
    with pytest.raises(ValueError, match="trajectories must be an integer >= 1"):
        lt.assert_tube_contains(readme, trajectories=0)
    given_W = replace(readme, diagnostics={})
    with pytest.raises(ValueError, match="pass region="):
        lt.assert_error_in_W(given_W)


# ----------------------------------------------------------------------------- strategies
BOX = Box([-1.0, 0.5, -2.0], [1.0, 0.7, 3.0])
FLAT = Box([0.0, -0.1], [0.0, 0.1])
ZONO = Zonotope([0.5, -1.0], np.array([[1.0, 0.5, 0.0], [0.2, -1.0, 0.3]]))
POLY = HPolytope(np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, -2.0]]),
                 np.array([2.0, 0.5, 1.0, 1.5]))
ELL = Ellipsoid(np.array([[4.0, 1.0], [1.0, 2.0]]), 0.5, np.array([1.0, -1.0]))
SETS = {"box": BOX, "flat box": FLAT, "zonotope": ZONO, "polytope": POLY,
        "ellipsoid": ELL}
FAST = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.filter_too_much])


def _centre(S):
    if isinstance(S, Box):
        return S.center
    return S.c if isinstance(S, Zonotope | Ellipsoid) else S.chebyshev_center()[0]


@pytest.mark.parametrize("name", list(SETS))
def test_points_in_lie_in_the_set(name):
    S = SETS[name]

    @FAST
    @given(strategies.points_in(S))
    def check(x):
        assert S.contains(x, tol=1e-9)

    check()


@pytest.mark.parametrize("name", list(SETS))
def test_boundary_points_are_on_the_boundary(name):
    # Scaled about the centre by 1 ± 1e-6 the point leaves / stays: on the boundary.
    S = SETS[name]
    c = _centre(S)

    @FAST
    @given(strategies.boundary_points(S))
    def check(x):
        assert S.contains(c + (1 - 1e-6) * (x - c), tol=1e-12)
        assert not S.contains(c + (1 + 1e-6) * (x - c), tol=1e-12)

    check()


@pytest.mark.parametrize("name", ["box", "zonotope", "polytope"])
def test_vertices_of_are_vertices(name):
    # A vertex is not the midpoint of two points of the set: x ± δ leaves S along some
    # direction for every small δ, checked along the coordinate and diagonal directions.
    S = SETS[name]

    @FAST
    @given(strategies.vertices_of(S))
    def check(x):
        assert S.contains(x, tol=1e-9)
        n = S.dim
        dirs = [*np.eye(n), *(np.ones(n) * s for s in (1, -1))]
        for v in dirs:
            both = S.contains(x + 1e-5 * v, tol=1e-12) and S.contains(x - 1e-5 * v, tol=1e-12)
            assert not both

    check()


def test_a_strategy_for_the_wrong_set_is_caught():
    # The membership property, fed points of a set 10 % larger: hypothesis must find one
    # outside (the test of the tests: a points_in that ignored its set would pass).
    big = Box(1.1 * BOX.lb, 1.1 * BOX.ub)

    @FAST
    @given(strategies.points_in(big))
    def check(x):
        assert BOX.contains(x, tol=1e-9)

    with pytest.raises(AssertionError):
        check()

    @FAST
    @given(strategies.boundary_points(1.1 * ZONO))
    def on_zono(x):
        assert ZONO.contains(x, tol=1e-9)

    with pytest.raises(AssertionError):
        on_zono()


def test_strategies_name_what_is_wrong(monkeypatch):
    with pytest.raises(TypeError, match="no vertices"):
        strategies.vertices_of(ELL)
    with pytest.raises(TypeError, match="got list"):
        strategies.points_in([1, 2])
    with pytest.raises(ValueError, match="single point"):
        strategies.boundary_points(Zonotope.point([0.0, 1.0]))
    monkeypatch.setitem(sys.modules, "hypothesis", None)
    with pytest.raises(ImportError, match="pip install hypothesis"):
        strategies.points_in(BOX)


# ----------------------------------------------------------------------------- the plugin
USER_TESTS = '''
from lbnmpc.testing import (assert_error_in_W, assert_terminal_invariant,
                            assert_tightening_recomputed, assert_tube_contains)


def test_terminal_set(lbnmpc_design):
    assert_terminal_invariant(lbnmpc_design, seed=1)


def test_W_covers_the_model_error(lbnmpc_design):
    assert_error_in_W(lbnmpc_design, seed=1)


def test_tube(lbnmpc_design):
    assert_tube_contains(lbnmpc_design, seed=1)


def test_tightening(lbnmpc_design):
    assert_tightening_recomputed(lbnmpc_design)
'''


def run_user_tests(folder: Path, *args: str, env: dict[str, str] | None = None):
    (folder / "test_my_design.py").write_text(textwrap.dedent(USER_TESTS), encoding="utf-8")
    base = {k: v for k, v in os.environ.items() if k != "LBNMPC_DESIGN"}
    base["PYTHONPATH"] = os.pathsep.join([str(ROOT), base.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "--color=no", "-p",
                           "no:cacheprovider", "-p", "lbnmpc.testing.plugin", *args,
                           "test_my_design.py"], cwd=folder, capture_output=True,
                          text=True, env={**base, **(env or {})}, timeout=300)


@pytest.mark.slow  # two pytest runs in subprocesses, about 13 s
def test_a_user_test_file_passes_on_the_shipped_design_and_fails_with_W_10_percent_small(
        readme, tmp_path):
    good = readme.save(tmp_path / "pendulum.lbn")
    bad = shrunk_W(readme).save(tmp_path / "pendulum_W_small.lbn")
    ok = run_user_tests(tmp_path, "--lbnmpc-design", str(good))
    assert ok.returncode == 0, ok.stdout[-3000:]
    assert "4 passed" in ok.stdout
    # the environment variable names the file as well
    fail = run_user_tests(tmp_path, env={"LBNMPC_DESIGN": str(bad)})
    assert fail.returncode == 1, fail.stdout[-3000:]
    assert "1 failed, 3 passed" in fail.stdout
    out = fail.stdout
    assert "W covers the model error: FAILS — sampled (5000 points, seed 1)" in out
    assert re.search(r"margin: -0\.\d+ \(>= 0 holds\)", out)
    assert re.search(r"violating point: x = \[[^\]]+\], u = \[[^\]]+\], θ = \[[^\]]+\]", out)


def test_the_plugin_says_how_to_give_a_design(tmp_path):
    out = run_user_tests(tmp_path)
    assert out.returncode != 0
    assert "no lbnmpc design given" in out.stdout + out.stderr
    assert "--lbnmpc-design PATH, or set LBNMPC_DESIGN=PATH" in out.stdout + out.stderr


def test_design_path_reads_the_option_then_the_environment(tmp_path):
    f = tmp_path / "d.lbn"
    f.write_bytes(b"")
    assert design_path(str(f), {}) == f
    assert design_path(None, {"LBNMPC_DESIGN": str(f)}) == f
    with pytest.raises(pytest.UsageError, match="from LBNMPC_DESIGN\\) is not a file"):
        design_path(None, {"LBNMPC_DESIGN": str(tmp_path / "missing.lbn")})
    with pytest.raises(pytest.UsageError, match="from --lbnmpc-design\\) is not a file"):
        design_path(str(tmp_path), {})


def test_the_guide_quotes_what_the_assertions_print_today():
    # docs/user-guide/testing.md includes these files; a changed message or margin fails
    # here until `python examples/testing_messages.py` is re-run.
    from conftest import load_example

    mod = load_example("testing_messages")
    for name, text in mod.outputs().items():
        assert (ROOT / "docs" / "results" / "guide" / name).read_text(encoding="utf-8") == text
    page = (ROOT / "docs" / "user-guide" / "testing.md").read_text(encoding="utf-8")
    assert all(f"results/guide/{name}" in page for name in mod.outputs())


def test_section_room_is_the_relative_gauge_by_facets_and_by_lp():
    # 14 copies of I/14 in 4-D is the unit box with 56 generators: too many for facet
    # enumeration, so the LP path runs; both paths must give 1 − max |e_i|.
    from lbnmpc.testing.tube_check import section_room

    many = Zonotope(np.zeros(4), np.hstack([np.eye(4) / 14] * 14))
    with pytest.raises(ValueError, match="generator subsets"):
        many.to_hpolytope()
    e = np.array([[0.5, -0.2, 0.1, 0.0], [0.0, 0.0, -1.25, 0.3]])
    expected = 1 - np.abs(e).max(axis=1)
    assert np.allclose(section_room(many, e), expected, atol=1e-8)
    assert np.allclose(section_room(Box(-np.ones(4), np.ones(4)), e), expected)
    assert np.allclose(section_room(Ellipsoid(np.eye(4), 4.0), e),
                       1 - np.linalg.norm(e, axis=1) / 2)
