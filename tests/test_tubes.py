"""Tubes: exact C_k, the mRPI outer bound, tightening and its errors, the model-error box W."""

import time

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbnmpc.plants import two_link_manipulator
from lbnmpc.sets import (
    Box,
    HPolytope,
    Zonotope,
    pontryagin_difference,
)
from lbnmpc.tubes import (
    EmptyTighteningError,
    bound_disturbance,
    mrpi_outer,
    reachable_tube,
    tighten,
)

PROPS = settings(max_examples=30, deadline=None)
seeds = st.integers(0, 2**32 - 1)


def stable_matrix(rng, n, rho):
    A = rng.normal(size=(n, n))
    return rho * A / np.max(np.abs(np.linalg.eigvals(A)))


def dlqr_gain(A, B, Q, R):
    """u = K x with A_K = A + B K (python-control returns the gain of u = -K x)."""
    return -np.asarray(control.dlqr(A, B, Q, R)[0])


@pytest.fixture(scope="module")
def arm():
    return two_link_manipulator()


@pytest.fixture(scope="module")
def arm_design(arm):
    A, B = arm.jacobians()
    K_tube = dlqr_gain(A, B, np.eye(4), 10 * np.eye(2))
    K_term = dlqr_gain(A, B, 3000 * np.eye(4), np.eye(2))
    return {"A": A, "B": B, "K_tube": K_tube, "K_term": K_term,
            "W": bound_disturbance(arm, zonotope=True)}


# ---------------------------------------------------------------------- C_k
@PROPS
@given(seeds, st.integers(1, 4), st.integers(0, 12))
def test_reachable_tube_is_exact_sum(seed, n, N):
    rng = np.random.default_rng(seed)
    A = stable_matrix(rng, n, rng.uniform(0.2, 1.2))  # C_k is defined for unstable A too
    W = Box(rng.uniform(-1, 0, n), rng.uniform(0, 1, n))  # off-center on purpose
    tube = reachable_tube(A, W, N)
    assert len(tube) == N + 1
    assert tube[0].n_generators == 0 and np.all(tube[0].c == 0)
    d = rng.normal(size=(40, n))
    for k, C in enumerate(tube):
        # Independent reference: Σ_j h_W((A^j)' d) with explicit matrix powers.
        ref = sum(W.support(d @ np.linalg.matrix_power(A, j)) for j in range(k)) if k else 0
        np.testing.assert_allclose(C.support(d), ref, rtol=1e-9, atol=1e-9)
    if N:
        reduced = reachable_tube(A, W, N, reduce_order=2)
        for C, R in zip(tube, reduced, strict=True):
            assert R.n_generators <= 2 * n
            assert np.all(R.support(d) >= C.support(d) - 1e-12)


@PROPS
@given(seeds, st.integers(1, 4), st.integers(0, 40), st.booleans(), st.booleans())
def test_reachable_tube_matches_one_step_recursion(seed, n, N, centered, flat):
    """The doubling construction and the lazy sequence against the plain recursion
    S <- A S, C <- C + S (as zonotopes), with zero and non-zero centers, flat W too."""
    rng = np.random.default_rng(seed)
    A = stable_matrix(rng, n, rng.uniform(0.3, 1.1))
    half = rng.uniform(0.1, 1, n)
    if flat:
        half[0] = 0.0
    W = Box.symmetric(half, None if centered else rng.uniform(-0.5, 0.5, n))
    tube = reachable_tube(A, W, N)
    Wz = W.to_zonotope()
    C, S, ref = Zonotope.point(np.zeros(n)), Wz, []
    for _ in range(N + 1):
        ref.append(C)
        C, S = C + S, A @ S
    assert len(tube) == N + 1
    for k, (Ck, Rk) in enumerate(zip(tube, ref, strict=True)):
        assert isinstance(Ck, Zonotope)
        assert Ck.G.shape == Rk.G.shape and not Ck.G.flags.writeable
        np.testing.assert_allclose(Ck.G, Rk.G, rtol=1e-12, atol=1e-14 * max(1, N))
        np.testing.assert_allclose(Ck.c, Rk.c, rtol=1e-12, atol=1e-14 * max(1, N))
        assert tube[k] is Ck and tube[k - N - 1] is Ck
    assert all(a is b for a, b in zip(tube[1::2], [tube[k] for k in range(1, N + 1, 2)],
                                      strict=True))
    with pytest.raises(IndexError):
        tube[N + 1]
    with pytest.raises(TypeError):
        tube[1.0]
    # Same values through the other public paths that read the tube.
    Wz2 = Zonotope(Wz.c, Wz.G)
    tube2 = reachable_tube(A, Wz2, N)
    for Ck, Dk in zip(tube, tube2, strict=True):
        np.testing.assert_array_equal(Ck.G, Dk.G)
        np.testing.assert_array_equal(Ck.c, Dk.c)


def test_pontryagin_difference_fast_path_matches_support():
    rng = np.random.default_rng(3)
    Z = Zonotope(rng.normal(size=3), rng.normal(size=(3, 7)))
    H = np.vstack([np.eye(3), -np.eye(3), rng.normal(size=(2, 3))])
    X = HPolytope(H, 10 + rng.uniform(size=8))
    D = X - Z
    assert type(D) is HPolytope and D.H is X.H
    np.testing.assert_array_equal(D.h, X.h - Z.support(H))
    with pytest.raises(ValueError, match="dimension mismatch"):
        X - Zonotope(np.zeros(2), np.eye(2))
    with np.errstate(over="ignore"), pytest.raises(ValueError, match="finite"):
        HPolytope(H, np.full(8, -1e308)) - Zonotope(np.zeros(3), 1e308 * np.eye(3))


@settings(max_examples=30, deadline=None)
@given(seeds, st.integers(1, 4), st.integers(0, 60), st.floats(1, 6), st.booleans())
def test_reduce_girard_matches_stable_sort(seed, n, m, order, ties):
    """The partition-based Girard split keeps exactly the generators a stable full sort
    keeps (ties by lowest index) and boxes the rest."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n, m))
    if ties and m:
        G[:, rng.integers(0, m, size=m)] = G[:, :1]  # many equal scores
        G[:, rng.integers(0, m, size=max(1, m // 4))] = 0.0
    Z = Zonotope(rng.normal(size=n), G)
    R = Z.reduce(order)
    Gn = G[:, np.any(G != 0, axis=0)]
    if Gn.shape[1] <= order * n:
        np.testing.assert_array_equal(R.G, Gn)
        return
    n_keep = int(np.floor(n * (order - 1)))
    score = np.abs(Gn).sum(axis=0) - np.abs(Gn).max(axis=0)
    idx = np.argsort(-score, kind="stable")
    keep, rest = Gn[:, idx[:n_keep]], Gn[:, idx[n_keep:]]
    boxed = np.diag(np.abs(rest).sum(axis=1))
    boxed = boxed[:, np.any(boxed != 0, axis=0)]
    np.testing.assert_array_equal(R.G[:, :keep.shape[1]], keep)
    np.testing.assert_allclose(R.G[:, keep.shape[1]:], boxed, rtol=1e-13)


def test_reachable_tube_bad_input():
    W = Box.symmetric(np.ones(4))
    with pytest.raises(ValueError, match="dimension mismatch.*3x3.*dimension 4"):
        reachable_tube(np.eye(3), W, 5)
    with pytest.raises(ValueError, match="square"):
        reachable_tube(np.ones((4, 3)), W, 5)
    with pytest.raises(ValueError, match="non-negative"):
        reachable_tube(np.eye(4), W, -1)
    with pytest.raises(TypeError, match="interval_hull"):
        reachable_tube(np.eye(4), W.to_hpolytope(), 5)


# ---------------------------------------------------------------------- mRPI
@settings(max_examples=20, deadline=None)
@given(seeds, st.integers(1, 4), st.floats(0.1, 0.7), st.sampled_from([1e-2, 1e-3]))
def test_mrpi_outer_contains_tube_and_is_invariant(seed, n, rho, eps):
    rng = np.random.default_rng(seed)
    A = stable_matrix(rng, n, rho)
    W = Box.symmetric(rng.uniform(0.1, 1, n), rng.uniform(-0.05, 0.05, n))
    r = mrpi_outer(A, W, eps=eps)
    F = r.set
    assert r.certified_rpi and r.k == 1
    d = rng.normal(size=(300, n))
    tube = reachable_tube(A, W, 2 * r.s + 10)
    for k, C in enumerate(tube):
        assert np.all(C.support(d) <= F.support(d) + 1e-12), k
    # Exact certificate for C_s ⊆ F (the LP condition finds Γ = (1-ε)·selection).
    assert tube[r.s].is_subset(F, method="lp")
    # A_K F ⊕ W ⊆ F: the LP sufficient condition (a proof), and support functions.
    AFW = A @ F + W
    assert np.all(AFW.support(d) <= F.support(d) + 1e-12)
    assert AFW.is_subset(F, method="lp", tol=1e-7)
    # Error bound: F ⊆ F_∞ ⊕ B_∞(error_bound), and C_{2s+10} is within rho^{2s+10} of F_∞.
    gap = (F.support(d) - tube[-1].support(d)) / np.abs(d).sum(axis=1)
    assert gap.max() <= r.error_bound * (1 + 1e-6) + 1e-12
    assert np.all(r.reduced.support(d) >= F.support(d) - 1e-12)


def test_mrpi_outer_manipulator_fast_and_sound(arm, arm_design):
    A, B, K = arm_design["A"], arm_design["B"], arm_design["K_term"]
    AK = A + B @ K
    assert 0.98 < np.max(np.abs(np.linalg.eigvals(AK))) < 1
    W = arm_design["W"].W  # flat: the model error only enters the velocity rows
    best = min(mrpi_outer(AK, W).seconds for _ in range(3))
    r = mrpi_outer(AK, W)
    assert best < 0.1, best
    assert 500 < r.s < 5000
    assert r.k == 2 and not r.certified_rpi  # flat W: the k-step version of the theorem
    assert r.reduced.n_generators <= 10 * 4
    rng = np.random.default_rng(1)
    d = rng.normal(size=(2000, 4))
    F = r.set
    tube = reachable_tube(AK, W, 3 * r.s)
    for k in (1, 7, 50, r.s, 3 * r.s):
        assert np.all(tube[k].support(d) <= F.support(d) + 1e-12)
    gap = (F.support(d) - tube[-1].support(d)) / np.abs(d).sum(axis=1)
    assert gap.max() <= r.error_bound
    # Not certified by the construction, but invariance holds in sampled directions.
    assert np.all((AK @ F + W).support(d) <= F.support(d) + 1e-12)
    assert np.all(r.reduced.support(d) >= F.support(d) - 1e-12)
    # With a full-dimensional W the original theorem applies.
    Wfull = W + Box.symmetric(1e-4 * np.ones(4))
    rf = mrpi_outer(AK, Wfull)
    assert rf.certified_rpi and rf.seconds < 0.1


def test_mrpi_outer_bad_input():
    W = Box.symmetric(np.ones(2))
    with pytest.raises(ValueError, match="spectral radius is 1 >= 1"):
        mrpi_outer(np.array([[1.0, 0.1], [0.0, 0.5]]), W)
    with pytest.raises(ValueError, match="spectral radius"):
        mrpi_outer(np.array([[0.0, 2.0], [-2.0, 0.0]]), W)
    with pytest.raises(ValueError, match="eps"):
        mrpi_outer(0.5 * np.eye(2), W, eps=1.5)
    with pytest.raises(ValueError, match="dimension mismatch"):
        mrpi_outer(0.5 * np.eye(3), W)
    with pytest.raises(ValueError, match="interior"):
        mrpi_outer(0.5 * np.eye(2), Box([0.0, -1], [1.0, 1]))
    with pytest.raises(ValueError, match="flat"):
        mrpi_outer(0.5 * np.eye(2), Box([0.0, -1], [0.0, 1]))
    with pytest.raises(ValueError, match="max_terms"):
        mrpi_outer(0.9999 * np.eye(2), W, max_terms=100)


# ---------------------------------------------------------------------- tightening
def test_tightened_sets_nonempty_at_paper_horizon(arm, arm_design):
    A, B, K = arm_design["A"], arm_design["B"], arm_design["K_tube"]
    W = arm_design["W"].W
    tube = reachable_tube(A + B @ K, W, 7)
    T = tighten(arm.X, arm.U, K, tube, state_names=arm.state_names,
                input_names=arm.input_names)
    assert T.N == 7 and len(T.X) == len(T.U) == 8
    assert np.all(T.margins > 0)
    for k in range(8):
        assert not T.X[k].is_empty() and not T.U[k].is_empty()
        exact = pontryagin_difference(arm.X, tube[k])
        np.testing.assert_allclose(T.X[k].h, exact.h, atol=1e-14)
        Hu = arm.U.to_hpolytope()
        np.testing.assert_allclose(T.offsets_u[k], tube[k].support(Hu.H @ K), atol=1e-14)
    assert np.all(np.diff(T.offsets_x, axis=0) >= 0)  # C_k grows: 0 ∈ W
    np.testing.assert_array_equal(T.offsets_x[0], 0)
    # The terminal gain is feasible too on this (|q̇| <= 1) region, with less room.
    Kt = arm_design["K_term"]
    Tt = tighten(arm.X, arm.U, Kt, reachable_tube(A + B @ Kt, W, 7))
    assert np.all(Tt.margins > 0)


@PROPS
@given(seeds, st.integers(1, 4), st.integers(1, 3))
def test_tightening_matches_pontryagin_on_polytopes(seed, n, nu):
    rng = np.random.default_rng(seed)
    H = np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(3, n))])
    X = HPolytope(H, 3 + rng.uniform(0, 1, H.shape[0]))
    U = Box.symmetric(10 * np.ones(nu))
    K = 0.1 * rng.normal(size=(nu, n))
    tube = reachable_tube(stable_matrix(rng, n, 0.5), Box.symmetric(0.1 * np.ones(n)), 5)
    T = tighten(X, U, K, tube)
    for k, C in enumerate(tube):
        np.testing.assert_allclose(T.X[k].h, (X - C).h, atol=1e-12)
        np.testing.assert_allclose(T.U[k].h, (U - K @ C).h, atol=1e-12)
        assert abs(T.margins[k, 0] - T.X[k].chebyshev_center()[1]) < 1e-7


def test_empty_tightening_names_constraint_stage_and_shortfall(arm, arm_design):
    A, B, K = arm_design["A"], arm_design["B"], arm_design["K_term"]
    W = Box.symmetric([0, 0, 0.019, 0.17])  # |q̇| <= 3 region, as in DESIGN.md
    tube = reachable_tube(A + B @ K, W, 7)
    with pytest.raises(EmptyTighteningError) as info:
        tighten(arm.X, arm.U, K, tube, state_names=arm.state_names,
                input_names=arm.input_names)
    err = info.value
    msg = str(err)
    assert isinstance(err, ValueError)
    assert err.kind == "input" and 1 <= err.stage <= 7
    assert f"U ⊖ K_tube C_{err.stage}" in msg and f"stage k={err.stage}" in msg
    assert "tau1" in err.constraints and "input tau1 (coordinate 0)" in msg
    hw = tube[err.stage].support(np.array([K[0], -K[0]]))
    assert err.shortfall == pytest.approx(hw.sum() - 10, rel=1e-9)
    assert f"short by {err.shortfall:.6g}" in msg
    for knob in ("smaller region", "K_tube", "Θ", "shorter horizon N", "Ts"):
        assert knob in msg
    # A state constraint fails first when the state box is the tight one.
    X = Box.symmetric([np.pi / 2, np.pi / 2, 0.05, 1.0])
    with pytest.raises(EmptyTighteningError, match=r"X ⊖ C_\d.*state q1_dot \(coordinate 2\)"):
        tighten(X, arm.U, arm_design["K_tube"], reachable_tube(
            A + B @ arm_design["K_tube"], W, 7), state_names=arm.state_names)


def test_empty_tightening_of_polytope_reports_rows():
    X = HPolytope([[1.0, 0], [-1.0, 0], [0, 1.0], [0, -1.0], [1.0, 1.0]], [1, 1, 1, 1, 1.5])
    tube = [Zonotope.point(np.zeros(2)), Box.symmetric([0.8, 0.3]).to_zonotope(),
            Box.symmetric([1.2, 0.3]).to_zonotope()]
    with pytest.raises(EmptyTighteningError) as info:
        tighten(X, Box.symmetric([1.0]), np.zeros((1, 2)), tube)
    err = info.value
    assert err.kind == "state" and err.stage == 2
    assert "row 0" in str(err) and "row 1" in str(err)
    assert err.shortfall == pytest.approx(0.2, rel=1e-6)  # each side relaxed by (2·1.2 - 2)/2


def test_tighten_bad_input(arm_design):
    tube = reachable_tube(0.5 * np.eye(4), Box.symmetric(0.01 * np.ones(4)), 3)
    U = Box.symmetric(np.ones(2))
    with pytest.raises(ValueError, match="dimension mismatch.*K_tube is 2x3"):
        tighten(Box.symmetric(np.ones(4)), U, np.zeros((2, 3)), tube)
    with pytest.raises(ValueError, match="X has dimension 3, expected 4"):
        tighten(Box.symmetric(np.ones(3)), U, np.zeros((2, 4)), tube)
    with pytest.raises(ValueError, match="U has dimension 3, expected 2"):
        tighten((-1, 1), Box.symmetric(np.ones(3)), np.zeros((2, 4)), tube)
    with pytest.raises(ValueError, match="at least C_0"):
        tighten((-1, 1), U, np.zeros((2, 4)), [])
    T = tighten((-1, 1), (-1, 1), np.zeros((2, 4)), tube)  # (lo, hi) pairs broadcast
    assert T.X[0].dim == 4 and T.U[0].dim == 2


# ---------------------------------------------------------------------- W
def test_disturbance_bound_covers_sampled_model_errors(arm, arm_design):
    db = arm_design["W"]
    W = db.W
    assert db.method == "optimize" and db.n_starts > 0 and db.margin == 0.05
    np.testing.assert_array_equal(W.radius[:2], 0)  # θ only enters the velocity rows
    assert np.all(db.raw_bound.ub >= db.sampled_hi) and np.all(db.raw_bound.lb <= db.sampled_lo)
    np.testing.assert_allclose(W.ub, db.raw_bound.ub * 1.05)
    v = db.validate(arm, n=20000, seed=11)
    assert v.all_inside and v.n_outside == 0 and v.worst_excess == 0
    assert np.nanmax(v.utilization) > 0.85  # the bound is not loose either
    # The region the loop visits is the knob: |q̇| <= 0.5 shrinks W.
    X = Box(arm.X.lb * [1, 1, 0.5, 0.5], arm.X.ub * [1, 1, 0.5, 0.5])
    small = bound_disturbance(arm, X=X, n_samples=5000, n_starts=4)
    assert np.all(small.W.ub[2:] < 0.75 * W.ub[2:])
    assert small.validate(arm, n=5000, seed=2).all_inside


def test_disturbance_bound_adds_D_and_respects_theta_box(arm):
    D = Box.symmetric([1e-3, 1e-3, 2e-3, 2e-3])
    base = bound_disturbance(arm, method="sample", n_samples=4000, margin=0)
    withD = bound_disturbance(arm.replace(D=D), method="sample", n_samples=4000, margin=0)
    np.testing.assert_allclose(withD.W.ub, base.W.ub + D.ub)
    np.testing.assert_allclose(withD.W.lb, base.W.lb + D.lb)
    assert withD.validate(arm.replace(D=D), n=4000).all_inside
    # θ0 at the box center and Θ shrunk around it: W scales with the box.
    t0 = arm.theta_nominal
    narrow = bound_disturbance(arm, theta_box=Box(t0 - 0.1, t0 + 0.1), method="sample",
                               n_samples=4000, margin=0)
    wide = bound_disturbance(arm, theta_box=Box(t0 - 0.2, t0 + 0.2), method="sample",
                             n_samples=4000, margin=0)
    np.testing.assert_allclose(wide.W.ub, 2 * narrow.W.ub, rtol=1e-12)


def test_disturbance_bound_bad_input(arm):
    with pytest.raises(ValueError, match="bounded"):
        bound_disturbance(arm, X=HPolytope([[1.0, 0, 0, 0]], [1.0]))
    with pytest.raises(ValueError, match="X has dimension 2, expected 4"):
        bound_disturbance(arm, X=Box.symmetric([1, 1]))
    with pytest.raises(ValueError, match="method"):
        bound_disturbance(arm, method="magic")
    with pytest.raises(ValueError, match="theta_box"):
        bound_disturbance(arm.replace(theta_box=None))
    with pytest.raises(ValueError, match="margin"):
        bound_disturbance(arm, margin=-0.1)


def test_full_design_chain_timing(arm, arm_design):
    """W → C_k → tightening for the manipulator is interactive-speed."""
    t = time.perf_counter()
    A, B, K = arm_design["A"], arm_design["B"], arm_design["K_tube"]
    tube = reachable_tube(A + B @ K, arm_design["W"].W, 100)
    tighten(arm.X, arm.U, K, tube)
    assert time.perf_counter() - t < 0.5


def test_tighten_rejects_unbounded_tube_set():
    half = HPolytope([[1.0, 0.0]], [1.0])
    with pytest.raises(ValueError, match="C_1 must be bounded"):
        tighten(Box.symmetric([1, 1]), (-1, 1), np.zeros((1, 2)),
                [Zonotope.point([0.0, 0.0]), half])


# ---------------------------------------------------------------------- certified W
def test_interval_bound_certifies_the_optimized_one(arm, arm_design):
    opt = arm_design["W"]
    cert = bound_disturbance(arm, method="interval", n_samples=4000)
    assert cert.certified and not opt.certified and cert.method == "interval"
    # The enclosure is an upper bound of the attained values and close to the optimum.
    assert np.all(cert.raw_bound.ub >= opt.raw_bound.ub - 1e-15)
    assert np.all(cert.raw_bound.lb <= opt.raw_bound.lb + 1e-15)
    np.testing.assert_allclose(cert.raw_bound.ub, opt.raw_bound.ub, rtol=2e-3)
    assert np.all(cert.gap >= 0) and np.all(cert.gap <= 1e-3 * np.abs(cert.raw_bound.ub) + 1e-15)
    assert cert.validate(arm, n=5000, seed=4).all_inside


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_interval_arithmetic_encloses_the_graph(seed):
    import casadi as ca

    from lbnmpc.tubes.interval import interval_eval

    x = ca.SX.sym("x", 3)
    expr = ca.vertcat(
        ca.sin(x[0]) * ca.cos(x[1]) / (2 + x[2] ** 2) - ca.tanh(x[0] * x[2]),
        ca.exp(0.3 * x[1]) + ca.sqrt(1 + ca.fabs(x[0])) - ca.log(3 + x[2]) * ca.atan(x[1]),
        2 * x[0] - 1 / (5 + x[1]) + ca.sin(4 * x[2]) ** 2)
    f = ca.Function("f", [x], [expr])
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1.5, 1.5, (3, 20))
    r = rng.uniform(0, 1.5, (3, 20))
    (lo, hi), = interval_eval(f, [c - r], [c + r])
    for b in range(20):
        pts = rng.uniform(c[:, b] - r[:, b], c[:, b] + r[:, b], (200, 3))
        vals = np.asarray(f.map(200)(pts.T)).T
        assert np.all(vals >= lo[:, b] - 1e-12) and np.all(vals <= hi[:, b] + 1e-12)


def test_interval_arithmetic_refuses_unknown_operations():
    import casadi as ca

    from lbnmpc.tubes.interval import interval_eval

    x = ca.SX.sym("x")
    with pytest.raises(NotImplementedError, match="OP_FLOOR"):
        interval_eval(ca.Function("f", [x], [ca.floor(x)]), [np.zeros((1, 1))],
                      [np.ones((1, 1))])


def test_parallelotope_W_is_valid_and_tighter(arm, arm_design):
    db = arm_design["W"]
    Wz = db.W_zonotope
    assert isinstance(Wz, Zonotope) and Wz.n_generators == 2
    np.testing.assert_allclose(np.abs(db.zonotope_directions @ db.zonotope_directions.T),
                               np.eye(2), atol=1e-12)
    v = db.validate(arm, n=20000, seed=12)
    assert v.all_inside and v.all_inside_zonotope
    assert Wz.is_subset(Box(db.W.lb * 1.5, db.W.ub * 1.5))
    # The velocity errors are correlated, so K·W is much smaller for the parallelotope.
    K = arm_design["K_term"]
    box_u = Box.symmetric(np.ones(2)).to_hpolytope().H @ K
    assert np.all((K @ Wz).support(np.eye(2)) < (K @ db.W).support(np.eye(2)))
    assert Wz.support(box_u[0]) < 0.3 * db.W.support(box_u[0])
    # |q̇| <= 3 with the terminal gain: empty with the box W, feasible with the parallelotope.
    fast = two_link_manipulator(velocity_limit=3.0)
    b3 = bound_disturbance(fast, n_samples=5000, n_starts=3, zonotope=True)
    A, B = arm_design["A"], arm_design["B"]
    with pytest.raises(EmptyTighteningError):
        tighten(fast.X, fast.U, K, reachable_tube(A + B @ K, b3.W, 7))
    T = tighten(fast.X, fast.U, K, reachable_tube(A + B @ K, b3.W_zonotope, 7))
    assert np.all(T.margins > 0)
    assert b3.validate(fast, n=5000, seed=3).all_inside_zonotope


def test_the_parallelotope_W_is_computed_only_on_request(arm):
    """design() uses the box W alone, so bound_disturbance skips the parallelotope (as
    costly again as the box) unless asked; the box is the same either way."""
    plain = bound_disturbance(arm, method="sample", n_samples=3000)
    both = bound_disturbance(arm, method="sample", n_samples=3000, zonotope=True)
    assert plain.W_zonotope is None and plain.zonotope_directions is None
    assert plain.zonotope_raw is None and isinstance(both.W_zonotope, Zonotope)
    np.testing.assert_array_equal(plain.W.lb, both.W.lb)
    np.testing.assert_array_equal(plain.W.ub, both.W.ub)
    assert plain.validate(arm, n=2000, seed=5).all_inside_zonotope is None


def test_tighten_old_keyword_K_warns(arm):
    tube = reachable_tube(0.5 * np.eye(4), Box.symmetric(0.01 * np.ones(4)), 2)
    Kt = np.zeros((2, 4))
    with pytest.warns(DeprecationWarning, match="K_tube"):
        old = tighten(arm.X, arm.U, K=Kt, tube=tube)
    new = tighten(arm.X, arm.U, K_tube=Kt, tube=tube)
    np.testing.assert_array_equal(old.offsets_x, new.offsets_x)
    with pytest.raises(TypeError, match="both K_tube and the deprecated K"):
        tighten(arm.X, arm.U, Kt, tube, K=Kt)


def test_empty_tightened_set_message_names_set_state_bound_and_knobs(arm):
    # issue 13: the message names X ⊖ C_k (not X), the state by name, the user's own bound,
    # what the tube takes off it, and the knobs N, the region of W, Q_tube/R_tube, Θ
    X = Box.symmetric([np.pi / 2, np.pi / 2, 0.05, 1.0])
    tube = [Zonotope.point(np.zeros(4)), Box.symmetric([0, 0, 0.03, 0.1]).to_zonotope(),
            Box.symmetric([0, 0, 0.06, 0.2]).to_zonotope()]
    with pytest.raises(EmptyTighteningError) as info:
        tighten(X, arm.U, np.zeros((2, 4)), tube, state_names=arm.state_names)
    msg = str(info.value)
    assert "the tightened state set X ⊖ C_2 is empty at stage k=2" in msg
    assert "state q1_dot" in msg and "facet" not in msg
    assert "the original bound X says -0.05 <= q1_dot <= 0.05" in msg
    assert "the tube takes 0.06 off the upper" in msg
    for knob in ("horizon N", "W_region_x", "Q_tube / R_tube", "theta_box"):
        assert knob in msg
    # a polytope's rows are written with the names too
    P = HPolytope([[0, 0, 1.0, 0], [0, 0, -1.0, 0], [0, 0, 1.0, 1.0]], [0.05, 0.05, 2.0])
    with pytest.raises(EmptyTighteningError, match=r"X ⊖ C_2.*row 0: X says q1_dot <= 0\.05"):
        tighten(P, arm.U, np.zeros((2, 4)), tube, state_names=arm.state_names)


def test_remainder_samples_are_the_remainder_function():
    """The sampler evaluates f's difference in CasADi and the linear parts (K_tube e,
    A_K e) with numpy: its values must be those of ``remainder_function`` at the same
    points (a dropped or transposed linear term shows here)."""
    import casadi as ca

    from lbnmpc.plants.chain import pendulum_chain
    from lbnmpc.sets import Box
    from lbnmpc.tubes import remainder_function
    from lbnmpc.tubes.remainder_bound import RemainderSearch

    plant = pendulum_chain(3)
    rng = np.random.default_rng(3)
    A_K = rng.normal(size=(plant.nx, plant.nx))
    K = rng.normal(size=(plant.nu, plant.nx))
    X = Box(-np.ones(plant.nx), np.ones(plant.nx))
    U = Box(-2 * np.ones(plant.nu), 2 * np.ones(plant.nu))
    E = Box(-0.3 * np.ones(plant.nx), 0.2 * np.ones(plant.nx))
    search = RemainderSearch(plant, A_K, K, X, U, n_samples=500, n_starts=1, seed=0,
                             max_boxes=100)
    lo, hi = search.sample(E)
    es, _, _ = search._last
    r = np.asarray(remainder_function(plant, A_K, K).map(500)(
        search.xs.T, search.us.T, ca.DM(es.T))).T
    r[:, search.affine] = 0.0
    scale = np.abs(r).max()
    np.testing.assert_allclose(lo, r.min(axis=0), atol=1e-12 * scale)
    np.testing.assert_allclose(hi, r.max(axis=0), atol=1e-12 * scale)
