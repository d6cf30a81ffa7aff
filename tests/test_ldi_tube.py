"""The contraction tube's difference-inclusion sets (issue 24): exact for a linear plant,
inside the ellipsoids, ``C_k ⊕ G_k = C_(k+1)``, stored and recomputed bit for bit, and a
tube contract that fails when the sets are understated on purpose. The CSTR over ±10 K
designs with the defaults and its closed loop keeps the constraints while one binds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbnmpc.design import Design, design
from lbnmpc.design_options import VerifyOptions
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.integrity import recompute
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import cstr
from lbnmpc.reference import Reference
from lbnmpc.sets import VPolytope, Zonotope, extreme_points, set_from_doc, set_to_dict
from lbnmpc.simulation import simulate
from lbnmpc.testing import assert_tube_contains
from lbnmpc.tubes.ldi import LDITooLarge, ldi_gaps, ldi_offsets, ldi_tube

RNG = np.random.default_rng(3)
DIRS = RNG.normal(size=(64, 2))


@pytest.fixture(scope="module")
def cstr10():
    """The built-in CSTR over ±10 K with the defaults (tube="auto")."""
    return design(cstr(temperature_band=10.0), np.diag([100.0, 10.0]), 1 / 20000 ** 2, 20,
                  verification=VerifyOptions(samples=4000))


def test_one_matrix_gives_the_linear_reachable_sets_exactly():
    """With one vertex M the gaps are M^j W: their supports equal the zonotope's."""
    M = np.array([[0.9, 0.2], [-0.1, 0.8]])
    W = Zonotope(np.array([0.01, 0.0]), np.array([[0.1, 0.02], [0.0, 0.05]]))
    V = np.array([W.c + W.G @ s for s in ((-1, -1), (-1, 1), (1, -1), (1, 1))], float)
    gaps = ldi_gaps(M[None], V, 6)
    Z = W
    for G in gaps:
        np.testing.assert_allclose((DIRS @ G.T).max(axis=1), Z.support(DIRS), rtol=1e-10)
        Z = M @ Z


def test_tube_is_the_sum_of_the_gaps_and_nested():
    """C_k ⊕ G_k = C_(k+1), by supports (what Lemma 1's candidate needs)."""
    Ms = np.array([[[0.9, 0.3], [0.0, 0.7]], [[0.6, -0.2], [0.1, 0.95]]])
    V = np.array([[0.1, 0.0], [-0.05, 0.02], [0.0, -0.08]])
    gaps = ldi_gaps(Ms, V, 8)
    tube = ldi_tube(gaps)
    off = ldi_offsets(gaps, DIRS)
    for k in range(1, 9):
        np.testing.assert_allclose(tube[k].support(DIRS), off[k], rtol=1e-9, atol=1e-15)
        assert np.all(tube[k].support(DIRS) >= tube[k - 1].support(DIRS) - 1e-15)


def test_the_union_of_images_is_enclosed_and_the_cap_refuses():
    """Every image of every vertex of G_j lies in G_(j+1); too many points: LDITooLarge."""
    Ms = RNG.normal(scale=0.5, size=(5, 2, 2))
    V = RNG.normal(size=(6, 2))
    G0, G1 = ldi_gaps(Ms, V, 2)
    pts = np.einsum("vij,pj->vpi", Ms, G0).reshape(-1, 2)
    assert np.all(VPolytope(G1).contains(pts, tol=1e-12))
    with pytest.raises(LDITooLarge):
        ldi_gaps(Ms, V, 3, max_points=10)


def test_extreme_points_of_flat_and_full_clouds():
    seg = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [0.5, 1.0, 1.5]])
    assert extreme_points(seg, inflate=0.0).shape[0] == 2
    sq = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]], float)
    assert extreme_points(sq, inflate=0.0).shape[0] == 4


def test_vpolytope_round_trips_as_data():
    S = VPolytope(np.array([[0.0, 1.0], [2.0, -1.0], [0.5, 0.5]]))
    T = set_from_doc(set_to_dict(S), "tube[1]", 2, ("vpolytope",))
    assert np.array_equal(S.V, T.V) and isinstance(T, VPolytope)


def test_cstr_10K_designs_with_the_defaults(cstr10):
    """Criterion (issue 24, fixed before the run): the built-in CSTR with
    temperature_band=10 designs with the defaults. "auto" takes the contraction tube with
    its difference-inclusion sets over the model error's parallelotope; every check but
    Lemma 1's terminal step holds (that "no" is kept: the infinite tube does not fit)."""
    d = cstr10
    assert d.diagnostics["tube"]["kind"] == "contraction"
    m = d.contraction
    assert m.ldi and m.W_poly is not None
    assert isinstance(d.tube[-1], VPolytope)
    checks = d.diagnostics["checks"]
    failing = {k for k, c in checks.items() if not c["holds"]}
    assert failing == {"robust_terminal"}, failing
    assert "in W and in W_poly" in checks["W_covers_samples"]["label"]


def test_difference_inclusion_sets_lie_inside_the_ellipsoids(cstr10):
    d = cstr10
    m = dataclasses.replace(d.contraction, ldi=False)
    ell, _ = m.stage_sets(d.N)
    D = np.vstack([np.eye(2), -np.eye(2), DIRS])
    for k in range(1, d.N + 1):
        assert np.all(d.tube[k].support(D) <= ell[k].support(D) * (1 + 1e-9))
    # and much smaller where it matters: the heat input's row
    row = d.K_tube[0]
    assert d.tube[-1].support(row) < 0.8 * ell[-1].support(row)


def test_tube_contract_holds_and_fails_when_understated(cstr10):
    """Sampled error trajectories (model errors at W_poly's vertices) stay in T_k; with
    the tube's sets shrunk to 0.9 about their mean the same check fails."""
    d = cstr10
    assert_tube_contains(d, trajectories=200)
    small = []
    for T in d.tube:
        if isinstance(T, VPolytope):
            c = T.V.mean(axis=0)
            T = VPolytope(c + 0.9 * (T.V - c))
        small.append(T)
    with pytest.raises(AssertionError, match="tube contains the error trajectories"):
        assert_tube_contains(dataclasses.replace(d, tube=tuple(small)), trajectories=200)


def test_design_file_stores_and_recomputes_the_sets(cstr10, tmp_path):
    """Saved and loaded: the vertex sets, the hull's vertices and W_poly come back; the
    integrity check recomputes the tube bit for bit and names a tampered vertex set or a
    tampered hull vertex."""
    d = cstr10
    path = tmp_path / "cstr10.lbn"
    d.save(path)
    e = Design.load(path)
    assert e.contraction.ldi and np.array_equal(e.tube[-1].V, d.tube[-1].V)
    rep = recompute(e)
    assert rep.holds, rep.failed
    bad = dataclasses.replace(e, tube=e.tube[:-1] + (VPolytope(0.99 * e.tube[-1].V),))
    rep = recompute(bad)
    assert not rep.holds and any("tube[" in i.detail for i in rep.failed)
    h = e.contraction.hull
    A = h.A.copy()
    A[0] = 0.5 * (h.A_lo + h.A_hi)      # a vertex moved inside the bounds
    hull = dataclasses.replace(h, A=A)
    rep = recompute(dataclasses.replace(e, contraction=dataclasses.replace(
        e.contraction, hull=hull)))
    assert not rep.holds
    assert any("vertices" in i.detail for i in rep.failed)


def test_cstr_10K_closed_loop_keeps_the_constraints_and_binds(cstr10):
    """Criterion (issue 24, fixed before the run): a 300-step LBNMPC closed loop from a
    start 8 K off the setpoint has 0 violations and comes within 1 % of a bound. The
    start is 8 K below: 8 K above, full cooling does not stop the runaway (the plant's
    own limit: T climbs 8 → 38 K in 20 s at Q_h's lower bound). Measured, kept as
    measured: the first two steps have no feasible plan (recovery), every later one the
    guarantee."""
    d = cstr10
    p = d.plant
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(p), soft="terminal",
               reference=Reference.constant(p.x_e, p.u_e))
    res = simulate(c, p.x_e + np.array([0.0, -8.0]), 300)
    m = res.metrics()
    assert m["state_violations"] == 0 and m["input_violations"] == 0
    assert m["steps_without_guarantee"] <= 2
    rooms = np.concatenate([p.X.ub - p.x_e, p.U.ub - p.u_e])
    assert min(m["min_input_margin"] / rooms[2], m["min_state_margin"] / rooms[:2].min()) \
        <= 0.01
    assert abs(res.x[-1, 1] - p.x_e[1]) < 0.5


def test_a_first_solve_at_an_active_heat_bound_is_accepted(cstr10):
    """4 K below the setpoint the plan heats at the bound from the first step. IPOPT's
    default relaxation of bounds (1e-8 relative) put that input 4.8e-5 W past its bound,
    beyond the absolute check_tol, and the first step fell back (seen with
    bound_relax_factor removed)."""
    d = cstr10
    p = d.plant
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(p), soft="terminal",
               reference=Reference.constant(p.x_e, p.u_e))
    u = c.step(p.x_e + np.array([0.0, -4.0]), 0)
    h = c.history[0]
    assert not h.fallback and h.success, h.status
    assert u[0] <= p.U.ub[0] and u[0] == pytest.approx(p.U.ub[0], rel=1e-8)  # binds


def test_a_model_error_off_the_origin_keeps_the_plan_in_the_region():
    """Found by review: with D = [0.05, 0.06] (0 ∉ W) the sets did not contain the origin,
    the offsets went negative, X ⊖ T_k reached outside X and an error left T_2. The origin
    now joins W: every offset is >= 0 and the reviewer's trajectory stays inside."""
    from lbnmpc import Plant
    from lbnmpc.sets import Box

    p = Plant.from_discrete(
        lambda x, u, th: [0.5 * x[0] + u[0] + 0.2 * x[0] ** 3 + 0 * th[0]], nx=1, nu=1,
        ntheta=1, theta_nominal=[0.0], theta_box=Box(np.array([-1.0]), np.array([1.0])),
        X=Box(np.array([-1.0]), np.array([1.0])), U=Box(np.array([-1.0]), np.array([1.0])),
        D=Box(np.array([0.05]), np.array([0.06])), x_e=np.zeros(1), u_e=np.zeros(1))
    d = design(p, np.eye(1), np.eye(1), 5, tube="contraction",
               verification=VerifyOptions(samples=500))
    assert d.contraction.ldi
    assert np.all(d.tightening.offsets_x >= 0) and np.all(d.tightening.offsets_u >= 0)
    K = d.K_tube
    z1 = np.array([-d.tightening.X[1].h[1]])
    assert z1[0] >= -1.0
    e1 = np.array([0.06])
    e2 = (np.asarray(p.step(z1 + e1, K @ e1)).ravel() + 0.06
          - np.asarray(p.step(z1, np.zeros(1))).ravel())
    assert d.tube[2].contains(e2)
    assert_tube_contains(d, trajectories=100)


def test_extreme_points_keep_a_thin_direction():
    """Found by review: a cloud 1e-13 thick lost that direction (its support turned
    negative); each coordinate is now scaled to its range first, and what a flat direction
    holds is added back as a box."""
    P = np.array([[1, 1e-13], [1, -1e-13], [-1, 1e-13], [-1, -1e-13]], float)
    V = extreme_points(P)
    assert (V @ [0, 1.0]).max() >= 1e-13 and (V @ [0, -1.0]).max() >= 1e-13
    thin = np.c_[RNG.normal(size=40), 1e-13 * RNG.normal(size=40)] @ np.array(
        [[np.cos(0.3), np.sin(0.3)], [-np.sin(0.3), np.cos(0.3)]])
    V = extreme_points(thin)
    assert np.all((DIRS @ V.T).max(axis=1) >= (DIRS @ thin.T).max(axis=1) - 1e-15)


def test_verify_judges_lemma_1_by_the_terminal_polytope_when_there_is_one():
    """The CSTR over ±5 K: Lemma 1's terminal step holds by a robust polytope (the
    ellipsoid's conditions fail). `verify` judged the ellipsoid and said "no"; it now
    re-certifies the polytope, and a polytope enlarged by half fails it."""
    from lbnmpc.sets import HPolytope
    from lbnmpc.verify import verify_design

    d = design(cstr(temperature_band=5.0), np.diag([100.0, 10.0]), 1 / 20000 ** 2, 20,
               verification=VerifyOptions(verify=False))
    assert d.terminal_polytope is not None
    item = {c.name: c for c in verify_design(d, samples=500).checks}
    rob = item["robust terminal conditions of Lemma 1"]
    assert rob.holds and "robust terminal polytope" in rob.label
    O = d.terminal_polytope
    grown = HPolytope(O.H, 1.5 * O.h - 0.5 * O.H @ d.plant.x_e)   # 1.5x about x_e
    big = dataclasses.replace(d, terminal_polytope=grown)
    item = {c.name: c for c in verify_design(big, samples=500).checks}
    assert not item["robust terminal conditions of Lemma 1"].holds


def test_a_run_counts_model_errors_off_w_poly_as_outside_w(cstr10):
    """The contraction tube rests on W_poly (a segment), not the box around it: a run
    whose model error sits in the box but off the segment breaks the premise, and the
    run says so (it counted only the box before)."""
    d = cstr10
    p = d.plant
    W = d.W
    corner = np.array([W.ub[0], W.ub[1]])       # in the box, off the segment (signs agree)
    assert not d.contraction.W_poly.contains(corner, tol=1e-9)
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(p), soft="terminal",
               reference=Reference.constant(p.x_e, p.u_e))
    r = simulate(c, p.x_e, 5, plant=p.replace(theta_true=p.theta_nominal),
                 disturbance=np.tile(corner, (5, 1)))
    assert r.meta["model_error_outside_W"] == 5
    r = simulate(c, p.x_e, 5, plant=p.replace(theta_true=p.theta_nominal))
    assert r.meta["model_error_outside_W"] == 0
