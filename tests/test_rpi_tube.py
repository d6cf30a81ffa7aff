"""The tube-MPC initial constraint (design(tube="rpi")): the invariant error set E, the
design's Lemma 1 terminal step, the file round trip and a closed loop that binds.

Criteria fixed before the run: E's invariance holds on sampled points and vertices of W,
and a 10 % smaller E fails it (the check can fail); the README pendulum's robust terminal
check holds with tube="rpi"; a tampered E fails the file's integrity check; from a
feasible start, 150 steps with θ chosen each step to push q̇ outward keep every step
guaranteed, X and U hold, and the tightened input bound binds (within 1 %).
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lbnmpc.integrity import recompute
from lbnmpc.sets import Box, Zonotope
from lbnmpc.tubes.rpi import invariance_margin, rpi_set

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))


def _escapes(A, E: Zonotope, W: Box) -> int:
    """E's vertices pushed one step with W's vertices: how many leave E (LP membership;
    for a polytope the vertices decide invariance)."""
    pts = E.vertices()
    corners = np.array([[a, b] for a in (W.lb[0], W.ub[0]) for b in (W.lb[1], W.ub[1])])
    out = 0
    for p in pts:
        for w in corners:
            out += not bool(E.contains(A @ p + w, tol=1e-9))
    return out


def test_rpi_set_invariant_and_shrunk_set_is_not():
    A = np.array([[0.95, 0.12], [-0.1, 0.93]])          # a complex pair
    W = Box([-0.02, -0.05], [0.03, 0.05])               # not centered
    r = rpi_set(A, W, np.zeros((1, 2)), Box([-5, -5], [5, 5]), Box([-1], [1]), [0, 0], [0])
    assert r.margin >= 0
    assert r.steps > 0                                   # the summed set, near the mRPI
    assert _escapes(A, r.set, W) == 0
    assert _escapes(A, Zonotope(r.set.c, 0.9 * r.set.G), W) > 0
    assert _escapes(A, r.base, W) == 0                   # the eigen-block set E_0
    small = Zonotope(r.base.c, 0.9 * r.base.G)
    assert invariance_margin(A, small, W, r.facets.H) < 0
    assert _escapes(A, small, W) > 0


@pytest.fixture(scope="module")
def rpi_design():
    from guarantee_table import readme_pendulum

    from lbnmpc.design_options import TubeOptions

    return readme_pendulum(tube=TubeOptions(kind="rpi"))


def test_design_robust_terminal_holds(rpi_design):
    d = rpi_design
    rob = d.diagnostics["checks"]["robust_terminal"]
    assert rob["holds"] and rob["label"].startswith("tube-MPC initial constraint")
    assert all(v["holds"] for v in d.diagnostics["checks"].values())
    assert d.initial_set is not None and d.tube[0] is d.initial_set


def test_file_round_trip_and_tampered_E(rpi_design, tmp_path):
    from lbnmpc import Design

    path = rpi_design.save(tmp_path / "p.lbn")
    d2 = Design.load(path)
    np.testing.assert_array_equal(d2.initial_set.G, rpi_design.initial_set.G)
    assert recompute(d2).holds
    E = d2.initial_set
    bad = replace(d2, initial_set=Zonotope(E.c, 0.9 * E.G))
    assert not recompute(bad).holds


def test_adversarial_closed_loop_binds(rpi_design):
    from lbnmpc.mpc import LBNMPC

    d = rpi_design
    p = d.plant
    lo, hi = p.theta_box.lb, p.theta_box.ub
    c = LBNMPC(d)
    x = np.array([0.3, 0.3])
    xs, us = [x], []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a lost guarantee warns: fail on it
        for _ in range(150):
            u = c.step(x)
            th = lo if x[1] >= 0 else hi                # least damping along q̇
            x = np.asarray(p.step(x, u, th)).ravel()
            xs.append(x)
            us.append(u)
    X, U = np.array(xs), np.array(us)
    assert all(h.guaranteed for h in c.history)
    assert np.all(np.abs(X[:, 0]) <= 1) and np.all(np.abs(X[:, 1]) <= 1)
    assert np.all(np.abs(U) <= 2)
    u_tight = float(d.U_tight[0].h.max())
    assert np.abs(U).max() >= 0.99 * u_tight            # the tightened input bound binds


def test_tube_start_used_after_the_measured_start_fails(rpi_design):
    from lbnmpc.mpc import LBNMPC

    d = rpi_design
    c = LBNMPC(d)
    x = np.array([0.3, 0.3])
    c.step(x)
    prev = c._xbar_plan[1].copy()
    e = d.initial_set.c + d.initial_set.G @ np.full(d.initial_set.G.shape[1], 0.5)
    starts = c._starts(prev + e, [])
    assert len(starts) == 2 and starts[1] is not None
    np.testing.assert_array_equal(starts[1], prev)
    far = prev + 10 * np.abs(d.initial_set.G).sum(axis=1)
    assert len(c._starts(far, [])) == 1


def test_auto_names_rpi_as_the_knob_when_lemma1_fails():
    """tube="auto": the remainder tube's terminal step fails; the design re-designs with
    tube="rpi", says in the robust check's label that it holds there, and keeps its own
    tube (the RPI tube tightens every stage: a smaller feasible set from the start)."""
    from lbnmpc import Plant
    from lbnmpc.design import design
    from lbnmpc.design_options import TubeOptions, WOptions

    plant = Plant.from_continuous(
        lambda x, u, th: [x[1], -np.sin(x[0]) - th[0] * x[1] + u[0]], nx=2, nu=1, Ts=0.05,
        ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]), theta_true=[0.4],
        X=([-1, -2], [1, 2]), U=([-2], [2]))
    region = WOptions(region_x=([-1, -2], [1, 2]))
    # With its difference-inclusion sets the contraction tube wins "auto" here and
    # Lemma 1's terminal step holds (a robust polytope); with the ellipsoids only it
    # loses to the remainder tube, whose terminal step fails: the case this test is for.
    best = design(plant, Q=np.eye(2), R=0.1, N=20, W=region)
    assert best.diagnostics["tube"]["kind"] == "contraction"
    assert best.diagnostics["checks"]["robust_terminal"]["holds"]
    d = design(plant, Q=np.eye(2), R=0.1, N=20, W=region,
               tube=TubeOptions(kind="auto", contraction={"ldi": False}))
    rep = d.diagnostics["tube"]
    rob = d.diagnostics["checks"]["robust_terminal"]
    assert rep["kind"] == "remainder" and not rob["holds"] and d.initial_set is None
    assert rep["candidates"]["rpi"]["robust_terminal"]
    assert "holds with tube='rpi'" in rob["label"]
    # the knob, measured: the re-design with it holds
    d2 = design(plant, Q=np.eye(2), R=0.1, N=20, W=region, tube=TubeOptions(kind="rpi"))
    assert d2.diagnostics["checks"]["robust_terminal"]["holds"]
    # the alternative reuses the paper-tube design's verified level instead of searching
    # again: it must reach the level the re-design's own search finds (to its tolerance)
    assert rep["candidates"]["rpi"]["alpha"] == pytest.approx(d2.alpha, rel=2e-3)


def test_the_published_adversarial_campaign_on_the_rpi_designs(rpi_design):
    """docs/results/adversarial_rpi.json (python examples/adversarial_terminal.py --designs
    rpi): ≥ 1000 runs from feasible starts with θ_k or W's vertex picked each step to push
    the state out, 0 violations, 0 steps without the guarantee, constraints binding; and
    the campaign still reaches that verdict on a few runs of the pendulum."""
    import json

    from conftest import load_example

    root = Path(__file__).resolve().parents[1]
    doc = json.loads((root / "docs" / "results" / "adversarial_rpi.json").read_text())
    assert doc["holds"] and doc["total_runs"] >= 1000, doc["criteria"]
    for r in doc["rows"]:
        assert "rpi" in r["design"] and r["robust_terminal"]
        assert r["state_violations"] == r["input_violations"] == 0
        assert r["steps_without_guarantee"] == r["failed_solves"] == 0
        assert r["model_error_outside_W"] == 0 and r["binding_steps"] > 0
    mod = load_example("adversarial_terminal")
    r = mod.campaign(rpi_design, "theta", 4, 20, 1)
    assert r["runs"] == 4 and r["state_violations"] == r["steps_without_guarantee"] == 0


def test_the_campaign_catches_an_rpi_design_with_W_too_small(rpi_design):
    """The mutant: the pendulum's rpi design with W × 0.2 (so E too small). Its closed
    loops stay in X (the controller mostly re-plans from x), so the campaign's premise
    count catches it: realized model errors outside W (117 of 1200 steps measured)."""
    from conftest import load_example

    from lbnmpc.design import design
    from lbnmpc.design_options import TubeOptions
    from lbnmpc.sets import Box

    mod = load_example("adversarial_terminal")
    d0 = rpi_design
    d = design(d0.plant, Q=np.eye(2), R=0.1, N=10, W=Box(0.2 * d0.W.lb, 0.2 * d0.W.ub),
               tube=TubeOptions(kind="rpi"))
    assert d.initial_set is not None
    r = mod.campaign(d, "theta", runs=10, steps=30, seed=0)
    assert r["model_error_outside_W"] > 0
    good = mod.campaign(d0, "theta", runs=10, steps=30, seed=0)
    assert good["model_error_outside_W"] == 0


def test_the_remainder_is_bounded_where_the_plan_may_be(rpi_design):
    """R of the RPI tube bounds r over x̄ ∈ X ⊖ E, ū ∈ U ⊖ K E (where the tightening keeps
    the plan; a start x̄(0) = x has e = 0, r = 0) — tighter than over all of X, U. The
    premise check samples that region and holds; sampled over all of X (the wrong region)
    the same R is exceeded, so the check's region is not vacuous."""
    from lbnmpc.tube_rpi import shrunk_box
    from lbnmpc.tubes import sample_remainder

    d = rpi_design
    E = d.initial_set
    A_K = d.A + d.B @ d.K_tube
    X = d.W_region[0] if d.W_region else d.plant.X
    Xb = Box(np.maximum(X.lb, d.plant.X.lb), np.minimum(X.ub, d.plant.X.ub))
    Ub = d.plant.U
    R = d.remainder
    Eh = E.interval_hull()
    inside = sample_remainder(d.plant, A_K, d.K_tube, shrunk_box(Xb, E),
                              shrunk_box(Ub, d.K_tube @ E), Eh, 4000, seed=3)
    assert np.all(inside <= R.ub + 1e-12) and np.all(inside >= R.lb - 1e-12)
    assert d.diagnostics["checks"]["remainder_in_R"]["holds"]
    whole = sample_remainder(d.plant, A_K, d.K_tube, Xb, Ub, Eh, 4000, seed=3)
    assert np.any(whole > R.ub + 1e-12) or np.any(whole < R.lb - 1e-12)
