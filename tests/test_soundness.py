"""The guarantee for a nonlinear plant: W ⊕ R covers the error dynamics, Lemma 1's
candidate stays feasible under adversarial disturbances, and deliberately broken designs
(W shrunk by 10 %, the remainder switched off) are caught by the same tests."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from lbnmpc.design import design
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import pendulum
from lbnmpc.sets import Box
from lbnmpc.tubes import (
    RemainderDivergenceError,
    bound_remainder,
    error_tube,
    gap_hull,
    remainder_function,
    sample_error_dynamics,
)

#: Run by .ci/run in its second step; the README's test command skips them.
pytestmark = pytest.mark.slow

#: The pendulum over |q| <= 1.5 rad: cos q falls to 0.07 there, so the remainder is first
#: order in the error and takes about a quarter of W ⊕ R.
PEND_REGION = ([-1.5, -3.0], [1.5, 3.0])


@pytest.fixture(scope="module")
def pend():
    return pendulum()


@pytest.fixture(scope="module")
def pend_design(pend):
    return design(pend, np.eye(2), 0.1, 10, W_region_x=PEND_REGION, R_tube=1.0,
                  verify_samples=5000)


def _region(d):
    rx, ru = d.W_region
    X = d.plant.X
    return Box(np.maximum(X.lb, rx.lb), np.minimum(X.ub, rx.ub)), ru


def _worst_case_errors(d):
    """One-step errors of the error dynamics at the corners of the nominal region (shrunk
    so that the true state stays in it), the vertices of the gap hull and the corners of
    Θ — the worst case of the first-order term — plus the model-error part."""
    plant = d.plant
    Xr, Ur = _region(d)
    H = gap_hull(d.gaps)
    lo, hi = Xr.lb - H.lb, Xr.ub - H.ub
    nx, nu = plant.nx, plant.nu
    A_K = d.A + d.B @ d.K_tube
    pts = []
    grid = [np.linspace(a, b, 5) for a, b in zip(lo, hi, strict=True)]
    ugrid = [np.linspace(a, b, 3) for a, b in zip(Ur.lb, Ur.ub, strict=True)]
    for xb in np.array(np.meshgrid(*grid)).reshape(nx, -1).T:
        for ub in np.array(np.meshgrid(*ugrid)).reshape(nu, -1).T:
            for bits in range(2 ** nx):
                e = np.where([(bits >> i) & 1 for i in range(nx)], H.ub, H.lb)
                for th in (plant.theta_box.lb, plant.theta_box.ub):
                    ut = np.clip(ub + d.K_tube @ e, plant.U.lb, plant.U.ub)
                    ubar = ut - d.K_tube @ e
                    w = (np.asarray(plant.f_learned(xb + e, ut, th)).ravel()
                         - np.asarray(plant.f_nominal(xb, ubar)).ravel() - A_K @ e)
                    pts.append(w)
    return np.array(pts)


def _excess(d, w) -> float:
    Wt = d.W_total
    return float(max(np.max(np.maximum(w - Wt.ub, Wt.lb - w)), 0.0))


def _premise_excess(d, n=20000, seed=5) -> float:
    Xr, Ur = _region(d)
    H = gap_hull(d.gaps)
    w = sample_error_dynamics(d.plant, d.A + d.B @ d.K_tube, d.K_tube, Xr, Ur, H, n, seed)
    return max(_excess(d, w), _excess(d, _worst_case_errors(d)))


# ------------------------------------------------------------------ the premise
def test_error_dynamics_premise_manipulator(arm_design):
    d = arm_design
    assert d.remainder is not None and np.all(d.remainder.ub[2:] > 0)
    assert _premise_excess(d, n=10000) <= 1e-12


def test_error_dynamics_premise_pendulum(pend_design):
    d = pend_design
    share = np.asarray(d.diagnostics["remainder"]["share"])
    assert share[1] > 0.2  # the remainder really matters on this plant
    assert _premise_excess(d) <= 1e-12
    assert d.diagnostics["checks"]["error_dynamics_in_W_plus_R"]["holds"]


def test_premise_fails_with_the_remainder_off(pend):
    d = design(pend, np.eye(2), 0.1, 10, W_region_x=PEND_REGION, R_tube=1.0,
               remainder=False, verify_samples=5000)
    assert d.remainder is None
    assert _premise_excess(d) > 1e-3
    assert not d.diagnostics["checks"]["error_dynamics_in_W_plus_R"]["holds"]


def test_fixed_point_diverges_with_a_clear_error(pend):
    # Over |q| <= 2.5 the Jacobian changes sign: no tube of this gain contains the gaps.
    with pytest.raises(RemainderDivergenceError, match="W_region_x.*tube gain.*N.*Ts"):
        design(pend, np.eye(2), 0.1, 10, W_region_x=([-2.5, -3], [2.5, 3]), R_tube=1.0,
               verify=False)
    # The default weights retry stiffer gains (decades of r) and find one that converges;
    # the premise W ⊕ R is then re-checked like any other design.
    d = design(pend, np.eye(2), 0.1, 10, W_region_x=([-2.5, -3], [2.5, 3]),
               verify_samples=3000, tube="remainder")
    assert d.diagnostics["tube_weights"]["retried_after_divergence"]
    assert d.diagnostics["checks"]["error_dynamics_in_W_plus_R"]["holds"]


def test_interval_remainder_encloses_the_optimized_one(pend_design):
    d = pend_design
    Xr, Ur = _region(d)
    A_K = d.A + d.B @ d.K_tube
    H = gap_hull(d.gaps)
    opt = bound_remainder(d.plant, A_K, d.K_tube, Xr, Ur, H, method="optimize")
    cert = bound_remainder(d.plant, A_K, d.K_tube, Xr, Ur, H, method="interval")
    assert cert.certified and not opt.certified
    assert np.all(cert.remainder.ub >= opt.remainder.ub)
    assert np.all(cert.remainder.lb <= opt.remainder.lb)
    # ... and not absurdly loose: within a factor 2 of the attained extremes
    assert np.all(cert.remainder.ub <= 2 * opt.remainder.ub + 1e-15)
    # Position row: q+ = q + Ts q̇ is affine, so r is exactly 0 there.
    assert cert.affine_rows == (0,) and cert.remainder.ub[0] == 0.0
    # Every sampled remainder lies in the certified box.
    rf = remainder_function(d.plant, A_K, d.K_tube)
    rng = np.random.default_rng(3)
    n = 5000
    xs = rng.uniform(Xr.lb, Xr.ub, (n, 2))
    us = rng.uniform(Ur.lb, Ur.ub, (n, 1))
    es = rng.uniform(H.lb, H.ub, (n, 2))
    r = np.asarray(rf.map(n)(xs.T, us.T, es.T)).T
    # (the affine row evaluates to ±1e-16 in floating point: 0 in real arithmetic)
    assert np.all(r <= cert.remainder.ub + 1e-15) and np.all(r >= cert.remainder.lb - 1e-15)
    assert np.all(r[:, 1] <= cert.remainder.ub[1]) and np.all(r[:, 1] >= cert.remainder.lb[1])


def test_error_tube_without_remainder_is_the_paper_tube(arm_design):
    from lbnmpc.tubes import reachable_tube

    d = arm_design
    A_K = d.A + d.B @ d.K_tube
    Xr, Ur = _region(d)
    et = error_tube(d.plant, A_K, d.K_tube, d.W, d.N, Xr, Ur, remainder=False)
    C = reachable_tube(A_K, d.W, d.N)
    dirs = np.random.default_rng(0).normal(size=(50, 4))
    for T, Ck in zip(et.tube, C, strict=True):
        np.testing.assert_allclose(T.support(dirs), Ck.support(dirs), rtol=1e-12,
                                   atol=1e-15)


# ------------------------------------------------------------------ Lemma 1, adversarially
@pytest.fixture(scope="module")
def robust_pend():
    """A pendulum design whose robust terminal condition holds: small Θ and τ = 0.3."""
    return pendulum(theta_box=(0.33, 0.37), theta_true=0.36)


def _robust_design(plant, **kw):
    return design(plant, np.eye(2), 0.1, 10, tau=0.3, W_region_x=PEND_REGION, R_tube=1.0,
                  verify_samples=4000, **kw)


def _candidate(d, x, U_prev, X_prev):
    """Lemma 1's candidate from the measured x, written independently of the controller:
    ``ũ_j = ũ*_{j+1} + K_tube (x̄_j − x̄*_{j+1})`` for j < N−1, then ``κ_f``."""
    plant, N = d.plant, d.N
    U = np.empty_like(U_prev)
    X = np.empty_like(X_prev)
    X[0] = x
    for j in range(N):
        if j < N - 1:
            U[j] = U_prev[j + 1] + d.K_tube @ (X[j] - X_prev[j + 1])
        else:
            U[j] = d.terminal.feedback(X[j])
        X[j + 1] = np.asarray(plant.f_nominal(X[j], U[j])).ravel()
    return U, X


def _worst_violation(d, U, X) -> float:
    """Largest ``H z − h`` over every stage's tightened rows and the terminal set
    (negative: the smallest slack)."""
    v = -np.inf
    for k in range(d.N):
        Sx, Su = d.X_tight[k], d.U_tight[k]
        v = max(v, float(np.max(Sx.H @ X[k] - Sx.h)), float(np.max(Su.H @ U[k] - Su.h)))
    Sx = d.X_tight[d.N]
    v = max(v, float(np.max(Sx.H @ X[d.N] - Sx.h)))
    return max(v, float(d.terminal.value(X[d.N]) / d.alpha - 1.0) * d.alpha)


def _min_slack(d, U, X) -> float:
    return min(min(float(np.min(d.X_tight[j].h - d.X_tight[j].H @ X[j])),
                   float(np.min(d.U_tight[j].h - d.U_tight[j].H @ U[j])))
               for j in range(1, d.N))


def _adversarial_run(d, W_true, steps=40, reoptimize=True, x0=(1.2, 1.5)):
    """From an optimized (constraint-active) plan, step the true system with the
    worst-case model error — the vertex of the *true* W that pushes along the active
    constraint — and check Lemma 1's candidate at every step. With ``reoptimize`` the
    controller re-plans each step (keeping constraints active), else only candidates
    are applied. Returns the largest violation of the candidate and how many steps
    had a constraint within 1e-3 of binding."""
    plant = d.plant
    ctrl = LBNMPC(d, solver="ipopt")
    x = np.asarray(x0, float)
    ctrl.step(x, 0)
    assert ctrl.last.success
    U, X = ctrl.last.u_plan, ctrl.last.x_nominal
    worst, binding = -np.inf, int(_min_slack(d, U, X) < 1e-3)
    for k in range(1, steps + 1):
        # Push along the constraint of the shifted plan that is closest to binding: a
        # state row directly, an input row through the tube gain's correction K_tube e.
        sx = [(float(np.min(d.X_tight[j].h - d.X_tight[j].H @ X[j])), j, "x")
              for j in range(1, d.N)]
        su = [(float(np.min(d.U_tight[j].h - d.U_tight[j].H @ U[j])), j, "u")
              for j in range(1, d.N)]
        _, j, kind = min(sx + su)
        if kind == "x":
            S = d.X_tight[j - 1]
            row = S.H[int(np.argmin(d.X_tight[j].h - d.X_tight[j].H @ X[j]))]
        else:
            S = d.U_tight[j - 1]
            g = S.H[int(np.argmin(d.U_tight[j].h - d.U_tight[j].H @ U[j]))]
            row = g @ d.K_tube
        # e_{j-1} ≈ A_K^{j-1} w: the vertex of W maximizing row' A_K^{j-1} w.
        A_K = d.A + d.B @ d.K_tube
        direction = row @ np.linalg.matrix_power(A_K, j - 1)
        w = np.where(direction > 0, W_true.ub, W_true.lb)
        x = np.asarray(plant.f_nominal(x, U[0])).ravel() + w
        Uc, Xc = _candidate(d, x, U, X)
        worst = max(worst, _worst_violation(d, Uc, Xc))
        if reoptimize:
            ctrl.step(x, k)
            if ctrl.last.success:
                U, X = ctrl.last.u_plan, ctrl.last.x_nominal
                binding += int(_min_slack(d, U, X) < 1e-3)
                continue
        U, X = Uc, Xc
    return worst, binding


@pytest.fixture(scope="module")
def robust_design(robust_pend):
    d = _robust_design(robust_pend)
    assert d.diagnostics["checks"]["robust_terminal"]["holds"], d.summary()
    return d


def test_candidate_stays_feasible_under_adversarial_errors(robust_design):
    d = robust_design
    worst, binding = _adversarial_run(d, d.W, steps=40)
    # The first plan saturates the tightened input bound at stages 8-9, so the first
    # candidate is tested where it matters; later plans stay off the bounds.
    assert binding >= 1
    assert worst <= 1e-6


def test_candidate_only_run_stays_feasible(robust_design):
    d = robust_design
    worst, _ = _adversarial_run(d, d.W, steps=60, reoptimize=False)
    assert worst <= 1e-6


def test_premise_catches_a_shrunk_W(pend, pend_design):
    W = pend_design.W
    d = design(pend, np.eye(2), 0.1, 10, W=Box(0.9 * W.lb, 0.9 * W.ub),
               W_region_x=PEND_REGION, R_tube=1.0, verify=False)
    assert _premise_excess(d) > 1e-4


@pytest.mark.xfail(strict=True, reason=(
    "measured: not detected. In the active direction the remainder bound's allowance "
    "(about 5e-3 of unused slack at the binding input row) exceeds 10 % of W's share "
    "(about 4e-4), so a 10 % smaller W still leaves the candidate feasible on this plant; "
    "the premise test above catches the shrunk W instead"))
def test_adversarial_run_catches_a_shrunk_W(robust_pend, robust_design):
    W = robust_design.W
    shrunk = Box(0.9 * W.lb, 0.9 * W.ub)
    d = _robust_design(robust_pend, W=shrunk)
    worst, _ = _adversarial_run(d, W, steps=40)
    assert worst > 1e-5


def test_adversarial_run_catches_the_remainder_off(robust_pend, robust_design):
    d = _robust_design(robust_pend, remainder=False)
    worst, _ = _adversarial_run(d, robust_design.W, steps=40)
    assert worst > 1e-5


def test_candidate_only_run_catches_the_remainder_off(robust_pend, robust_design):
    d = _robust_design(robust_pend, remainder=False)
    worst, _ = _adversarial_run(d, robust_design.W, steps=60, reoptimize=False)
    assert worst > 1e-5  # measured 2.5e-3; the sound design keeps a slack of 5e-3


def test_robust_terminal_fails_loudly_on_the_manipulator(arm_design):
    # The paper's setup: one step of model error (0.058 rad/s on q̇2) is of the size of
    # Ω itself, so Lemma 1's terminal step is not guaranteed — and the design says so.
    from lbnmpc.terminal import robust_terminal

    d = arm_design
    rob = robust_terminal(d.plant, d.terminal, d.gaps[-1], d.X_tight[d.N - 1],
                          d.U_tight[d.N - 1])
    assert not rob.holds and rob.label.startswith("fails")
    assert rob.alpha_needed > d.alpha


def test_casadi_remainder_matches_numpy(pend_design):
    d = pend_design
    A_K = d.A + d.B @ d.K_tube
    rf = remainder_function(d.plant, A_K, d.K_tube)
    xb, ub, e = np.array([0.7, -0.4]), np.array([1.0]), np.array([0.05, -0.2])
    f = d.plant.f_nominal
    ref = (np.asarray(f(xb + e, ub + d.K_tube @ e)).ravel() - np.asarray(f(xb, ub)).ravel()
           - A_K @ e)
    np.testing.assert_allclose(np.asarray(rf(xb, ub, e)).ravel(), ref, atol=1e-15)
    assert isinstance(rf, ca.Function)


# ------------------------------------------------------------------ a closed loop that binds
def _binding_loop(d, d_true, runs=4, seed=0):
    """The binding scenario of examples/campaign_binding.py: a swing beyond X, θ in Θ,
    the adversarial vertex of the *true* W every step."""
    import warnings

    from lbnmpc.mpc import GuaranteeLostWarning
    from lbnmpc.plants import boundary_reference
    from lbnmpc.simulation import adversarial_disturbance, simulate

    plant = d.plant
    ref = boundary_reference(plant, 150, d.N)
    ctrl = LBNMPC(d, solver="sqp", reference=ref, soft="terminal")
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(runs):
        th = rng.uniform(plant.theta_box.lb, plant.theta_box.ub)
        x0 = ref.x[0] + rng.uniform([-0.3, -0.5], [0.3, 0.5])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuaranteeLostWarning)
            r = simulate(ctrl, x0, 150, plant=plant.replace(theta_true=th),
                         disturbance=adversarial_disturbance(d_true, theta=th))
        out.append(r.metrics())
    return out


@pytest.fixture(scope="module")
def boundary_design():
    plant = pendulum(angle_limit=1.5)
    return design(plant, np.eye(2), 0.1, 10, R_tube=1.0, verify=False)


def test_binding_closed_loop_keeps_X(boundary_design):
    ms = _binding_loop(boundary_design, boundary_design)
    # The constraints really bind: the worst disturbance drives the true state to within
    # the solver back-off (1e-6) of X, and never beyond.
    assert all(m["min_state_margin"] < 1e-2 for m in ms)
    assert all(m["state_violations"] == 0 and m["input_violations"] == 0 for m in ms)
    assert all(m["model_error_outside_W"] == 0 for m in ms)


def test_binding_closed_loop_catches_a_shrunk_W(boundary_design):
    W = boundary_design.W
    plant = boundary_design.plant
    d = design(plant, np.eye(2), 0.1, 10, R_tube=1.0, verify=False,
               W=Box(0.9 * W.lb, 0.9 * W.ub), W_region_x=(plant.X.lb, plant.X.ub))
    ms = _binding_loop(d, boundary_design, runs=2)
    assert any(m["state_violations"] > 0 for m in ms)


def test_certified_design_labels_its_certificates(robust_pend):
    # design(certify=True): (ii) on Ω and on the robust level β by branch and bound.
    d = _robust_design(robust_pend, certify=True, W_method="interval")
    ch = d.diagnostics["checks"]
    assert ch["terminal_decrease_certificate"]["holds"]
    assert ch["terminal_decrease_certificate"]["label"] == "certified"
    assert ch["robust_terminal"]["holds"] and ch["robust_terminal"]["label"] == "certified"
    assert ch["W_bound"]["label"].startswith("certified")
    assert d.diagnostics["remainder"]["certified"]
    # ... and a level far beyond the verified one is refuted by the same certificate.
    from lbnmpc.terminal import certify_decrease

    t = d.terminal
    bad = certify_decrease(d.plant, t.P, t.K, t.Q, t.R, 100 * t.alpha, t.x_e, t.u_e)
    assert not bad.certified and bad.counterexample is not None
