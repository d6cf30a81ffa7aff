"""Terminal ingredients: eqs. (7)-(9), the level α, invariance, the LMI design, bad input."""

import json
import time

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from lbnmpc.plants import chen_allgower, two_link_manipulator
from lbnmpc.sets import Box, HPolytope
from lbnmpc.terminal import (
    TerminalSet,
    constraint_level,
    decrease_function,
    design_terminal,
    linearize,
    lmi_terminal,
    lqr_gain,
    lyapunov_residual,
    terminal_level,
    terminal_penalty,
)

Q_ARM = 3000 * np.eye(4)
#: The paper's τ: these tests check the behaviour at it (the default is default_tau(Q)).
TAU_PAPER = 1e-6
R_ARM = np.eye(2)
PAPER_A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, -4.62, 2.59], [0, 0, 10.32, -23.39]])
PAPER_B = np.array([[0, 0], [0, 0], [0.34, -0.75], [-0.75, 6.78]])
HUGE_U = Box(-1e9 * np.ones(2), 1e9 * np.ones(2))


@pytest.fixture(scope="module")
def arm():
    return two_link_manipulator()


@pytest.fixture(scope="module")
def arm_lqr(arm):
    t0 = time.perf_counter()
    T = design_terminal(arm, Q_ARM, R_ARM, tau=TAU_PAPER)
    T.settings["test_seconds"] = time.perf_counter() - t0
    return T


@pytest.fixture(scope="module")
def arm_lmi(arm):
    return design_terminal(arm, Q_ARM, R_ARM, method="lmi", tau=TAU_PAPER)


@pytest.fixture(scope="module")
def arm_constraint_bound(arm):
    # τ = 100 leaves the nonlinear remainder room, so the input facet sets α
    return design_terminal(arm, Q_ARM, R_ARM, tau=100.0)


@pytest.fixture(scope="module")
def ca():
    return chen_allgower()


@pytest.fixture(scope="module")
def ca_design(ca):
    return design_terminal(ca, 0.5 * np.eye(2), np.eye(1), time="continuous", kappa=0.95)


def _ball(n, k, rng, alpha, P, x_e, boundary_fraction=0.5):
    g = rng.standard_normal((k, n))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    k_in = int(k * (1 - boundary_fraction))
    g[:k_in] *= rng.random((k_in, 1)) ** (1 / n)
    M = np.linalg.inv(np.linalg.cholesky(P)).T
    return x_e + np.sqrt(alpha) * g @ M.T


# ------------------------------------------------------------------ eqs. (7), (8)
def test_linearize_is_AD_jacobian_and_reproduces_paper_A_B(arm):
    A, B = linearize(arm, theta=arm.theta_true, time="continuous")
    np.testing.assert_allclose(np.round(A, 2), PAPER_A, atol=1e-12)
    np.testing.assert_allclose(np.round(B, 2), PAPER_B, atol=1e-12)
    Ad, Bd = linearize(arm)
    Ac, Bc = linearize(arm, time="continuous")
    np.testing.assert_allclose(Ad, np.eye(4) + arm.Ts * Ac, atol=1e-12)
    np.testing.assert_allclose(Bd, arm.Ts * Bc, atol=1e-12)


def test_lqr_sign_convention(arm):
    A, B = linearize(arm)
    K = lqr_gain(A, B, Q_ARM, R_ARM)
    Kc, _, _ = control.dlqr(A, B, Q_ARM, R_ARM)
    np.testing.assert_allclose(K, -Kc)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1
    Ac, Bc = linearize(arm, time="continuous")
    Kct = lqr_gain(Ac, Bc, Q_ARM, R_ARM, time="continuous")
    assert np.max(np.linalg.eigvals(Ac + Bc @ Kct).real) < 0


def test_eq8_residual(arm_lqr, arm_lmi):
    T = arm_lqr
    A_K = T.A + T.B @ T.K
    res = A_K.T @ T.P @ A_K - T.P + T.Q + T.K.T @ T.R @ T.K + T.tau * np.eye(4)
    assert np.abs(res).max() / np.abs(T.P).max() < 1e-8
    assert lyapunov_residual(T.A, T.B, T.K, T.Q, T.R, T.P, tau=T.tau) < 1e-8
    # the LMI's P meets eq. (8) as an inequality, exactly after the polish
    L = arm_lmi
    A_K = L.A + L.B @ L.K
    res = A_K.T @ L.P @ A_K - L.P + L.Q + L.K.T @ L.R @ L.K + L.tau * np.eye(4)
    assert np.linalg.eigvalsh(0.5 * (res + res.T)).max() <= 1e-9 * np.abs(L.P).max()


def test_continuous_penalty_reproduces_chen_allgower(ca_design):
    T = ca_design
    np.testing.assert_allclose(T.P, [[16.5926, 11.5926], [11.5926, 16.5926]], atol=1e-3)
    assert lyapunov_residual(T.A, T.B, T.K, T.Q, T.R, T.P, kappa=0.95,
                             time="continuous") < 1e-10


# ------------------------------------------------------------------ α: (i) and (ii)
def test_sampled_points_of_omega_meet_i_and_ii(arm, arm_lqr, arm_lmi, arm_constraint_bound):
    rng = np.random.default_rng(123)
    for T in (arm_lqr, arm_lmi, arm_constraint_bound):
        pts = _ball(4, 20_000, rng, T.alpha, T.P, T.x_e)
        assert np.all(arm.X.contains(pts, tol=1e-12))
        assert np.all(arm.U.contains(T.feedback(pts), tol=1e-9))
        F = decrease_function(arm, T.P, T.K, T.Q, T.R).map(pts.shape[0])
        d = np.asarray(F(pts.T)).ravel()
        assert d.max() <= T.level.settings["vtol"] * T.alpha, (T.settings["method"], d.max())


def _max_decrease_on_sphere(F, P, x_e, alpha, n, rng, k=20_000):
    """Independent search: dense boundary samples + SLSQP from the best of them."""
    M = np.linalg.inv(np.linalg.cholesky(P)).T
    g = rng.standard_normal((k, n))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    X = x_e + np.sqrt(alpha) * g @ M.T
    d = np.asarray(F.map(k)(X.T)).ravel()
    best = d.max()
    for j in np.argsort(d)[::-1][:5]:
        def f(y):
            return -float(F(x_e + np.sqrt(alpha) * M @ y))
        r = minimize(f, g[j], method="SLSQP",
                     constraints=[{"type": "ineq", "fun": lambda y: 1 - y @ y}],
                     options={"ftol": 1e-16, "maxiter": 200})
        y = r.x / max(1.0, np.linalg.norm(r.x))
        best = max(best, -f(y))
    return best


def test_alpha_not_needlessly_small_where_decrease_binds(arm, arm_lqr):
    T = arm_lqr
    assert T.level.binding == "decrease"
    assert T.level.decrease_violated_at <= 1.0011 * T.alpha
    F = decrease_function(arm, T.P, T.K, T.Q, T.R)
    worst = _max_decrease_on_sphere(F, T.P, T.x_e, 1.05 * T.alpha, 4, np.random.default_rng(7))
    assert worst > T.level.settings["vtol"] * 1.05 * T.alpha


def test_alpha_touches_binding_facet_where_constraints_bind(arm_constraint_bound, arm_lmi):
    for T in (arm_constraint_bound, arm_lmi):
        lev = T.level
        assert lev.binding == "constraints" and lev.binding_facet
        Pinv = np.linalg.inv(T.P)
        name = lev.binding_facet
        X, U = arm_constraint_bound.settings["X"], arm_constraint_bound.settings["U"]
        Hx = np.vstack([np.eye(4), -np.eye(4)])
        hx = np.concatenate([X["ub"], np.negative(X["lb"])])
        Hu = np.vstack([np.eye(2), -np.eye(2)]) @ T.K
        hu = np.concatenate([U["ub"], np.negative(U["lb"])])
        names = [n for n, _ in lev.facet_alphas]
        i = names.index(name)
        H, h = (Hx[i], hx[i]) if i < 8 else (Hu[i - 8], hu[i - 8])
        support = H @ T.x_e + np.sqrt(T.alpha * H @ Pinv @ H)
        assert abs(support - h) <= 1e-6 * max(1, abs(h))


def test_constraint_level_closed_form_against_hpolytope():
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    K = np.array([[-1.0, -0.5]])
    X = HPolytope(np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([1.0, 2.0, 2.0]))
    a, facet, per = constraint_level(P, K, X, Box(np.array([-0.5]), np.array([0.5])))
    Pinv = np.linalg.inv(P)
    want = min(1.0 / (np.array([1, 1]) @ Pinv @ np.array([1, 1])),
               0.25 / (K @ Pinv @ K.T).item())
    # constraint_level keeps ROUNDING_ROOM (relative 1e-9) off the closed form.
    assert want * (1 - 2e-9) <= a <= want
    # U binds (0.25/(K P⁻¹ K') < 1/(1' P⁻¹ 1)); both U facets tie, the first one is named
    assert facet == "U: u1 <= 0.5"
    assert dict(per)[facet] == a
    assert len(per) == 5


def test_ellipsoid_halfwidths_and_contains(arm_lmi):
    T = arm_lmi
    hw = T.ellipsoid_halfwidths()
    pts = _ball(4, 50_000, np.random.default_rng(1), T.alpha, T.P, T.x_e, boundary_fraction=1)
    assert np.all(np.abs(pts - T.x_e).max(axis=0) <= hw * (1 + 1e-12))
    assert np.all(np.abs(pts - T.x_e).max(axis=0) >= 0.95 * hw)
    assert T.contains(pts, tol=1e-12).shape == (50_000,)
    assert T.contains(T.x_e) is True or T.contains(T.x_e) == np.True_
    assert not T.contains(T.x_e + 1.01 * hw[0] * np.eye(4)[0])


# ------------------------------------------------------------------ invariance
def test_verify_invariance_passes_on_designed_omega(arm, arm_lqr, arm_lmi):
    for T in (arm_lqr, arm_lmi):
        rep = T.verify_invariance(arm, n_samples=20_000)
        assert rep.passed, rep
        assert rep.worst_margin < 0 and rep.n_outside == 0 and rep.n_not_decreasing == 0
        assert rep.n_input_violations == 0 and rep.n_starts > 0


def test_verify_invariance_fails_for_too_large_alpha(arm, arm_lqr, arm_lmi):
    # the LMI region already fills X: 100 x α leaves the region of nonlinear invariance
    rep = arm_lmi.with_alpha(100 * arm_lmi.alpha).verify_invariance(arm, U=HUGE_U)
    assert not rep.passed and rep.n_outside > 0 and rep.worst_margin > 0
    # the LQR level is set by (ii), far inside the invariant region; 100 x the input-facet
    # level makes κ_f leave U
    big = arm_lqr.with_alpha(100 * arm_lqr.level.alpha_constraints)
    rep = big.verify_invariance(arm, n_samples=5000)
    assert not rep.passed and rep.n_input_violations > 0


# ------------------------------------------------------------------ continuous time
def test_continuous_chen_allgower_alpha_matches_independent_sampling(ca_design):
    T = ca_design
    assert T.level.binding == "decrease"
    assert 0.6 < T.alpha < 0.8  # published: about 0.7
    mu, kappa, P, K = 0.5, 0.95, T.P, T.K
    A_K = np.array([[0.0, 1.0], [1.0, 0.0]]) + np.array([[mu], [mu]]) @ K

    def g(x):  # x: (k, 2); closed form of x'Pφ − κ x'Px, written independently
        u = x @ K.T
        f = np.column_stack([x[:, 1] + u[:, 0] * (mu + (1 - mu) * x[:, 0]),
                             x[:, 0] + u[:, 0] * (mu - 4 * (1 - mu) * x[:, 1])])
        phi = f - x @ A_K.T
        return np.einsum("ij,jk,ik->i", x, P, phi) - kappa * np.einsum("ij,jk,ik->i", x, P, x)

    t = np.linspace(0, 2 * np.pi, 4001)
    M = np.linalg.inv(np.linalg.cholesky(P)).T
    circle = np.column_stack([np.cos(t), np.sin(t)]) @ M.T
    radii = np.linspace(0.01, 1, 100)

    def worst(a):
        return max(g(np.sqrt(a) * r * circle).max() for r in radii)

    lo, hi = 0.1, 5.0  # independent bisection on the grid
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if worst(mid) > 0 else (mid, hi)
    assert T.alpha == pytest.approx(lo, rel=2e-3)
    assert worst(T.alpha) <= 1e-12
    assert T.level.alpha_constraints > T.alpha  # |u| <= 2 does not bind here


def test_continuous_invariance_and_inputs(ca, ca_design):
    rep = ca_design.verify_invariance(ca, n_samples=20_000)
    assert rep.passed and rep.worst_margin < 0


# ------------------------------------------------------------------ LMI vs LQR
def test_lmi_region_at_least_as_large_under_linear_constraints(arm):
    A, B = linearize(arm)
    K = lqr_gain(A, B, Q_ARM, R_ARM)
    P = terminal_penalty(A, B, K, Q_ARM, R_ARM, tau=TAU_PAPER)
    a_lqr, _, _ = constraint_level(P, K, arm.X, arm.U)
    vol_lqr = np.sqrt(np.linalg.det(a_lqr * np.linalg.inv(P)))
    res = lmi_terminal(A, B, Q_ARM, R_ARM, arm.X, arm.U, tau=TAU_PAPER)
    a_lmi, _, _ = constraint_level(res.P, res.K, arm.X, arm.U)
    vol_lmi = np.sqrt(np.linalg.det(a_lmi * np.linalg.inv(res.P)))
    assert vol_lmi >= vol_lqr
    assert vol_lmi > 1e3 * vol_lqr  # not marginal: the dlqr gain is aggressive
    # with γ fixed to the LQR level, the LQR design is feasible: the SDP can only do better
    fixed = lmi_terminal(A, B, Q_ARM, R_ARM, arm.X, arm.U, gamma=a_lqr, decay=0.0,
                         tau=TAU_PAPER)
    assert fixed.volume >= vol_lqr * (1 - 1e-6)


# ------------------------------------------------------------------ serialization, speed
def test_to_dict_from_dict_roundtrip(arm_lqr):
    d = json.loads(json.dumps(arm_lqr.to_dict()))
    T = TerminalSet.from_dict(d)
    for k in ("A", "B", "K", "P", "Q", "R", "x_e", "u_e"):
        np.testing.assert_array_equal(getattr(T, k), getattr(arm_lqr, k))
    assert T.alpha == arm_lqr.alpha and T.level.binding == arm_lqr.level.binding
    np.testing.assert_array_equal(T.level.worst_point, arm_lqr.level.worst_point)


def test_design_time_budget(arm_lqr):
    # the benchmark measures it properly; this guards against a gross regression
    assert arm_lqr.settings["test_seconds"] < 10.0


# ------------------------------------------------------------------ bad input
def test_not_stabilizable_names_the_mode():
    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match=r"not stabilizable.*λ = 2"):
        lqr_gain(A, B, np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="not stabilizable"):
        lmi_terminal(A, B, np.eye(2), np.eye(1), Box(-np.ones(2), np.ones(2)))
    # an uncontrollable *stable* mode is fine
    lqr_gain(np.diag([0.5, 2.0]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_weights_and_shapes_are_checked(arm):
    A, B = linearize(arm)
    with pytest.raises(ValueError, match="Q must be positive semidefinite"):
        lqr_gain(A, B, -np.eye(4), R_ARM)
    with pytest.raises(ValueError, match="R must be positive definite"):
        lqr_gain(A, B, Q_ARM, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="B must have 4 rows"):
        lqr_gain(A, B[:3], Q_ARM, R_ARM)
    with pytest.raises(ValueError, match="A must be square"):
        lqr_gain(A[:3], B, Q_ARM, R_ARM)
    with pytest.raises(ValueError, match="time must be"):
        lqr_gain(A, B, Q_ARM, R_ARM, time="hybrid")


def test_tau_must_be_positive(arm):
    A, B = linearize(arm)
    K = lqr_gain(A, B, Q_ARM, R_ARM)
    for tau in (0.0, -1.0):
        with pytest.raises(ValueError, match="tau must be finite and > 0"):
            terminal_penalty(A, B, K, Q_ARM, R_ARM, tau=tau)
    with pytest.raises(ValueError, match="not Schur stable"):
        terminal_penalty(A, B, np.zeros((2, 4)) + 100, Q_ARM, R_ARM)


def test_kappa_range_is_checked(ca):
    A, B = linearize(ca, time="continuous")
    K = lqr_gain(A, B, 0.5 * np.eye(2), np.eye(1), time="continuous")
    kmax = -np.max(np.linalg.eigvals(A + B @ K).real)
    for kappa in (-0.1, kmax, 10.0):
        with pytest.raises(ValueError, match=r"kappa = .* out of range.*\[0, "):
            terminal_penalty(A, B, K, 0.5 * np.eye(2), np.eye(1), kappa=kappa,
                             time="continuous")
    with pytest.raises(ValueError, match="kappa is required"):
        terminal_penalty(A, B, K, 0.5 * np.eye(2), np.eye(1), time="continuous")


def test_x_e_outside_X_names_the_facet(arm, arm_lqr):
    X = Box(np.array([0.1, -1, -1, -1]), np.ones(4))
    with pytest.raises(ValueError, match=r"x_e .* outside X at facet 'X: q1 >= 0.1'"):
        terminal_level(arm, arm_lqr.P, arm_lqr.K, Q_ARM, R_ARM, X=X)


def test_alpha_zero_on_facet_names_it(arm, arm_lqr):
    X = Box(np.array([-1, -1, -1, 0.0]), np.ones(4))
    with pytest.raises(ValueError, match=r"on the boundary of X at facet 'X: q2_dot >= 0'.*α = 0"):
        terminal_level(arm, arm_lqr.P, arm_lqr.K, Q_ARM, R_ARM, X=X)
    U = Box(np.array([-5.0, 0.0]), np.array([5.0, 5.0]))
    with pytest.raises(ValueError, match=r"u_e .* on the boundary of U at facet 'U: tau2 >= 0'"):
        terminal_level(arm, arm_lqr.P, arm_lqr.K, Q_ARM, R_ARM, U=U)


def test_decrease_alpha_zero_is_an_error(arm):
    # K, P from the wrong linearization (true θ instead of θ0): the nominal closed loop's
    # decrease fails at every level, at first order
    A, B = linearize(arm, theta=arm.theta_true)
    K = lqr_gain(A, B, Q_ARM, R_ARM)
    P = terminal_penalty(A, B, K, Q_ARM, R_ARM, tau=TAU_PAPER)
    with pytest.raises(ValueError, match=r"decrease condition \(ii\) fails at every level"):
        terminal_level(arm, P, K, Q_ARM, R_ARM, n_samples=500, n_starts=2)


# ------------------------------------------------------------------ property: closed form (i)
@settings(max_examples=50, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1))
def test_constraint_level_ellipsoid_touches_and_stays_inside(seed):
    rng = np.random.default_rng(seed)
    n, m, k = 3, 2, 6
    G = rng.standard_normal((n, n))
    P = G @ G.T + 0.1 * np.eye(n)
    K = rng.standard_normal((m, n))
    H = rng.standard_normal((k, n))
    x_e = 0.1 * rng.standard_normal(n)
    h = H @ x_e + rng.uniform(0.1, 2.0, k)
    U = Box(-rng.uniform(0.5, 2, m), rng.uniform(0.5, 2, m))
    a, facet, per = constraint_level(P, K, HPolytope(H, h), U, x_e, np.zeros(m))
    Pinv = np.linalg.inv(P)
    Hall = np.vstack([H, np.vstack([np.eye(m), -np.eye(m)]) @ K])
    hall = np.concatenate([h - H @ x_e, np.concatenate([U.ub, -U.lb])])
    support = np.sqrt(a * np.einsum("ij,jk,ik->i", Hall, Pinv, Hall))
    assert np.all(support <= hall * (1 + 1e-12))
    assert np.min(hall - support) <= 1e-9 * np.max(hall)
    assert facet == per[int(np.argmin([v for _, v in per]))][0]


# ------------------------------------------------------------------ one τ default
def test_one_tau_default_everywhere(arm):
    from lbnmpc.terminal import default_tau

    assert default_tau(Q_ARM) == pytest.approx(0.01 * 3000)
    assert default_tau(np.diag([1.0, 0.0])) == 1e-6  # singular Q: the fallback
    assert default_tau([2.0, 4.0]) == pytest.approx(0.02)  # a vector is a diagonal
    A, B = linearize(arm)
    K = lqr_gain(A, B, Q_ARM, R_ARM)
    tau = default_tau(Q_ARM)
    np.testing.assert_array_equal(terminal_penalty(A, B, K, Q_ARM, R_ARM),
                                  terminal_penalty(A, B, K, Q_ARM, R_ARM, tau=tau))
    P = terminal_penalty(A, B, K, Q_ARM, R_ARM)
    assert lyapunov_residual(A, B, K, Q_ARM, R_ARM, P) < 1e-8
    assert lyapunov_residual(A, B, K, Q_ARM, R_ARM, P, tau=1e-6) > 1e-6  # τ is used
    assert lmi_terminal(A, B, Q_ARM, R_ARM, arm.X, arm.U).settings["tau"] == tau
    T = design_terminal(arm, Q_ARM, R_ARM, n_samples=200, n_starts=1)
    assert T.tau == tau
    np.testing.assert_array_equal(T.P, P)


def test_ipopt_options_is_a_fresh_public_dict():
    from lbnmpc.terminal import ipopt_options

    a = ipopt_options()
    a["ipopt.max_iter"] = 1
    assert ipopt_options()["ipopt.max_iter"] == 200
    assert ipopt_options(**{"ipopt.max_iter": 5})["ipopt.max_iter"] == 5


# ------------------------------------------------------------------ python-control interop
def test_linearize_as_statespace_carries_dt_and_names(arm, ca):
    sys = linearize(arm, as_statespace=True)
    assert isinstance(sys, control.StateSpace)
    assert sys.dt == arm.Ts and control.isdtime(sys, strict=True)
    A, B = linearize(arm)
    np.testing.assert_array_equal(sys.A, A)
    np.testing.assert_array_equal(sys.B, B)
    assert sys.state_labels == list(arm.state_names)
    assert sys.input_labels == list(arm.input_names)
    sc = linearize(ca, time="continuous", as_statespace=True)
    assert sc.dt == 0 and control.isctime(sc, strict=True)


def test_terminal_functions_accept_a_statespace(arm, ca):
    from lbnmpc.terminal import closed_loop, unstabilizable_modes

    sys = linearize(arm, as_statespace=True)
    A, B = linearize(arm)
    K = lqr_gain(A, B, Q_ARM, R_ARM)
    np.testing.assert_array_equal(lqr_gain(sys, Q_ARM, R_ARM), K)
    np.testing.assert_array_equal(lqr_gain(sys, Q=Q_ARM, R=R_ARM), K)
    np.testing.assert_array_equal(closed_loop(sys, K), A + B @ K)
    P = terminal_penalty(A, B, K, Q_ARM, R_ARM, tau=1.0)
    np.testing.assert_array_equal(terminal_penalty(sys, K, Q_ARM, R_ARM, tau=1.0), P)
    assert lyapunov_residual(sys, K, Q_ARM, R_ARM, P, tau=1.0) < 1e-8
    assert unstabilizable_modes(sys) == []
    res = lmi_terminal(sys, Q_ARM, R_ARM, arm.X, arm.U, tau=1.0)
    np.testing.assert_allclose(res.K, lmi_terminal(A, B, Q_ARM, R_ARM, arm.X, arm.U,
                                                   tau=1.0).K)
    # the time base comes from dt: continuous for dt = 0
    sc = linearize(ca, time="continuous", as_statespace=True)
    Ac, Bc = linearize(ca, time="continuous")
    np.testing.assert_allclose(lqr_gain(sc, np.eye(2), np.eye(1)),
                               lqr_gain(Ac, Bc, np.eye(2), np.eye(1), time="continuous"))


def test_statespace_dt_contradicting_time_is_an_error(arm, ca):
    sys = linearize(arm, as_statespace=True)
    with pytest.raises(ValueError, match=r"time='continuous' contradicts.*dt = 0\.01"):
        lqr_gain(sys, Q_ARM, R_ARM, time="continuous")
    sc = linearize(ca, time="continuous", as_statespace=True)
    with pytest.raises(ValueError, match=r"time='discrete' contradicts.*dt = 0"):
        lqr_gain(sc, np.eye(2), np.eye(1), time="discrete")
    with pytest.raises(ValueError, match="discrete-time design"):
        lmi_terminal(sc, np.eye(2), np.eye(1), ca.X, ca.U)
    with pytest.raises(TypeError, match="one positional argument too many"):
        terminal_penalty(sys, np.zeros((2, 4)), Q_ARM, R_ARM, 1.0)


# ------------------------------------------------------------------ issue 13: error messages
def test_x_e_outside_the_tightened_set_names_it_the_state_bound_offset_and_knobs(arm):
    from lbnmpc.design import design
    from lbnmpc.terminal import OutsideConstraintError

    W = Box.symmetric([0, 0, 0.002, 0.01])
    X = Box(np.array([-np.pi / 2] * 2 + [-0.5, -0.5]), np.array([np.pi / 2] * 2 + [0.5, 0.001]))
    with pytest.raises(OutsideConstraintError) as info:
        # the tube weights of the spec (the scale-aware default would take another offset)
        design(arm.replace(X=X), Q_ARM, R_ARM, 5, W=W, remainder=False, verify=False,
               Q_tube=np.eye(4), R_tube=10 * np.eye(2))
    msg = str(info.value)
    assert "outside the tightened set X ⊖ C_5" in msg
    assert "state q2_dot" in msg and "H[" not in msg and "facet 7" not in msg
    assert "the original bound X says q2_dot <= 0.001" in msg
    assert "the tube takes 0.0376989 off it" in msg
    for knob in ("horizon N", "W_region_x", "Q_tube / R_tube", "theta_box"):
        assert knob in msg
    assert info.value.set == "X" and info.value.margin < 0
    # the same for an input: U ⊖ K_tube C_N, the input by name
    U = Box(-5 * np.ones(2), np.array([5.0, 1e-3]))
    with pytest.raises(OutsideConstraintError,
                       match=r"u_e lies outside the tightened set U ⊖ K_tube C_5 .* input "
                             r"tau2: the original bound U says tau2 <= 0\.001"):
        design(arm.replace(U=U), Q_ARM, R_ARM, 5, W=W, remainder=False, verify=False,
               Q_tube=np.eye(4), R_tube=10 * np.eye(2))


def test_facets_of_a_tightened_box_are_named_by_state(arm, arm_lqr):
    # a tightened box is an HPolytope with the box's rows: named "q1 <= ...", not "H[0]·x"
    X = arm.X.to_hpolytope()
    _, _, per = constraint_level(arm_lqr.P, arm_lqr.K, X, None, state_names=arm.state_names)
    assert per[0][0] == f"X: facet 0 (q1 <= {np.pi / 2:.6g})"
    assert per[4][0] == f"X: facet 4 (q1 >= {-np.pi / 2:.6g})"


def test_the_level_search_keeps_the_violations_its_nlp_found(monkeypatch):
    """The chain of 12 pendula (nx = 24, the scale benchmark's plant): the level search
    used to return α = 27.79, on whose boundary (ii) fails by 4e-5 α at points its own NLP
    had found at higher levels. Those directions now stay among the samples, so the level
    returned is refuted by none of them, and they refute the old one (seen failing with
    the directions left out of the sample checks: α 27.79)."""
    import lbnmpc.terminal.level as level
    from lbnmpc.plants.chain import pendulum_chain
    from lbnmpc.terminal import design_terminal

    searches = []
    init = level._DecreaseSearch.__init__

    def keep(self, *a, **k):
        init(self, *a, **k)
        searches.append(self)

    monkeypatch.setattr(level._DecreaseSearch, "__init__", keep)
    plant = pendulum_chain(12)
    term = design_terminal(plant, 10.0 * np.eye(plant.nx), np.eye(plant.nu))
    s = searches[0]
    assert s.bad_dirs, "the NLP found no violation the samples missed: nothing tested"

    def F(alpha, y):
        return float(s.F(s.points(alpha, y[:, None]).ravel())) / alpha

    assert all(F(term.alpha, y) <= s.vtol for y in s.bad_dirs)
    assert max(F(27.791374807958693, y) for y in s.bad_dirs) > 1e-5
    # docs/theory.md quotes it: "(ii) fails by 4·10⁻⁵ α"
    assert 4e-5 <= max(F(27.791374807958693, y) for y in s.bad_dirs) < 5e-5
    assert term.alpha < 27.0


@pytest.mark.parametrize("case", ["discrete", "continuous", "extra_cost", "chain"])
def test_decrease_batch_is_the_decrease_function(case):
    """The sampled search evaluates (ii) by DecreaseBatch (the model mapped, the quadratic
    forms by numpy): its values must be decrease_function's at the same points (a dropped
    term, a transposed K or P shows here)."""
    import casadi as ca

    from lbnmpc.plants.chain import pendulum_chain
    from lbnmpc.terminal import DecreaseBatch, decrease_function

    plant = pendulum_chain(3) if case == "chain" else chen_allgower()
    n, m = plant.nx, plant.nu
    rng = np.random.default_rng(7)
    G = rng.normal(size=(n, n))
    P = G @ G.T + n * np.eye(n)
    K = rng.normal(size=(m, n))
    Q, R = np.diag(rng.uniform(0.5, 2, n)), np.diag(rng.uniform(0.5, 2, m))
    kw: dict = {}
    if case == "continuous":
        kw = {"time": "continuous", "kappa": 0.3}
    if case == "extra_cost":
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        kw = {"extra_cost": ca.Function("ell", [x, u], [ca.sin(x[0]) * u[0] ** 2])}
    F = decrease_function(plant, P, K, Q, R, **kw)
    pts = plant.x_e + 0.4 * rng.normal(size=(300, n))
    got = DecreaseBatch(plant, P, K, Q, R, **kw, chunk=128)(pts)
    want = np.array([float(F(x)) for x in pts])
    scale = np.abs(want).max()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * scale)


def test_a_level_where_the_model_is_not_a_number_is_refused():
    """Condition (ii) NaN at some points of Ω (the model undefined there: sqrt of a
    negative number beyond x = 0.5) must count as a violation; ``v > best`` is False for
    NaN, and the search accepted such a level before."""
    import casadi as ca

    from lbnmpc import Plant
    from lbnmpc.terminal import terminal_level

    p = Plant.from_discrete(lambda x, u, th: [0.5 * x[0] + u[0]
                                             + 1e-9 * (ca.sqrt(0.5 - x[0]) - np.sqrt(0.5))],
                            nx=1, nu=1, X=([-10.0], [10.0]), U=([-10.0], [10.0]))
    res = terminal_level(p, np.eye(1), np.zeros((1, 1)), 0.1 * np.eye(1), np.eye(1))
    # the level's ellipsoid |x| <= sqrt(α) must stay where the model is defined
    assert np.sqrt(res.alpha) <= 0.5 * (1 + 1e-3), res.alpha


def test_a_vector_extra_cost_is_refused():
    import casadi as ca

    from lbnmpc.terminal import DecreaseBatch, decrease_function

    p = chen_allgower()
    x, u = ca.SX.sym("x", p.nx), ca.SX.sym("u", p.nu)
    ell = ca.Function("ell", [x, u], [ca.vertcat(x[0] ** 2, u[0] ** 2)])
    args = (p, 10 * np.eye(2), np.zeros((1, 2)), np.eye(2), np.eye(1))
    for build in (decrease_function, DecreaseBatch):
        with pytest.raises(ValueError, match="one scalar"):
            build(*args, extra_cost=ell)
