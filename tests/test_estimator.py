"""The concurrent-learning estimator (paper Section 3) and its baselines.

Data come from the manipulator under a stabilizing dlqr feedback ``u = K (x − r)``: ``r``
is an exciting multisine for a short window, then 0 (or the paper's reference), so the
excitation is finite. Simulation uses the model step at θ_true (the paper's setting), so
``β = z_f θ`` holds exactly and the error recursion of Theorem 2 can be checked exactly.
"""

from __future__ import annotations

import timeit

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbnmpc.estimator import (
    ConcurrentLearningEstimator,
    GradientEstimator,
    HistoryStack,
    RLSEstimator,
    batched_lambda_min,
    eig_extremes,
    steps_to_relative_error,
)
from lbnmpc.plants import chen_allgower, two_link_manipulator

X0 = np.array([0.5, 0.2, 0.05, 0.1])


def excitation(t: float, amp: float = 1.5) -> np.ndarray:
    """A two-tone reference with joint speeds up to ~1.5 rad/s (tanh q̇ is curved there)."""
    w = 2 * np.pi
    return amp * np.array([np.sin(w * t) / w, np.sin(1.3 * w * t) / (1.3 * w),
                           np.cos(w * t), np.cos(1.3 * w * t)])


def paper_reference(t: float) -> np.ndarray:
    return np.array([0.5 * np.sin(0.5 * t), 0.5 * np.cos(0.5 * t),
                     0.25 * np.cos(0.5 * t), -0.25 * np.sin(0.5 * t)])


@pytest.fixture(scope="module")
def arm():
    return two_link_manipulator()


@pytest.fixture(scope="module")
def gain(arm):
    A, B = arm.jacobians()
    K, _, _ = control.dlqr(A, B, 3000 * np.eye(4), np.eye(2))
    return -np.asarray(K)  # u = K x convention (A_K = A + B K)


def simulate(arm, K, N, windows=((0, 300),), track=False, theta_at=None, noise=0.0,
             seed=0):
    """Closed loop; returns the measured states (N+1, 4) and applied inputs (N, 2)."""
    x = X0.copy()
    X, U = [x], []
    for k in range(N):
        t = k * arm.Ts
        r = paper_reference(t) if track else np.zeros(4)
        if any(a <= k < b for a, b in windows):
            r = r + excitation(t)
        u = np.clip(K @ (x - r), -5, 5)
        x = arm.simulate_step(x, u, theta=None if theta_at is None else theta_at(k))
        X.append(x)
        U.append(u)
    X = np.array(X)
    if noise:
        X = X + noise * np.random.default_rng(seed).standard_normal(X.shape)
    return X, np.array(U)


def feed(est, X, U, each=None):
    est.update(X[0])
    for k in range(len(U)):
        est.update(X[k + 1], U[k])
        if each is not None:
            each(est)
    return est


def rel_err(est, theta):
    e = np.linalg.norm(est.history - theta, axis=1)
    return e / e[0]


@pytest.fixture(scope="module")
def finite_data(arm, gain):
    """Excitation for the first 3 s only, then regulation to 0 (z_f → 0)."""
    return simulate(arm, gain, 3000)


# ---------------------------------------------------------------------------- filters
def test_filter_transient_decays_like_minus_mu_to_the_k(arm, finite_data):
    X, U = finite_data
    for mu in (0.2, 0.6):
        est = ConcurrentLearningEstimator(arm, mu=mu, filter_init="zero")
        ys = []
        feed(est, X[:40], U[:39], each=lambda e, ys=ys: ys.append(e.prediction_residual(
            arm.theta_true)))
        # eq. (38): y(k) = β(k) − z_f(k) θ = (−μ)^k y(0), and y(0) = x(0) for zero filters.
        expected = np.array([(-mu) ** k * X0 for k in range(1, 40)])
        np.testing.assert_allclose(np.array(ys), expected, rtol=1e-9, atol=1e-15)


def test_matched_filter_start_removes_the_transient(arm, finite_data):
    X, U = finite_data
    est = ConcurrentLearningEstimator(arm)
    ys = []
    feed(est, X[:200], U[:199], each=lambda e: ys.append(e.prediction_residual(
        arm.theta_true)))
    assert np.abs(np.array(ys)).max() < 1e-15


def test_beta_pairs_x_k_with_model_up_to_k_minus_1(arm):
    """Timing: after update(x(1), u(0)) the pair is z_f(1) = z(x0, u0), β(1) = x(1) − f0."""
    est = ConcurrentLearningEstimator(arm, filter_init="zero")
    u0 = np.array([0.3, -0.2])
    x1 = arm.simulate_step(X0, u0)
    est.update(X0)
    est.update(x1, u0)
    z0 = arm.regressor(X0, u0)
    np.testing.assert_allclose(est.z_f, z0, atol=1e-15)
    f0 = np.asarray(arm.f0(X0, u0)).ravel()
    # x_f(2) = −μ x(0) + x(1), f_f(1) = f0(0) (zero start): β(1) − z_f(1)θ = −μ x(0).
    np.testing.assert_allclose(est.beta, -0.2 * X0 + x1 - f0, atol=1e-15)
    np.testing.assert_allclose(est.beta - z0 @ arm.theta_true, -0.2 * X0, atol=1e-14)


# ---------------------------------------------------------------------------- convergence
def test_finite_excitation_cl_converges_exponentially_gradient_stalls(arm, finite_data):
    X, U = finite_data
    cl = feed(ConcurrentLearningEstimator(arm), X, U)
    gr = feed(GradientEstimator(arm), X, U)
    e_cl, e_gr = rel_err(cl, arm.theta_true), rel_err(gr, arm.theta_true)
    assert e_cl[-1] < 1e-6
    assert cl.stack_rank == 2 and cl.stack_min_eig > 0
    # Exponential: after the window (no current information) the error follows the stack's
    # contraction factor (down to the round-off floor, ~1e-13).
    rho = cl.asymptotic_contraction
    assert rho < 1
    for k0, k1 in ((500, 1500), (1500, 3000)):
        assert e_cl[k1] <= e_cl[k0] * rho ** (k1 - k0) * (1 + 1e-6) + 1e-12
    # The gradient estimator learned only the excited direction and then stalls.
    assert e_gr[-1] > 1e-2
    assert abs(e_gr[-1] - e_gr[1500]) < 1e-3 * e_gr[-1]


@pytest.mark.parametrize("k_I", [0.5, 1.0, 1.9])
def test_measured_contraction_within_bound(arm, finite_data, k_I):
    X, U = finite_data
    th = arm.theta_true
    est = ConcurrentLearningEstimator(arm, k_I=k_I)
    now_, prev_, bounds = [], [], []
    prev = [np.linalg.norm(est.theta_hat - th)]

    def check(e):
        now = np.linalg.norm(e.theta_hat - th)
        now_.append(now)
        prev_.append(prev[0])
        bounds.append(e.contraction_bound)
        prev[0] = now

    feed(est, X[:1500], U[:1499], each=check)
    now_, prev_, bounds = np.array(now_), np.array(prev_), np.array(bounds)
    # ||θ̃(k+1)|| ≤ bound(k) ||θ̃(k)||, up to the round-off of θ̂ itself (~1e-16 |θ| a step).
    assert np.all(now_ <= bounds * prev_ + 1e-14)
    assert np.all(bounds <= 1.0)
    # Once the stack has rank p the bound is a strict contraction.
    assert bounds[-1] < 1.0
    if k_I <= 1.0:  # Theorem 2's form 1 − k_I λ_min(Z)/λ_Z is then the exact factor
        lmin, _ = est.Z_eigs
        assert est.contraction_bound == pytest.approx(1 - k_I * lmin / est.lambda_Z)


def test_paper_lambda_rule_is_scale_dependent_and_slow(arm, finite_data):
    X, U = finite_data
    paper = feed(ConcurrentLearningEstimator(arm, lambda_rule="paper"), X, U)
    inv = feed(ConcurrentLearningEstimator(arm), X, U)
    assert rel_err(inv, arm.theta_true)[-1] < 1e-6
    assert rel_err(paper, arm.theta_true)[-1] > 1e-3
    # λ(Z) ∝ Ts², so the paper's 1 + λ_max(Z) is dominated by the 1 and the rate is about
    # 1 − k_I λ_min(Z): here λ_max(Z) < 0.1 and the per-step factor is > 0.999.
    assert paper.lambda_Z < 1.1
    assert paper.asymptotic_contraction > 0.999 > inv.asymptotic_contraction


def test_noise_error_bounded_and_at_the_noise_level(arm, gain):
    th = arm.theta_true
    finals = []
    for sigma in (1e-6, 1e-5):
        X, U = simulate(arm, gain, 3000, noise=sigma, seed=3)
        est = feed(ConcurrentLearningEstimator(arm), X, U)
        e = np.linalg.norm(est.history - th, axis=1)
        assert e.max() <= e[0] * (1 + 1e-9)  # bounded: never worse than θ0
        # With z_f → 0 the fixed point is the least-squares fit of the recorded data, whose
        # error is set by the noise alone.
        S = est.stack
        theta_ls = np.linalg.solve(S.S, S.b)
        assert e[-1] == pytest.approx(np.linalg.norm(theta_ls - th), rel=1e-3)
        finals.append(e[-1] / e[0])
    assert finals[1] < 1e-3
    assert 3 < finals[1] / finals[0] < 30  # error proportional to the noise level


def test_noise_baselines_drift_when_excitation_stops(arm, gain):
    """Without a stack, noise alone drives the gradient estimator once z_f is small."""
    X, U = simulate(arm, gain, 3000, noise=1e-5, seed=3)
    cl = feed(ConcurrentLearningEstimator(arm), X, U)
    gr = feed(GradientEstimator(arm), X, U)
    assert rel_err(gr, arm.theta_true)[-1] > 30 * rel_err(cl, arm.theta_true)[-1]


def test_projection_keeps_estimate_in_box(arm, gain):
    X, U = simulate(arm, gain, 1500, noise=3e-3, seed=5)
    lb, ub = arm.theta_box.lb, arm.theta_box.ub
    for cls in (ConcurrentLearningEstimator, GradientEstimator, RLSEstimator):
        h = feed(cls(arm), X, U).history
        assert np.all(h >= lb - 1e-15) and np.all(h <= ub + 1e-15), cls.__name__
    h = feed(GradientEstimator(arm, project=False), X, U).history
    assert np.any(h < lb) or np.any(h > ub)  # the projection was doing something
    # An explicit box works too, and θ0 outside it is refused.
    est = feed(ConcurrentLearningEstimator(arm, theta0=[1.0, 2.0],
                                           project=([1.0, 2.0], [1.05, 2.2])), X, U)
    assert np.all(est.history[1:, 0] <= 1.05)
    with pytest.raises(ValueError, match="theta0"):
        ConcurrentLearningEstimator(arm, theta0=[5.0, 1.8])


def _step_change_data(arm, K, noise=0.0):
    th1, th2 = arm.theta_true, np.array([0.8, 2.0])
    X, U = simulate(arm, K, 4000, windows=((0, 300), (2000, 2300)),
                    theta_at=lambda k: th1 if k < 2000 else th2, noise=noise, seed=7)
    return X, U, th1, th2


def test_step_change_relearned_after_stack_refresh(arm, gain):
    X, U, th1, th2 = _step_change_data(arm, gain)

    def err2(est):
        e = np.linalg.norm(est.history[2001:] - th2, axis=1)
        return e[-1] / e[0]

    stale = feed(ConcurrentLearningEstimator(arm), X, U)
    assert rel_err(stale, th1)[2000] < 1e-6  # learned θ1 first
    assert err2(stale) > 0.5  # the stale stack pins θ̂ near the old value

    manual = ConcurrentLearningEstimator(arm)
    manual.update(X[0])
    for k in range(len(U)):
        if k == 2000:
            manual.reset_stack()
        manual.update(X[k + 1], U[k])
    assert err2(manual) < 1e-6

    auto = feed(ConcurrentLearningEstimator(arm, refresh_tol=1e-2), X, U)
    assert auto.n_refreshes == 1
    assert err2(auto) < 1e-6


def test_auto_refresh_quiet_on_constant_theta_with_noise(arm, gain):
    X, U = simulate(arm, gain, 3000, noise=1e-5, seed=11)
    est = feed(ConcurrentLearningEstimator(arm, refresh_tol=1e-2), X, U)
    assert est.n_refreshes == 0


def test_manipulator_tracking_converges_to_true_p5_p7(arm, gain):
    """Paper reference x_d(t) plus a 2 s exciting window: (0.6, 1.8) → (1.1, 2.35)."""
    X, U = simulate(arm, gain, 3000, windows=((0, 200),), track=True)
    # measured: 252 samples (CL: the stack fills during the 200-sample window), 2 (RLS)
    for est, bound in ((ConcurrentLearningEstimator(arm), 400), (RLSEstimator(arm), 20)):
        feed(est, X, U)
        np.testing.assert_allclose(est.theta_hat, [1.1, 2.35], atol=1e-6)
        assert steps_to_relative_error(est.history, arm.theta_true) <= bound
    gr = feed(GradientEstimator(arm), X, U)
    assert np.linalg.norm(gr.theta_hat - arm.theta_true) > 1e-2


# ---------------------------------------------------------------------------- stack
def test_min_eig_stack_never_lowers_lambda_min(arm, finite_data):
    X, U = finite_data
    lams = []
    est = feed(ConcurrentLearningEstimator(arm, capacity=8), X[:1000], U[:999],
               each=lambda e: lams.append(e.stack_min_eig))
    assert est.stack.n_replaced > 0
    assert np.all(np.diff(lams) >= -1e-18)
    assert est.stack_size == 8


def test_rank_rule_freezes_at_rank_p_and_selection_beats_it(arm, finite_data):
    X, U = finite_data
    rank = feed(ConcurrentLearningEstimator(arm, selection="rank"), X, U)
    mine = feed(ConcurrentLearningEstimator(arm), X, U)
    assert rank.stack_rank == 2 and rank.stack.n_replaced == 0
    assert rank.stack_size < rank.capacity  # frozen as soon as rank p was reached
    ratio = lambda e: e.stack_min_eig / e.stack.lambda_max  # noqa: E731
    assert ratio(mine) > 10 * ratio(rank)


def test_novelty_keeps_near_duplicates_out():
    st_ = HistoryStack(nx=2, ntheta=2, capacity=5, novelty=0.05)
    z = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert st_.consider(z, np.zeros(2))
    assert not st_.consider(z * 1.01, np.zeros(2))
    assert not st_.consider(np.zeros((2, 2)), np.zeros(2))
    assert st_.consider(z * 2.0, np.zeros(2))
    assert st_.size == 2


def test_stack_sums_are_exact_after_many_replacements():
    rng = np.random.default_rng(0)
    stack = HistoryStack(nx=3, ntheta=3, capacity=6)
    for k in range(400):
        z = rng.standard_normal((3, 3)) * rng.uniform(0.1, 3)
        stack.consider(z, rng.standard_normal(3), t=k)
    Z, B = stack.points
    np.testing.assert_allclose(stack.S, np.einsum("kij,kil->jl", Z, Z), rtol=1e-12)
    np.testing.assert_allclose(stack.b, np.einsum("kij,ki->j", Z, B), rtol=1e-12)
    assert stack.lambda_min == pytest.approx(np.linalg.eigvalsh(stack.S)[0], rel=1e-9)
    assert stack.rank == 3 and stack.n_replaced > 0


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 9), st.integers(0, 2**32 - 1), st.floats(-8, 3))
def test_eigen_closed_forms_match_eigvalsh(p, seed, logscale):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((3, p, p)) * 10.0 ** logscale
    Ms = np.einsum("kij,kil->kjl", A, A)
    for M in Ms:
        w = np.linalg.eigvalsh(M)
        lmin, lmax = eig_extremes(M)
        scale = max(w[-1], 1e-300)
        assert abs(lmax - w[-1]) <= 1e-10 * scale
        assert abs(lmin - max(w[0], 0)) <= 1e-9 * scale
    np.testing.assert_allclose(batched_lambda_min(Ms),
                               np.maximum(np.linalg.eigvalsh(Ms)[:, 0], 0),
                               atol=1e-9 * np.abs(Ms).max(), rtol=0)


# ---------------------------------------------------------------------------- other plants
def test_chen_allgower_scalar_parameter():
    plant = chen_allgower()
    A, B = plant.jacobians()
    K, _, _ = control.dlqr(A, B, np.eye(2), np.eye(1))
    K = -np.asarray(K)
    x = np.array([0.4, -0.3])
    est = ConcurrentLearningEstimator(plant)
    gr = GradientEstimator(plant)
    for e in (est, gr):
        e.update(x)
    for k in range(600):
        u = np.clip(K @ x + (0.8 * np.sin(1.7 * k) if k < 30 else 0.0), -2, 2)
        x = plant.simulate_step(x, u)
        est.update(x, u)
        gr.update(x, u)
    assert est.ntheta == 1
    assert abs(est.theta_hat[0] - 0.55) < 1e-6 * 0.05
    assert est.contraction_bound < 1
    # p = 1: the normalized gradient step with k_I = 1 is (up to eps) exact, so the
    # stack-less estimator does not stall here either
    assert abs(gr.theta_hat[0] - 0.55) < 1e-6 * 0.05


def _basis_system():
    """x+ = A x + B u + z(x, u) θ with z from user basis functions (eq. 32 reading)."""
    A = np.array([[0.9, 0.1], [-0.1, 0.8]])
    Bv = np.array([0.0, 0.1])

    def f0(x, u):
        return A @ x + Bv * u[0]

    def basis(x, u):
        return 0.1 * np.array([[np.sin(x[0]), 0.0, x[0] * u[0]],
                               [0.0, np.tanh(x[1]), x[1] ** 2]])

    return f0, basis, np.array([0.3, -0.5, 0.8])


def test_user_basis_function_regressor_without_plant():
    f0, basis, theta = _basis_system()
    x = np.array([0.5, -0.4])
    est = ConcurrentLearningEstimator(regressor=basis, f0=f0, ntheta=3, nx=2)
    rls = RLSEstimator(regressor=basis, f0=f0, ntheta=3, nx=2)
    est.update(x)
    rls.update(x)
    rng = np.random.default_rng(2)
    for k in range(1500):
        u = np.array([rng.uniform(-2, 2) if k < 60 else 0.0])
        x = f0(x, u) + basis(x, u) @ theta
        est.update(x, u)
        rls.update(x, u)
    assert est.theta0.tolist() == [0, 0, 0]
    np.testing.assert_allclose(est.theta_hat, theta, atol=1e-6 * np.linalg.norm(theta))
    np.testing.assert_allclose(rls.theta_hat, theta, atol=1e-5)
    assert est.nu == 1 and est.stack_rank == 3


def test_user_regressor_with_plant_overrides_z(arm, finite_data):
    """The plant's f0, a user z: with z = the plant's own regressor it must agree."""
    X, U = finite_data
    ref = feed(ConcurrentLearningEstimator(arm), X[:400], U[:399])
    usr = feed(ConcurrentLearningEstimator(arm, regressor=arm.regressor, ntheta=2), X[:400],
               U[:399])
    np.testing.assert_allclose(usr.history, ref.history, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kw, name", [
    ({"mu": 0.0}, "mu"), ({"mu": 1.0}, "mu"), ({"mu": -0.3}, "mu"), ({"mu": np.nan}, "mu"),
    ({"k_I": 0.0}, "k_I"), ({"k_I": 2.0}, "k_I"), ({"k_I": -1.0}, "k_I"),
    ({"k_I": 2.5}, "k_I"), ({"capacity": 0}, "capacity"), ({"capacity": 2.5}, "capacity"),
    ({"selection": "best"}, "selection"), ({"lambda_rule": "other"}, "lambda_rule"),
    ({"eps": 0.0}, "eps"), ({"novelty": -1.0}, "novelty"), ({"refresh_tol": -1}, "refresh_tol"),
    ({"theta0": [1.0, 2.0, 3.0]}, "theta0"), ({"filter_init": "warm"}, "filter_init"),
    ({"ntheta": 3}, "ntheta"),
])
def test_bad_settings_raise_naming_the_argument(arm, kw, name):
    with pytest.raises(ValueError, match=name):
        ConcurrentLearningEstimator(arm, **kw)


def test_bad_baseline_settings(arm):
    with pytest.raises(ValueError, match="forgetting"):
        RLSEstimator(arm, forgetting=1.2)
    with pytest.raises(ValueError, match="forgetting"):
        RLSEstimator(arm, forgetting=0.0)
    with pytest.raises(ValueError, match="k_I"):
        GradientEstimator(arm, k_I=2.0)
    with pytest.raises(ValueError, match="mu"):
        GradientEstimator(arm, mu=1.5)
    with pytest.raises(ValueError, match="ntheta"):
        ConcurrentLearningEstimator(regressor=lambda x, u: np.zeros((2, 2)), nx=2)
    with pytest.raises(ValueError, match="nx"):
        ConcurrentLearningEstimator(regressor=lambda x, u: np.zeros((2, 2)), ntheta=2)
    with pytest.raises(TypeError, match="plant"):
        ConcurrentLearningEstimator("manipulator")


def _snapshot(est):
    return (est.theta_hat, est.history, est.k, est.z_f, est.beta, est.stack_size,
            est.stack.S.copy(), est.stack_min_eig, est._reg.xf.copy(), est._reg.ff.copy())


def _same(a, b):
    for p, q in zip(a, b, strict=True):
        if isinstance(p, np.ndarray) or isinstance(q, np.ndarray):
            np.testing.assert_array_equal(p, q)
        else:
            assert p == q


@pytest.mark.parametrize("x, u, name", [
    (np.array([np.nan, 0, 0, 0]), np.zeros(2), "x"),
    (np.array([np.inf, 0, 0, 0]), np.zeros(2), "x"),
    (np.zeros(3), np.zeros(2), "x"),
    (np.zeros(4), np.array([0.0, np.nan]), "u"),
    (np.zeros(4), np.zeros(3), "u"),
    (np.zeros(4), None, "u"),
])
def test_rejected_update_leaves_state_unchanged(arm, finite_data, x, u, name):
    X, U = finite_data
    est = feed(ConcurrentLearningEstimator(arm), X[:100], U[:99])
    twin = est.copy()
    before = _snapshot(est)
    with pytest.raises(ValueError, match=name):
        est.update(x, u)
    _same(before, _snapshot(est))
    # ...and it continues exactly as an estimator that never saw the bad call.
    for k in range(99, 200):
        est.update(X[k + 1], U[k])
        twin.update(X[k + 1], U[k])
    np.testing.assert_array_equal(est.history, twin.history)


def test_wrong_regressor_shape_or_nan_is_rejected_without_mutation():
    calls = {"bad": None}

    def basis(x, u):
        if calls["bad"] == "shape":
            return np.zeros((2, 2))
        if calls["bad"] == "nan":
            return np.full((2, 3), np.nan)
        return np.array([[x[0], 0.0, u[0]], [0.0, x[1], 1.0]])

    est = ConcurrentLearningEstimator(regressor=basis, ntheta=3, nx=2)
    est.update([0.1, 0.2])
    est.update([0.3, 0.1], [1.0])
    before = _snapshot(est)
    for bad, msg in (("shape", "regressor"), ("nan", "not finite")):
        calls["bad"] = bad
        with pytest.raises(ValueError, match=msg):
            est.update([0.2, 0.2], [0.5])
        _same(before, _snapshot(est))
    calls["bad"] = None
    est.update([0.2, 0.2], [0.5])
    assert est.k == 2
    with pytest.raises(ValueError, match="f0"):
        e2 = ConcurrentLearningEstimator(regressor=basis, f0=lambda x, u: np.zeros(3),
                                         ntheta=3, nx=2)
        e2.update([0.0, 0.0])
        e2.update([0.1, 0.1], [0.0])


# ---------------------------------------------------------------------------- API
def test_reset_copy_and_history(arm, finite_data):
    X, U = finite_data
    est = feed(ConcurrentLearningEstimator(arm), X[:300], U[:299])
    assert est.k == 299 and est.history.shape == (300, 2)  # row j ↔ sample x(j)
    np.testing.assert_array_equal(est.history[0], arm.theta_nominal)
    c = est.copy()
    c.update(X[300], U[299])
    assert c.k == est.k + 1 and est.history.shape == (300, 2)
    est.reset()
    assert est.k == -1 and est.stack_size == 0 and est.history.shape == (1, 2)
    np.testing.assert_array_equal(est.theta_hat, arm.theta_nominal)
    lean = feed(ConcurrentLearningEstimator(arm, keep_history=False), X[:300], U[:299])
    assert lean.history.shape == (1, 2) and lean.k == 299
    np.testing.assert_array_equal(lean.theta_hat, c.history[299])
    # theta_hat is a copy: mutating it does not touch the estimator
    th = c.theta_hat
    th[:] = 0
    assert np.all(c.theta_hat != 0)


def test_update_is_fast(arm, finite_data):
    """Bench target is < 50 µs; a loose bound here only catches losing the fast path."""
    X, U = finite_data
    for cls in (ConcurrentLearningEstimator, GradientEstimator, RLSEstimator):
        est = feed(cls(arm), X[:1000], U[:999])
        k = [1000]

        def one(est=est, k=k):
            est.update(X[k[0]], U[k[0] - 1])
            k[0] += 1

        t = min(timeit.repeat(one, number=300, repeat=3)) / 300
        assert t < 500e-6, f"{cls.__name__}: {t * 1e6:.0f} µs per update"


def test_first_call_validates_and_p3_plant_fused_matches_numpy_path():
    """A 3-parameter Plant: the fused CasADi step and the numpy path agree to round-off."""
    import casadi as ca

    from lbnmpc import Plant

    def step(x, u, th):
        return ca.vertcat(0.9 * x[0] + 0.1 * x[1] + 0.1 * th[0] * ca.sin(x[0]),
                          0.8 * x[1] + 0.1 * u[0] + 0.1 * th[1] * ca.tanh(x[1])
                          + 0.1 * th[2] * x[0] * u[0])

    plant = Plant.from_discrete(step, nx=2, nu=1, ntheta=3, theta_nominal=np.zeros(3),
                                theta_true=np.array([0.3, -0.5, 0.8]))
    fused = ConcurrentLearningEstimator(plant, capacity=6)
    slow = ConcurrentLearningEstimator(
        plant, capacity=6, regressor=plant.regressor,
        f0=lambda x, u: np.asarray(plant.f0(x, u)).ravel())
    assert fused._reg.fused and not slow._reg.fused
    with pytest.raises(ValueError, match="x"):
        fused.update([np.nan, 0.0])
    assert fused.k == -1 and fused.history.shape == (1, 3)
    x = np.array([0.5, -0.4])
    rng = np.random.default_rng(4)
    for e in (fused, slow):
        e.update(x)
    for k in range(800):
        u = np.array([rng.uniform(-2, 2) if k < 80 else 0.0])
        x = plant.simulate_step(x, u)
        fused.update(x, u)
        slow.update(x, u)
    np.testing.assert_allclose(fused.history, slow.history, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(fused.theta_hat, plant.theta_true, atol=1e-6)
    assert fused.stack_rank == 3 and fused.stack.n_replaced > 0


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scale_invariant_rule_is_invariant_to_regressor_units(scale):
    """z → c z, θ → θ / c (new units): the scale-invariant rule gives the same relative
    error history; the paper's 1 + λ_max(Z) does not."""
    f0, basis, theta = _basis_system()
    scaled = lambda x, u: scale * basis(x, u)  # noqa: E731
    rng = np.random.default_rng(8)
    x = np.array([0.5, -0.4])
    X, U = [x], []
    for k in range(600):
        u = np.array([rng.uniform(-2, 2) if k < 60 else 0.0])
        x = f0(x, u) + basis(x, u) @ theta
        X.append(x)
        U.append(u)
    X, U = np.array(X), np.array(U)
    out = {}
    for rule in ("scale_invariant", "paper"):
        ref = feed(ConcurrentLearningEstimator(regressor=basis, f0=f0, ntheta=3, nx=2,
                                               lambda_rule=rule, eps=1e-15), X, U)
        sc = feed(ConcurrentLearningEstimator(regressor=scaled, f0=f0, ntheta=3, nx=2,
                                              lambda_rule=rule, eps=1e-15), X, U)
        out[rule] = (rel_err(ref, theta), rel_err(sc, theta / scale))
    a, b = out["scale_invariant"]
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-12)
    a, b = out["paper"]
    assert np.max(np.abs(a - b)) > 1e-2


@pytest.mark.parametrize("cls", [ConcurrentLearningEstimator, GradientEstimator])
def test_fused_update_matches_an_independent_computation_of_eq_42(arm, gain, cls):
    """The fused CasADi step (p = 2: closed-form eigenvalues, projection) against eq. (42)
    computed here from scratch with ``eigvalsh``: ``θ̂+ = Π_Θ(θ̂ − (k_I/λ_Z)(Z θ̂ − r))``,
    ``Z = z_f'z_f + S``, ``r = z_f'β + b``, ``λ_Z = ε + λ_max(Z)``, with S, b the stack's sums
    after this sample (zero without a stack). Noisy data and a tight projection box make
    every branch run: stack replacements, clipping, the θ̂ the stack did not change."""
    X, U = simulate(arm, gain, 600, windows=((0, 200),), noise=1e-4, seed=3)
    box = (arm.theta_nominal - 0.2, arm.theta_nominal + 0.4)
    est = cls(arm, project=box, k_I=1.3)
    assert est._reg.fused and est._reg.has_step  # the path under test
    est.update(X[0])
    n_clipped = 0
    for k in range(len(U)):
        th = est.theta_hat
        new = est.update(X[k + 1], U[k])
        zf, beta = est.z_f, est.beta
        stack = getattr(est, "stack", None)
        S = np.zeros((2, 2)) if stack is None else stack.S
        b = np.zeros(2) if stack is None else stack.b
        Z = zf.T @ zf + S
        lam_Z = est.eps + np.linalg.eigvalsh(Z)[-1]
        raw = th - (est.k_I / lam_Z) * (Z @ th - zf.T @ beta - b)
        ref = np.clip(raw, *box)
        n_clipped += bool(np.any(raw != ref))
        np.testing.assert_allclose(new, ref, rtol=1e-9, atol=1e-12)
        assert est.lambda_Z == pytest.approx(lam_Z, rel=1e-9)
    assert n_clipped > 0
