"""The online controller, the Design round trip and the closed loop (issue 6)."""

import dataclasses
import gzip
import json
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from lbnmpc.design import Design, design
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC, OCPSpec
from lbnmpc.mpc.warmstart import violation
from lbnmpc.plants import chen_allgower
from lbnmpc.reference import Reference, paper_reference
from lbnmpc.simulation import simulate

X0 = np.array([0.5, 0.2, 0.05, 0.1])


class FixedTheta:
    """An 'estimator' that knows the truth (for the θ̂ = θ comparison)."""

    def __init__(self, theta):
        self.theta_hat = np.asarray(theta, float)

    def update(self, x, u=None):
        return self.theta_hat


def test_design_round_trip_is_exact(arm_design, tmp_path):
    path = arm_design.save(tmp_path / "d.lbn")
    back = Design.load(path)
    for name in ("Q", "R", "P", "K_terminal", "K_tube", "A", "B"):
        np.testing.assert_array_equal(getattr(back, name), getattr(arm_design, name))
    assert back.alpha == arm_design.alpha and back.N == arm_design.N
    for a, b in zip(back.X_tight, arm_design.X_tight, strict=True):
        np.testing.assert_array_equal(a.h, b.h)
    for a, b in zip(back.tube, arm_design.tube, strict=True):
        np.testing.assert_array_equal(a.G, b.G)
    x, u = np.array([0.1, 0.2, 0.3, 0.4]), np.array([1.0, -1.0])
    np.testing.assert_array_equal(back.plant.step(x, u), arm_design.plant.step(x, u))
    assert back.to_dict() == arm_design.to_dict()


def test_design_file_of_version_2_still_loads(arm_design, tmp_path):
    # Versions 1 and 2 stored the tube gain of the tightening as "K".
    doc = arm_design.to_dict()
    assert doc["format_version"] == 7 and "K" not in doc["tightening"]
    doc["format_version"] = 2
    doc["tightening"]["K"] = doc["tightening"].pop("K_tube")
    path = tmp_path / "old.lbn"
    path.write_bytes(gzip.compress(json.dumps(doc).encode()))
    with warnings.catch_warnings():  # a version-2 file is read only when trusted
        warnings.simplefilter("ignore")
        back = Design.load(path, trusted=True)
    np.testing.assert_array_equal(back.tightening.K_tube, arm_design.K_tube)
    np.testing.assert_array_equal(back.K_terminal, arm_design.K_terminal)


def test_old_gain_names_warn_and_still_work(arm_design):
    with pytest.warns(DeprecationWarning, match="K_terminal"):
        K = arm_design.K
    np.testing.assert_array_equal(K, arm_design.terminal.K)
    with pytest.warns(DeprecationWarning, match="K_tube"):
        Kt = arm_design.tightening.K
    np.testing.assert_array_equal(Kt, arm_design.K_tube)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new names do not warn
        assert arm_design.K_terminal.shape == arm_design.K_tube.shape == (2, 4)
    # the two gains are different matrices (the default tube gain is a gentler LQR)
    assert not np.allclose(arm_design.K_terminal, arm_design.K_tube)


def test_controller_refuses_what_is_not_a_design(arm_design):
    duck = SimpleNamespace(plant=arm_design.plant, Q=arm_design.Q, R=arm_design.R, N=7,
                           P=arm_design.P, alpha=1.0, K=arm_design.K_terminal,
                           X_tight=arm_design.X_tight, U_tight=arm_design.U_tight)
    with pytest.raises(TypeError, match=r"needs a lbnmpc\.Design, got types\.SimpleNamespace"
                                        r".*lbnmpc\.design\(plant, Q, R, N\).*Design\.load"):
        LBNMPC(duck)
    with pytest.raises(TypeError, match="got builtins.dict"):
        LBNMPC(arm_design.to_dict())


def test_design_without_tube_runs_a_nominal_controller(arm_design):
    d = Design.without_tube(arm_design.plant, arm_design.Q, arm_design.R, 5, arm_design.P,
                            arm_design.K_terminal, alpha=arm_design.alpha)
    assert np.all(d.K_tube == 0) and d.N == 5 and len(d.X_tight) == 6
    np.testing.assert_array_equal(d.X_tight[5].h, d.X_tight[0].h)  # nothing tightened
    c = LBNMPC(d, variant="nmpc", terminal=False)
    u = c.step(X0, 0)
    assert u.shape == (2,) and np.all(np.isfinite(u))


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "x.lbn"
    bad.write_text("not gzip")
    with pytest.raises(ValueError, match="not a readable lbnmpc design"):
        Design.load(bad)


def test_plan_satisfies_tightened_and_terminal_sets(arm_design):
    c = LBNMPC(arm_design)
    x = np.array([0.01, -0.01, 0.0, 0.02])
    c.step(x, 0)
    info = c.last
    assert info.success and not info.fallback
    xn = info.x_nominal
    for k in range(1, arm_design.N + 1):
        assert arm_design.X_tight[k].contains(xn[k], tol=1e-6)
    for k in range(arm_design.N):
        assert arm_design.U_tight[k].contains(info.u_plan[k], tol=1e-6)
    e = xn[-1] - arm_design.plant.x_e
    assert e @ arm_design.P @ e <= arm_design.alpha * (1 + 1e-6)


def test_stabilization_enters_omega_and_cost_decreases(arm_design, arm):
    nominal_plant = arm.replace(theta_true=arm.theta_nominal)
    c = LBNMPC(arm_design)
    # V_f/α ≈ 1.8 at the start: outside Ω, the hard problem feasible.
    r = simulate(c, [0.024, -0.016, 0.0, 0.04], 150, plant=nominal_plant)
    assert not r.fallback.any()
    J = r.optimal_cost
    assert np.all(np.diff(J) <= 1e-6 * J[0]), "Theorem 1: the optimal cost decreases"
    V = np.einsum("ki,ij,kj->k", r.x, arm_design.P, r.x)
    assert V[0] > arm_design.alpha, "the start lies outside the terminal set"
    entered = int(np.argmax(V <= arm_design.alpha))
    assert entered > 0 and np.all(V[entered:] <= arm_design.alpha)
    assert V[-1] < 0.1 * V[0]


@pytest.mark.parametrize("learning", [True, False])
def test_tracking_keeps_true_state_and_input_in_X_and_U(arm_design, arm, learning):
    T = 250
    ref = paper_reference(arm, T, arm_design.N)
    est = ConcurrentLearningEstimator(arm) if learning else None
    c = LBNMPC(arm_design, estimator=est, reference=ref, soft="terminal")
    r = simulate(c, X0, T)
    m = r.metrics()
    assert m["state_violations"] == 0 and m["input_violations"] == 0
    assert m["fallbacks"] == 0
    # The hard terminal constraint is infeasible from the paper's start; the slack says so.
    assert m["max_slack"] > 0
    assert m["first_hard_feasible_step"] is not None


def test_true_theta_beats_nominal_nmpc(arm_design, arm):
    T = 300
    ref = paper_reference(arm, T, arm_design.N)
    costs = {}
    for name, kw in (("lbnmpc", {"estimator": FixedTheta(arm.theta_true)}),
                     ("nmpc", {"variant": "nmpc"})):
        c = LBNMPC(arm_design, reference=ref, soft="terminal", **kw)
        costs[name] = simulate(c, X0, T).metrics()["total_cost"]
    assert costs["lbnmpc"] < costs["nmpc"]


def test_injected_failure_falls_back_and_continues(arm_design, arm):
    T = 30
    ref = paper_reference(arm, T, arm_design.N)
    c = LBNMPC(arm_design, reference=ref, soft="terminal")
    # Start next to the reference, so the plan at the fault has no terminal slack and
    # Lemma 1's candidate is valid (from the paper's x0 it is not, and recovery runs).
    x = ref.x[0] + 1e-3
    xs = []
    for k in range(T):
        if k == 10:
            c.inject_failure(3)
        xs.append(x)
        u = c.step(x, k)
        assert np.all(np.abs(u) <= 5.0 + 1e-9)
        x = arm.simulate_step(x, u)
    fb = [h.fallback for h in c.history]
    assert fb[10:13] == [True, True, True] and not any(fb[13:])
    assert "fallback: shifted plan" in c.history[10].status
    # The fallback applies Lemma 1's candidate: the shifted plan corrected by the tube gain
    # for the deviation of the measured state from the predicted nominal one...
    prev = c.history[9]
    want = prev.u_plan[1] + arm_design.K_tube @ (xs[10] - prev.x_nominal[1])
    np.testing.assert_allclose(c.history[10].u, np.clip(want, -5, 5), atol=1e-9)
    # ...and its last input is the terminal feedback around the reference.
    xr, ur = ref.window(10, arm_design.N)
    xb = c.history[10].x_nominal[arm_design.N - 1]
    np.testing.assert_allclose(c.history[10].u_plan[-1],
                               ur[-1] + arm_design.K_terminal @ (xb - xr[arm_design.N - 1]),
                               atol=1e-9)


def test_first_step_failure_uses_local_feedback(arm_design):
    c = LBNMPC(arm_design)
    c.inject_failure(1)
    u = c.step(np.array([0.01, 0.0, 0.0, 0.0]), 0)
    assert c.last.fallback and "no previous plan" in c.last.status
    assert np.all(np.isfinite(u))


def test_nan_measurement_is_a_clear_error_and_leaves_state(arm_design, arm):
    est = ConcurrentLearningEstimator(arm)
    c = LBNMPC(arm_design, estimator=est)
    c.step(np.zeros(4), 0)
    theta_before = est.theta_hat.copy()
    with pytest.raises(ValueError, match="non-finite"):
        c.step(np.array([0.0, np.nan, 0.0, 0.0]), 1)
    np.testing.assert_array_equal(est.theta_hat, theta_before)
    assert len(c.history) == 1


def test_reference_and_design_size_mismatch(arm_design):
    with pytest.raises(ValueError, match="reference has"):
        LBNMPC(arm_design, reference=Reference.constant(np.zeros(2), np.zeros(1)))
    with pytest.raises(ValueError, match="variant"):
        LBNMPC(arm_design, variant="bogus")
    tg = arm_design.tightening
    short = dataclasses.replace(arm_design, tightening=dataclasses.replace(tg, X=tg.X[:3]))
    with pytest.raises(ValueError, match="tightened state sets"):
        LBNMPC(short)
    with pytest.raises(ValueError, match="soft"):
        OCPSpec(soft="sometimes")


def test_ampc_and_nmpc_variants_build_and_run(arm_design, arm):
    ref = paper_reference(arm, 20, arm_design.N)
    for variant in ("nmpc", "ampc"):
        c = LBNMPC(arm_design, variant=variant, reference=ref, soft="terminal",
                   estimator=ConcurrentLearningEstimator(arm))
        r = simulate(c, X0, 20)
        assert r.metrics()["fallbacks"] == 0


def test_design_on_second_plant():
    p = chen_allgower()
    # Chen–Allgöwer's input gain changes sign at x2 = 0.25, so over this region the
    # remainder fixed point diverges (RemainderDivergenceError): the pipeline is tested with
    # the paper's tube, which is not sound here (tests/test_soundness.py covers soundness).
    d = design(p, 0.5 * np.eye(2), np.eye(1), 10, tau=0.5, verify=True, verify_samples=2000,
               W_region_x=([-0.5, -0.5], [0.5, 0.5]), W_region_u=([-1.0], [1.0]),
               remainder=False)
    assert d.alpha > 0 and d.diagnostics["checks"]["terminal_invariance"]["holds"]
    c = LBNMPC(d)
    r = simulate(c, [0.2, -0.2], 40)
    m = r.metrics()
    assert m["state_violations"] == 0 and m["fallbacks"] == 0
    assert np.linalg.norm(r.x[-1]) < 0.05


def test_repeated_simulation_is_identical(arm_design, arm):
    ref = paper_reference(arm, 30, arm_design.N)
    c = LBNMPC(arm_design, estimator=ConcurrentLearningEstimator(arm), reference=ref,
               soft="terminal")
    a = simulate(c, X0, 30)
    b = simulate(c, X0, 30)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.theta_hat, b.theta_hat)


def test_soft_slack_is_zero_when_hard_problem_is_feasible(arm_design, arm):
    x = np.array([0.01, -0.01, 0.0, 0.02])
    for soft in ("terminal", "all"):
        c = LBNMPC(arm_design, soft=soft)
        c.step(x, 0)
        assert c.last.success and c.last.slack < 1e-7
    # From far away the hard problem is infeasible and the slack says by how much.
    hard = LBNMPC(arm_design)
    hard.step(X0, 0)
    soft = LBNMPC(arm_design, soft="terminal")
    soft.step(X0, 0)
    assert hard.last.fallback and not soft.last.fallback and soft.last.slack > 1.0


def test_premise_of_the_guarantee_is_reported(arm_design, arm):
    T = 200
    ref = paper_reference(arm, T, arm_design.N)
    c = LBNMPC(arm_design, reference=ref, soft="terminal")
    m = simulate(c, X0, T).metrics()
    assert m["model_error_outside_W"] == 0 and m["steps_outside_W_region"] == 0


def test_simulation_bad_input(arm_design):
    c = LBNMPC(arm_design)
    with pytest.raises(ValueError, match="true plant has"):
        simulate(c, [0.0, 0.0], 5, plant=chen_allgower())
    with pytest.raises(ValueError, match="noise_std"):
        simulate(c, np.zeros(4), 5, noise_std=-1.0)
    with pytest.raises(ValueError, match="noise_states"):
        simulate(c, np.zeros(4), 5, noise_std=1e-3, noise_states=[7])


@pytest.mark.parametrize("soft, solver", [("terminal", "ipopt"), ("all", "sqp")])
def test_reported_cost_is_eq10_on_the_learned_plan(arm_design, arm, soft, solver):
    ref = paper_reference(arm, 5, arm_design.N)
    c = LBNMPC(arm_design, reference=ref, soft=soft, solver=solver)
    c.step(X0, 0)
    c.step(arm.step(X0, c.last.u), 1)
    h = c.last
    xr, ur = ref.window(1, arm_design.N)
    e, du = h.x_learned - xr, h.u_plan - ur
    J = sum(e[k] @ arm_design.Q @ e[k] + du[k] @ arm_design.R @ du[k]
            for k in range(arm_design.N)) + e[-1] @ arm_design.P @ e[-1]
    assert h.success and h.slack > 0
    assert abs(h.cost - J) <= 1e-8 * J


def test_reference_window_inside_and_past_the_end():
    rng = np.random.default_rng(3)
    ref = Reference(rng.standard_normal((12, 3)), rng.standard_normal((11, 2)))
    for k in (0, 3, 4, 5, 9, 20):
        ix = np.minimum(np.arange(k, k + 8), 11)
        iu = np.minimum(np.arange(k, k + 7), 10)
        xr, ur = ref.window(k, 7)
        assert np.array_equal(xr, ref.x[ix]) and np.array_equal(ur, ref.u[iu])
        xr[:] = 0.0  # a copy: the reference itself is untouched
    assert np.all(ref.x[0] != 0.0)


def test_residual_check_is_nan_and_inf_safe(arm_design):
    c = LBNMPC(arm_design, solver="ipopt", soft="terminal")
    b = c.built
    w = np.clip(np.zeros(b.n_w), b.lbx, b.ubx)
    g = np.clip(np.zeros(b.lbg.size), b.lbg, b.ubg)
    assert violation(w, g, c.built) == 0.0
    j = int(np.flatnonzero(np.isfinite(b.ubx))[0])
    w2 = w.copy()
    w2[j] = b.ubx[j] + 0.25
    assert violation(w2, g, c.built) == pytest.approx(0.25)
    for bad in (np.nan, np.inf, -np.inf):
        w3 = w.copy()
        w3[int(np.flatnonzero(~np.isfinite(b.ubx))[0])] = bad  # even on an unbounded entry
        assert violation(w3, g, c.built) == np.inf
        g3 = g.copy()
        g3[0] = bad
        assert violation(w, g3, c.built) == np.inf


@pytest.mark.parametrize("soft", ["terminal", "all", False])
def test_fused_warm_start_equals_the_assembled_one(arm_design, soft):
    # The candidate's start vector comes out of the guess function itself (and the other
    # starts out of the fill function, the same SX): it must be the vector assembled by
    # hand below from the same candidate, bit for bit, and the fill function's too.
    from lbnmpc.mpc.warmstart import fill_guess as _fill_guess

    def by_hand(b, x, U, Xn, Xl, par):
        w = np.zeros(b.n_w)
        w[b.idx_u], w[b.idx_x0] = U, x
        if b.idx_xn is not None:
            w[b.idx_xn] = Xn[1:]
        if b.idx_xl is not None:
            w[b.idx_xl] = Xl[1:]
        if b.need_fn is not None:
            w[b.idx_s] = 1.01 * np.asarray(b.need_fn.expand()(w, par)).ravel()
        if b.idx_carry is not None:
            w[b.idx_carry] = w[b.idx_sigma]
        return w

    est = ConcurrentLearningEstimator(arm_design.plant)
    c = LBNMPC(arm_design, estimator=est, solver="sqp", soft=soft)
    x = arm_design.plant.x_e + np.array([0.05, -0.03, 0.0, 0.02])
    for k in range(4):
        u = c.step(x, k)
        x = arm_design.plant.step(x, u, arm_design.plant.theta_true)
        theta = c.theta_hat
        xr, ur = c.reference.window(k + 1, c.data.N)
        par = c.parameters(x, theta, xr, ur, xr[-1])
        inf = np.full((c.data.N, c.data.plant.nu), np.inf)
        U, Xn, Xl, w0 = c._guess(x, xr, ur, theta, par, -inf, inf)
        expected = by_hand(c.built, x, U, Xn, Xl, par)
        assert np.array_equal(w0, expected)
        assert np.array_equal(_fill_guess(c._fill, x, U, Xn, Xl, par), expected)
        # clipped in the same call: the inputs, their rollouts and the start
        mid = 0.5 * (U.max(axis=0) + U.min(axis=0))
        lo, hi = np.broadcast_to(mid - 1e-3, U.shape), np.broadcast_to(mid + 1e-3, U.shape)
        Uk, Xnk, Xlk, w0k = c._guess(x, xr, ur, theta, par, lo, hi)
        np.testing.assert_array_equal(Uk, np.clip(U, lo, hi))
        assert not np.array_equal(Uk, U)
        Xn_ref, Xl_ref = c._cand.rollouts(x, Uk, theta)
        np.testing.assert_allclose(Xnk, Xn_ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(Xlk, Xl_ref, rtol=0, atol=1e-14)
        np.testing.assert_array_equal(w0k, by_hand(c.built, x, Uk, Xnk, Xlk, par))


def test_fallback_clip_reads_the_problems_input_bounds_each_time(arm_design):
    # Bounds edited in place reach the solver; the fallback plan's clip must see them too.
    c = LBNMPC(arm_design, solver="sqp", soft="terminal")
    b = c.built
    U = np.full(b.idx_u.shape, 100.0)
    before = c._clip_to_U(U)
    assert np.all(before <= b.ubx[b.idx_u] + 1e-15)
    saved = b.ubx.copy()
    try:
        b.ubx[b.idx_u] = 0.5 * b.ubx[b.idx_u]
        after = c._clip_to_U(U)
        np.testing.assert_array_equal(after, np.minimum(before, b.ubx[b.idx_u]))
        assert np.any(after < before)
    finally:
        b.ubx[:] = saved
