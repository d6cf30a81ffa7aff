"""Nonlinear path constraints ``g(x, u) <= 0``: the certified tightening over the tube,
the design file, the controller's rows and closed loops where they bind.

Criteria (fixed before the runs, issue 27):

* the tightening's bound of an increment of g over a gap is never exceeded by samples,
  and the bound without its Jacobian-spread term is (on a curved g): the radius matters;
* the cart-pole with its load kept inside a track (``|p + l sin φ| <= L``, the load's
  horizontal position), equilibrium 0.2 m from the wall: an adversarial closed loop
  (θ at the vertex of Θ pushing toward the nearest bound or path row, W-vertex errors)
  from feasible starts has 0 violations of the path rows and of X, 0 steps without the
  guarantee, and at least one plan within 1 % of a tightened path bound (it binds);
* the tube's statement on those binding plans — every true state the tube admits,
  ``x̄_k + e``, ``ū_k + K_tube e`` with e at vertices of ``T_k``, meets g <= 0 — holds,
  and fails when the tightening is removed (offsets zero);
* with a set-point beyond the wall (the plan pushed onto the bound at every stage) the
  closed loop with the tightening has 0 violations, without it > 0 (seen failing).
"""

from __future__ import annotations

import json
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lbnmpc import LBNMPC, Design, PathConstraints, Reference, design, simulate
from lbnmpc.design_options import VerifyOptions
from lbnmpc.integrity import recompute
from lbnmpc.plants import cart_pole, pendulum
from lbnmpc.sets import Box, Zonotope
from lbnmpc.simulation import adversarial_disturbance
from lbnmpc.terminal import constraint_level
from lbnmpc.tubes.path import (
    PathTighteningError,
    increment_bound,
    jacobian_enclosure,
    path_tightening,
)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import path_constraints as pc  # noqa: E402  (the published campaign's own functions)

WALL, X_E = pc.WALL, pc.X_E


@pytest.fixture(scope="module")
def cp():
    """The cart-pole near its right wall, and its design (the shipped spec's Q, R, N)."""
    return pc.plant(), pc.make_design(samples=5000)


# ----------------------------------------------------------------------------- the plant
def test_path_constraints_are_validated_with_clear_errors():
    with pytest.raises(ValueError, match="names must be 2"):
        PathConstraints.from_callable(lambda x, u: [x[0], x[1]], 2, 1, names=("a",))
    with pytest.raises(ValueError, match="distinct"):
        PathConstraints.from_callable(lambda x, u: [x[0], x[1]], 2, 1, names=("a", "a"))
    with pytest.raises(TypeError, match="PathConstraints or a function"):
        pendulum().replace(constraints=3.0)
    with pytest.raises(ValueError, match="not strictly satisfied at the equilibrium"):
        pendulum().replace(constraints=lambda x, u: [x[0] ** 2 - 0.0])
    other = PathConstraints.from_callable(lambda x, u: [x[0] - 1.0], 3, 1)
    with pytest.raises(ValueError, match=r"take \(x: 3, u: 1\)"):
        pendulum().replace(constraints=other)
    with pytest.raises(ValueError, match="load_limit must be > 0"):
        cart_pole(load_limit=0.0)


def test_the_plant_document_carries_the_constraints_as_a_graph():
    p = cart_pole(load_limit=WALL)
    doc = p.to_dict()
    assert set(doc["constraints"]) == {"g", "names"}
    assert "constraints" not in cart_pole().to_dict()  # older documents unchanged
    from lbnmpc import Plant

    q = Plant.from_dict(doc)
    x, u = np.array([0.3, 0.2, 0.1, -0.2]), np.array([1.0])
    assert q.constraints.evaluate(x, u).tolist() == p.constraints.evaluate(x, u).tolist()
    assert q.constraints.names == ("load_right", "load_left")


# ------------------------------------------------------------------- the certified bound
def _curved_plant():
    """The pendulum with a torque-speed envelope ``|u| <= 3 − 0.3 q̇²`` (a motor's torque
    falls with its speed; mixed in x and u)."""
    return pendulum().replace(
        constraints=PathConstraints.from_callable(
            lambda x, u: [u[0] + 0.3 * x[1] ** 2 - 3.0, -u[0] + 0.3 * x[1] ** 2 - 3.0], 2, 1,
            names=("torque_up", "torque_down")))


def test_increment_bound_is_never_exceeded_and_needs_its_spread_term():
    p = _curved_plant()
    X, U = Box([-1.5, -2.0], [1.5, 2.0]), Box([-1.5], [1.5])
    lb, ub = np.concatenate([X.lb, U.lb]), np.concatenate([X.ub, U.ub])
    J_lo, J_hi, _ = jacobian_enclosure(p.constraints.g, lb, ub, 2)
    K = np.array([[-1.0, -0.5]])
    M = np.vstack([np.eye(2), K])
    E = Zonotope(np.zeros(2), np.array([[0.05, 0.01], [0.02, 0.1]]))
    beta = increment_bound(J_lo, J_hi, M, E)
    # without the spread term: only the center Jacobian's support
    Jc = 0.5 * (J_lo + J_hi)
    beta_center = Jc @ (M @ E.c) + np.abs(Jc @ M @ E.G).sum(axis=1)
    rng = np.random.default_rng(0)
    n = 20000
    v = lb + (ub - lb) * rng.random((n, 3))
    e = (rng.choice([-1.0, 1.0], (n, 2)) @ E.G.T) + E.c
    v2 = v + np.hstack([e, e @ K.T])
    ok = np.all((v2 >= lb) & (v2 <= ub), axis=1)
    g = p.constraints.evaluate
    inc = (g(v2[ok, :2], v2[ok, 2:]) - g(v[ok, :2], v[ok, 2:]))
    assert np.all(inc.max(axis=0) <= beta)
    assert inc[:, 0].max() > beta_center[0], "the spread term is needed on a curved g"


def test_offsets_are_cumulative_over_the_gaps_and_constant_for_the_rpi_tube():
    p = cart_pole(load_limit=WALL)
    E = [Box(-0.001 * (k + 1) * np.ones(4), 0.001 * (k + 1) * np.ones(4)) for k in range(3)]
    pt = path_tightening(p, np.zeros((1, 4)), E, p.X, p.U)
    M = np.vstack([np.eye(4), np.zeros((1, 4))])
    steps = [increment_bound(pt.J_lo, pt.J_hi, M, Ek) for Ek in E]
    assert np.all(pt.offsets[0] == 0)
    np.testing.assert_allclose(pt.offsets[3], np.sum(steps, axis=0), rtol=1e-12)
    assert np.all(np.diff(pt.offsets, axis=0) >= np.array(steps))  # rounded upward
    const = path_tightening(p, np.zeros((1, 4)), E[:1] * 3, p.X, p.U, constant=True)
    assert np.all(const.offsets == const.offsets[0]) and np.all(const.offsets[0] > 0)


def test_no_room_left_is_a_clear_error():
    p = cart_pole(load_limit=0.05)
    E = [Box(-0.01 * np.ones(4), 0.01 * np.ones(4))] * 10
    with pytest.raises(PathTighteningError, match="load_right.*room 0.05"):
        path_tightening(p, np.zeros((1, 4)), E, p.X, p.U)


# ------------------------------------------------------------------------------ the design
def test_the_design_reports_checks_and_stores_the_tightening(cp, tmp_path):
    p, d = cp
    pt = d.path_tightening
    assert pt is not None and pt.names == ("load_right", "load_left")
    ch = d.diagnostics["checks"]
    assert ch["path_tightening"]["holds"] and ch["path_tightening"]["label"].startswith(
        "certified")
    assert ch["path_increments_sampled"]["holds"]
    assert ch["path_increments_sampled"]["label"].startswith("sampled")
    rows = [r for r in d.feasibility.rows if r.kind == "path"]
    assert [r.label for r in rows] == ["load_right ≤ 0", "load_left ≤ 0"]
    assert rows[0].room == pytest.approx(WALL - X_E)
    assert "load_right" in d.feasibility.to_text()
    # Ω lies inside the rows that imply g(x, κ_f(x)) + c_N <= 0
    T, Tu = pt.terminal_rows(p.constraints.g, 4, p.x_e, p.u_e, d.N)
    # the load's position is a row of x alone (λ = 1): input rows only from the box B_s
    assert Tu.H.shape[0] == (0 if pt.terminal_scale == 1.0 else 2)
    t = d.terminal
    assert t.alpha <= constraint_level(t.P, t.K, X=T, U=Tu, x_e=t.x_e, u_e=t.u_e)[0]
    back = Design.load(d.save(tmp_path / "cp.lbn"))
    assert np.array_equal(back.path_tightening.offsets, pt.offsets)


def test_integrity_catches_a_tampered_tightening(cp):
    _, d = cp
    pt = d.path_tightening
    assert recompute(d).holds
    bad = replace(d, path_tightening=replace(pt, offsets=0.9 * pt.offsets))
    assert recompute(bad).first_failure().startswith("path constraints' offsets")
    big = replace(d, terminal=replace(d.terminal, alpha=1000 * d.terminal.alpha))
    assert not recompute(big).holds
    # an Ω that meets the linear condition (i) but not the path rows: only their check
    # can catch it
    t, pc_ = d.terminal, d.plant.constraints
    rx, ru = pt.terminal_rows(pc_.g, 4, d.plant.x_e, d.plant.u_e, d.N)
    a_g = constraint_level(t.P, t.K, X=rx, U=ru, x_e=t.x_e, u_e=t.u_e)[0]
    a_i = constraint_level(t.P, t.K, X=d.X_tight[d.N], U=d.U_tight[d.N], x_e=t.x_e,
                           u_e=t.u_e)[0]
    assert 2 * a_g < a_i
    wide = recompute(replace(d, terminal=replace(t, alpha=2 * a_g)))
    assert wide.first_failure().startswith("path constraints' offsets c_k: Ω leaves")


# --------------------------------------------------------------------- the closed loops
def test_adversarial_regulation_binds_the_load_constraint_without_violation(cp):
    p, d = cp
    res = pc.campaign(d)
    assert res["runs"] >= 9
    assert res["path_violations"] == 0 and res["state_violations"] == 0
    assert res["without_guarantee"] == 0
    assert res["binding_runs"] >= 1, "no plan came within 1 % of a path bound"
    assert pc.tube_admitted_g(d, res["plans"]) <= 1e-9


def test_without_the_tightening_the_load_leaves_the_track(cp):
    """The mutant: the tightening removed. More starts look feasible to it; the closed
    loop then leaves the track, and its binding plans admit violating true states."""
    _, d = cp
    d0 = pc.without_tightening(d)
    res0 = pc.campaign(d0)
    assert res0["path_violations"] > 0, {k: v for k, v in res0.items() if k != "plans"}
    assert res0["plans"], "the mutant's plans never bound"
    assert pc.tube_admitted_g(d0, res0["plans"]) > 1e-3


def test_the_published_campaign_meets_its_criteria_and_is_current(cp):
    """docs/results/path_constraints.json (examples/path_constraints.py): its criteria
    hold, its table is rendered from it, and its design numbers are today's."""
    _, d = cp
    doc = json.loads((ROOT / "docs" / "results" / "path_constraints.json").read_text())
    assert doc["criteria_hold"] and pc.criteria(doc)
    assert (ROOT / "docs" / "results" / "path_constraints.md").read_text() == pc.render(doc)
    pt = d.path_tightening
    assert doc["design"]["c_N"] == pt.offsets[-1].tolist()
    assert doc["design"]["terminal_scale"] == pt.terminal_scale
    assert doc["campaign"]["runs"] >= 9 and doc["campaign"]["steps"] >= 360
    png = ROOT / "docs" / "results" / "path_constraints.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_a_set_point_beyond_the_wall_is_safe_only_with_the_tightening(cp):
    p, d = cp
    pol = adversarial_disturbance(d, theta=p.theta_true)
    ref = Reference.constant([0.9, 0.0, 0.0, 0.0], [0.0])
    pt = d.path_tightening
    counts = {}
    for name, dd in (("tightened", d),
                     ("mutant", replace(d, path_tightening=replace(pt, offsets=0 * pt.offsets)))):
        ctrl = LBNMPC(dd, soft="terminal", reference=ref)
        v = 0
        for x0 in ([0.2, 0.0, 0.0, 0.0], [0.3, 0.0, 0.2, 0.0], [0.3, 0.0, 0.4, 0.0]):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                v += simulate(ctrl, x0, 60, disturbance=pol).metrics()["path_violations"]
        counts[name] = v
    assert counts["tightened"] == 0
    assert counts["mutant"] > 0, counts


def test_a_mixed_constraint_is_imposed_at_stage_zero_by_every_solver():
    p = _curved_plant().replace(X=([-1.5, -3.0], [1.5, 3.0]))
    d = design(p, np.eye(2), 0.1, 10, tube="remainder",
               verification=VerifyOptions(verify=False))
    assert np.all(d.path_tightening.offsets[0] == 0.0)
    x0 = np.array([1.0, 2.0])  # |u| <= 3 − 1.2 = 1.8 here, tighter than U (±10)
    us = []
    for solver in ("ipopt", "auto"):
        ctrl = LBNMPC(d, solver=solver)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            u = ctrl.step(x0, 0)
        us.append(float(u[0]))
        assert abs(u[0]) <= 3.0 - 0.3 * x0[1] ** 2 + 1e-6
        assert abs(u[0]) > 1.0  # the envelope binds: the plan wants to brake hard
    assert us[0] == pytest.approx(us[1], abs=1e-5)


def test_the_guide_example_runs_and_matches_the_built_in_load_limit():
    page = (ROOT / "docs" / "user-guide" / "your-plant.md").read_text()
    section = page.split("### Nonlinear path constraints", 1)[1]
    code = section.split("```python\n", 1)[1].split("\n```", 1)[0]
    ns: dict = {}
    exec(compile(code, "your-plant.md", "exec"), ns)
    built_in = cart_pole(load_limit=0.6).constraints
    x, u = np.array([0.3, 0.2, 0.0, 0.0]), np.array([0.0])
    assert ns["plant"].constraints.names == built_in.names
    np.testing.assert_allclose(ns["plant"].constraints.evaluate(x, u),
                               built_in.evaluate(x, u), rtol=1e-15)


def test_the_cli_warning_and_exit_code_count_path_violations():
    from lbnmpc._cli_io import guarantee_line

    m = {"steps_without_guarantee": 0, "state_violations": 0, "input_violations": 0,
         "path_violations": 3, "min_path_margin": -0.01, "min_state_margin": 0.2,
         "steps": 50}
    line = guarantee_line(None, m, 3)
    assert "a path constraint violated at 3" in line and line.endswith("exit code 3")
    ok = dict(m, path_violations=0)
    assert guarantee_line(None, ok, 3) is None


def test_the_testing_assertion_recomputes_the_path_offsets(cp):
    """lbnmpc.testing's recomputation covers the path constraints' offsets too."""
    from lbnmpc.testing import assert_tightening_recomputed

    _, d = cp
    assert assert_tightening_recomputed(d)[0].margin > 0.5
    pt = d.path_tightening
    bad = replace(d, path_tightening=replace(pt, offsets=0.9 * pt.offsets))
    with pytest.raises(AssertionError, match="path_tightening.offsets"):
        assert_tightening_recomputed(bad)
