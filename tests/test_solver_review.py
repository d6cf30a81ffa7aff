"""Review of the own-loop "sqp" (symbolic QP data) and the faster controller step.

Two bugs found, fixed in lbnmpc/mpc/solvers.py, each with a test here:

* the SQP's convergence test reads ``pr`` and ``du`` from CasADi's ``mmax`` /
  ``norm_inf``, which skip NaN entries (C ``fmax``): a NaN estimate θ̂ made "sqp" report
  ``Solve_Succeeded`` with a NaN objective and NaN states (the controller's residual
  check still refused the point, but the solver's own status was wrong);
* ``LBNMPC.reset()`` renewed a CasADi memory of the same Function, and CasADi hands
  released memories out again: from the third run on, qpOASES hot-started from an
  earlier run's working set and a repeated simulation differed in the last bits.

The other tests document behaviour that holds.
"""

import warnings

import numpy as np
import pytest

from lbnmpc.mpc import LBNMPC
from lbnmpc.mpc.solvers import QP_STATS_AFTER
from lbnmpc.mpc.warmstart import violation
from lbnmpc.reference import Reference, paper_reference
from lbnmpc.simulation import simulate

X0 = np.array([0.5, 0.2, 0.05, 0.1])


@pytest.fixture(scope="module")
def ref(arm, arm_design):
    return paper_reference(arm, 40, arm_design.N)


def _impossible_step(c, x, k):
    """Step ``k`` with the hard terminal level at -2 (impossible); returns the old level,
    which the caller restores."""
    b = c.built
    old = b.ubg[b.idx_g_terminal]
    b.ubg[b.idx_g_terminal] = -2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c.step(x, k)
    return old


def _quiet_sim(c, arm, steps):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(c, X0, steps, plant=arm)


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed", "rti"])
def test_nan_parameters_are_not_reported_as_converged(arm, arm_design, ref, solver):
    # Bug: the NaN-blind residuals passed at once ("Solve_Succeeded", f = nan).
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal")
    x = X0.copy()
    for k in range(3):
        x = arm.simulate_step(x, c.step(x, k))
    b, th = c.built, c.theta_hat
    xr, ur = ref.window(3, arm_design.N)
    par = c.parameters(x, np.full_like(th, np.nan), xr, ur, xr[-1])
    w0 = c._initial_guess(x, xr, ur, th, par)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = c.solver.function(x0=w0, p=par, lbx=b.lbx, ubx=b.ubx, lbg=b.lbg, ubg=b.ubg,
                                lam_g0=c._lam_g, lam_x0=c._lam_x)
    st = c.solver.function.stats()
    assert not np.isfinite(sol["x"]).all()
    assert not st["success"] and st["return_status"] != "Solve_Succeeded", st
    assert st["return_status"] not in c.solver.ok_status


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_multiplier_fails_the_fused_qp(arm, arm_design, ref, bad):
    # The fused iteration's finiteness output (one sum, not isfinite tests of arrays): a
    # NaN or inf row multiplier makes the QP's gradient ∇L − Aᵀλ non-finite; that QP
    # must end the solve as failed, not be taken as a step.
    c = LBNMPC(arm_design, reference=ref, solver="rti", soft="terminal")
    core = c.solver.function
    assert core.fused is not None
    x = X0.copy()
    for k in range(3):
        x = arm.simulate_step(x, c.step(x, k))
    b, th = c.built, c.theta_hat
    xr, ur = ref.window(3, arm_design.N)
    par = c.parameters(x, th, xr, ur, xr[-1])
    w0 = c._initial_guess(x, xr, ur, th, par)[0]
    lam_g = c._lam_g.copy()
    lam_g[core.rows[0]] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        core(x0=w0, p=par, lbx=b.lbx, ubx=b.ubx, lbg=b.lbg, ubg=b.ubg, lam_g0=lam_g,
             lam_x0=c._lam_x)
    st = core.stats()
    assert not st["success"], st
    if np.isnan(bad):  # the residual du skips NaN (C fmax): the fused QP must see it
        assert st["return_status"].startswith("QP_Failed") and st["iter_count"] == 1, st
    else:  # inf reaches du at once
        assert st["return_status"] == "Invalid_Number_Detected", st


def test_the_linearization_finiteness_output_sees_every_entry(arm_design, ref):
    # FIN = f + Σw + Σg + Σ∇L: NaN or inf when any of them is.
    c = LBNMPC(arm_design, reference=ref, solver="rti", soft="terminal")
    lin = c.solver.function.lin
    lin()
    assert np.isfinite(lin.res[10][0])
    for i in range(lin.arg[1].size):  # each parameter: rows and states all depend on p
        saved = lin.arg[1][i]
        lin.arg[1][i] = np.nan
        lin()
        lin.arg[1][i] = saved
        if not all(np.isfinite(lin.res[j]).all() for j in range(4)):
            assert not np.isfinite(lin.res[10][0]), i


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed", "rti"])
def test_repeated_runs_after_reset_repeat_bit_for_bit(arm, arm_design, ref, solver):
    # Bug: runs 3, 4, ... (after two resets; simulate() resets) differed by ~1e-15 (sqp)
    # and ~2e-11 (sqp-condensed) from the first: a recycled qpOASES memory.
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal")
    runs = [_quiet_sim(c, arm, 10) for _ in range(4)]
    for r in runs[1:]:
        np.testing.assert_array_equal(r.u, runs[0].u)
        np.testing.assert_array_equal(r.x, runs[0].x)
    fresh = _quiet_sim(LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal"),
                       arm, 10)
    np.testing.assert_array_equal(fresh.u, runs[0].u)


def test_reset_with_an_estimator_repeats_bit_for_bit(arm, arm_design, ref):
    from lbnmpc.estimator import ConcurrentLearningEstimator

    c = LBNMPC(arm_design, estimator=ConcurrentLearningEstimator(arm), reference=ref,
               solver="sqp", soft="terminal")
    r1 = _quiet_sim(c, arm, 10)
    c.reset()
    r2 = _quiet_sim(c, arm, 10)  # two resets: the case that recycled a memory
    np.testing.assert_array_equal(r1.u, r2.u)


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed"])
def test_impossible_step_fails_in_bounded_iterations_then_recovers(arm_design, ref, solver):
    # Holds: with the QP statistics skipped for the first QP_STATS_AFTER iterations, an
    # infeasible QP is still reported (within a few more QPs), the step falls back, and
    # once the problem is possible again the controller solves it warm.
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft=False)
    x = ref.x[0] + 1e-3
    c.step(x, 0)
    c.step(x, 1)
    old = _impossible_step(c, x, 2)
    b = c.built
    st = c.solver.function.stats()
    assert c.last.fallback and not c.last.success
    assert st["return_status"].startswith("QP_Failed") and not st["success"]
    if c.solver.function.fused is not None:
        # "sqp"'s fused iteration reads every QP's return code (free): the first fails
        assert st["iter_count"] == 1, st
    else:
        assert QP_STATS_AFTER < st["iter_count"] <= 2 * QP_STATS_AFTER
    assert c.last.solve_time < 2.0
    b.ubg[b.idx_g_terminal] = old
    for k in range(3, 8):
        c.step(x, k)
        assert c.last.success and not c.last.fallback, c.last.status
    assert c.history[-1].iterations <= 3  # warm again (not IPOPT's cold start)


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed", "rti"])
def test_nan_estimate_falls_back_and_the_loop_recovers(arm, arm_design, ref, solver):
    # Bug: the NaN QPs of that step (their statistics unread for QP_STATS_AFTER
    # iterations) broke qpOASES's hot-start state; every later warm QP returned NaN
    # multipliers with a finite step, the NaN-blind test passed ("Solve_Succeeded" after
    # 3 iterations, whatever the residual) and the controller kept NaN multipliers.
    class NanOnce:  # θ̂ is NaN at the third update only
        def __init__(self):
            self.n = 0

        @property
        def theta_hat(self):
            return np.full(2, np.nan) if self.n == 3 else arm.theta_nominal

        def update(self, x, u=None):
            self.n += 1
            return self.theta_hat

    c = LBNMPC(arm_design, estimator=NanOnce(), reference=ref, solver=solver,
               soft="terminal")
    x = X0.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k in range(7):
            u = c.step(x, k)
            assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 5 + 1e-9)
            if c.last.success:
                assert np.isfinite(c._lam_g).all() and np.isfinite(c._lam_x).all(), k
            x = arm.simulate_step(x, u)
    ok = [h.success for h in c.history]
    assert ok == [True, True, False, True, True, True, True], [h.status for h in c.history]
    assert "Solve_Succeeded" not in c.history[2].status


OPTIONS = [{"variant": "lbnmpc", "soft": "terminal", "terminal": False},
           {"variant": "ampc", "soft": "terminal"},
           {"variant": "nmpc", "soft": True},
           {"variant": "lbnmpc", "soft": "all", "input_cost": "absolute"},
           {"variant": "nmpc", "soft": False, "terminal": False}]  # no kept row: nr = 0


@pytest.mark.parametrize("kw", OPTIONS, ids=lambda kw: "-".join(map(str, kw.values())))
def test_options_reach_the_same_minimizer(arm, arm_design, ref, kw):
    # Holds: "sqp" and "sqp-condensed" agree to rounding, and their closed loop costs the
    # same as IPOPT's (no terminal row: IPOPT's interior point stops ~1e-7 relative
    # higher and its late-horizon inputs differ by up to 3e-3 on a flat valley).
    runs = {}
    for solver in ("ipopt", "sqp", "sqp-condensed"):
        c = LBNMPC(arm_design, reference=ref, solver=solver, **kw)
        r = _quiet_sim(c, arm, 12)
        assert not any(h.fallback for h in c.history), [h.status for h in c.history]
        runs[solver] = (r.u, float(r.stage_cost.sum()))
    np.testing.assert_allclose(runs["sqp"][0], runs["sqp-condensed"][0], rtol=0, atol=1e-7)
    cost0 = runs["ipopt"][1]
    assert abs(runs["sqp"][1] - cost0) / cost0 < 1e-6
    assert np.max(np.abs(runs["sqp"][0] - runs["ipopt"][0])) < 1e-3


def test_jit_sqp_agrees_with_the_interpreted_one(arm, arm_design, ref, tmp_path,
                                                  monkeypatch):
    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    cj = LBNMPC(arm_design, reference=ref, solver="sqp", soft="terminal", jit=True)
    s = cj.solver.function
    assert s.condensing == "symbolic" and "External" in s.qpd.fn.class_name()
    assert list(tmp_path.glob("sc_qp_*.so"))
    c = LBNMPC(arm_design, reference=ref, solver="sqp", soft="terminal")
    rj, r = _quiet_sim(cj, arm, 12), _quiet_sim(c, arm, 12)
    assert not any(h.fallback for h in cj.history)
    np.testing.assert_allclose(rj.u, r.u, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(_quiet_sim(cj, arm, 12).u, rj.u)  # reset: External kept


def test_violation_is_nan_and_inf_safe(arm_design, ref):
    c = LBNMPC(arm_design, reference=ref, solver="sqp", soft="terminal")
    b = c.built
    w = np.clip(np.zeros(b.n_w), b.lbx, b.ubx)
    g = np.clip(np.zeros(b.lbg.size), b.lbg, b.ubg)
    assert violation(w, g, c.built) == 0.0
    for arr, i in ((w, 0), (g, 0), (g, -1)):
        for bad in (np.nan, np.inf, -np.inf):
            a = arr.copy()
            a[i] = bad
            v = violation(a, g, c.built) if arr is w else violation(w, a, c.built)
            assert v == np.inf, (bad, i)
    g2 = g.copy()
    g2[b.idx_g_terminal] = b.ubg[b.idx_g_terminal] + 0.25
    assert violation(w, g2, c.built) == pytest.approx(0.25)


@pytest.mark.parametrize("nu_rows", ["T", "T+1"])
def test_reference_window_is_the_held_index_formula(nu_rows):
    rng = np.random.default_rng(3)
    T = 6
    x = rng.standard_normal((T + 1, 2))
    u = rng.standard_normal((T if nu_rows == "T" else T + 1, 1))
    r = Reference(x, u)
    for N in (0, 1, 3, T, T + 2):
        for k in range(T + 4):
            xr, ur = r.window(k, N)
            ix = np.minimum(np.arange(k, k + N + 1), x.shape[0] - 1)
            iu = np.minimum(np.arange(k, k + N), u.shape[0] - 1)
            np.testing.assert_array_equal(xr, x[ix])
            np.testing.assert_array_equal(ur, u[iu])
            assert xr.shape == (N + 1, 2) and ur.shape == (N, 1)
            # copies, never views of the (read-only) reference
            assert xr.flags.writeable and ur.flags.writeable
            assert not np.shares_memory(xr, r.x) and not np.shares_memory(ur, r.u)
    with pytest.raises(ValueError):
        r.window(-1, 3)


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed"])
def test_a_renewed_qp_solver_prints_no_banner(arm_design, ref, solver, capfd):
    # The QP solver is rebuilt after a failed solve, and every new qpOASES memory prints
    # its licence banner from C++ to fd 1 (it once broke a campaign's output): the renewal
    # must be silenced, also after the controller's first quiet solves are used up.
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft=False)
    x = ref.x[0] + 1e-3
    for k in range(5):
        c.step(x, k)
    capfd.readouterr()
    b = c.built
    b.ubg[b.idx_g_terminal] = _impossible_step(c, x, 5)
    c.step(x, 6)
    assert c.history[-2].fallback and not c.history[-1].fallback
    out = capfd.readouterr().out
    assert "qpOASES" not in out, out[:300]
    # nor the failing QPs' own messages (the controller reports the failure itself)
    assert "ERROR" not in out, out[:300]


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed"])
def test_a_converged_solve_reads_its_last_qps_status(arm_design, ref, solver):
    # The first QP_STATS_AFTER QPs of a solve go unread; the QP whose multipliers a
    # converged solve returns must still be checked (pr and du cannot see wrong signs).
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal")
    x = ref.x[0] + 1e-3
    for k in range(3):
        c.step(x, k)
    s = c.solver.function
    s.working_set = False  # every QP through qpOASES

    class FailingStats:
        def stats(self):
            return {"success": False, "return_status": "injected"}

        def ret(self):  # the fused iteration's return code ("sqp")
            return 17

    owner = s.qp if s.fused is None else s.fused
    real = owner.buf
    owner.buf = FailingStats()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c.step(x + 1e-3, 3)  # a new point: at least one QP runs
    finally:
        owner.buf = real
    why = "injected" if s.fused is None else "returned 17"
    assert not c.history[-1].success and why in c.history[-1].status


def test_requested_ipopt_output_is_not_swallowed(arm_design, ref, capfd):
    # Only the QP calls drop CasADi's Python-routed output: IPOPT's iteration log, when a
    # user asks for it, still shows (after the first quiet solves of a build).
    c = LBNMPC(arm_design, reference=ref, solver="ipopt", soft="terminal",
               solver_options={"ipopt": {"print_level": 5}})
    x = ref.x[0] + 1e-3
    for k in range(5):
        c.step(x, k)
    out = capfd.readouterr().out
    assert "iter" in out and "objective" in out, out[:300]


def test_own_loop_sqps_take_their_options_and_refuse_others(arm_design, ref):
    # "sqp" used to pass solver_options to sqpmethod; its own loop must honour the ones it
    # has and refuse the rest rather than drop them.
    c = LBNMPC(arm_design, reference=ref, solver="sqp", soft="terminal",
               solver_options={"max_iter": 7, "tol_du": 1e-5, "slack_reg": 1e-6})
    s = c.solver.function
    assert (s.max_iter, s.tol_du, s.condensing) == (7, 1e-5, "symbolic")
    assert s.Hzz[-1, -1] == 1e-6  # the slack's regularization
    for solver in ("sqp", "sqp-condensed"):
        with pytest.raises(ValueError, match="takes the options"):
            LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal",
                   solver_options={"max_itr": 7})


@pytest.mark.parametrize("jit", [True, False])
def test_readout_residual_equals_the_numpy_check_on_hostile_points(arm_design, ref, jit):
    # The compiled residual check (C's fmax skips NaN) must say what violation() says:
    # NaN or +inf anywhere -> inf; -inf bounds are unbounded sides; bounds edited in
    # place are read. Without jit numpy reads the solution.
    c = LBNMPC(arm_design, reference=ref, solver="rti", soft="terminal", jit=jit)
    assert c._readout.compiled == jit
    b = c.built
    rng = np.random.default_rng(3)
    x = X0.copy()
    saved = b.ubx.copy(), b.lbg.copy()
    n_inf = 0
    try:
        for trial in range(300):
            w = np.clip(rng.normal(size=b.n_w), b.lbx, b.ubx)
            if trial % 3 == 0:
                w = w + 0.01 * rng.normal(size=b.n_w)
            g = np.clip(rng.normal(size=b.lbg.size), b.lbg, b.ubg)
            if trial % 5 == 1:
                (w if trial % 2 else g)[rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
            if trial % 7 == 2:
                b.ubx[rng.integers(b.n_w)] = rng.choice([np.nan, -1.0, np.inf])
            if trial % 11 == 3:
                b.lbg[rng.integers(b.lbg.size)] = rng.choice([np.nan, -np.inf, 0.5])
            got = c._readout(w, g, 0.0, x, x)["violation"]
            want = violation(w, g, c.built)
            n_inf += want == np.inf
            assert got == want or (np.isfinite(want)
                                   and abs(got - want) <= 1e-15 * max(1.0, want)), (trial, got,
                                                                                    want)
            b.ubx[:], b.lbg[:] = saved
    finally:
        b.ubx[:], b.lbg[:] = saved
    assert n_inf >= 30  # the hostile cases ran


@pytest.mark.parametrize("jit", [True, False])
def test_readout_plan_is_the_solution_read_by_hand(arm, arm_design, ref, jit):
    c = LBNMPC(arm_design, reference=ref, solver="sqp", soft="terminal", jit=jit)
    assert c._readout.compiled == jit
    x = X0.copy()
    for k in range(3):
        x = arm.simulate_step(x, c.step(x, k))
    b = c.built
    h = c.last
    iu = b.idx_u.ravel()
    w = np.zeros(b.n_w)
    w[iu] = h.u_plan.ravel() + 10.0  # some beyond the input bounds
    w[b.idx_xn.ravel()] = h.x_nominal[1:].ravel()
    w[b.idx_xl.ravel()] = h.x_learned[1:].ravel()
    w[b.idx_s] = 0.25
    r = c._readout(w, np.zeros(b.lbg.size), 3.0, x, x)
    np.testing.assert_array_equal(r["U"].ravel(), np.clip(w[iu], b.lbx[iu], b.ubx[iu]))
    assert np.any(r["U"].ravel() != w[iu])
    np.testing.assert_array_equal(r["x_nominal"], np.vstack([x, h.x_nominal[1:]]))
    np.testing.assert_array_equal(r["x_learned"], np.vstack([x, h.x_learned[1:]]))
    assert r["slack"] == 0.25
    assert r["state_slack"] == (0.25 if b.idx_s_state.size else 0.0)
    assert r["cost"] == pytest.approx((3.0 - b.slack_weights @ w[b.idx_s]) / b.scale,
                                      rel=1e-14)


def test_a_large_readout_is_not_compiled(arm_design, ref, monkeypatch):
    # gcc spent 13.7 GB and 9 minutes, unfinished, on the nx = 48 read-out (52 433
    # instructions): beyond READOUT_COMPILE_MAX numpy reads the solution, with jit on.
    import lbnmpc.mpc.readout as readout

    c = LBNMPC(arm_design, reference=ref, solver="rti", soft="terminal", jit=True)
    assert c._readout.compiled
    monkeypatch.setattr(readout, "READOUT_COMPILE_MAX", 100)
    small = readout.Readout(c.built, 4, c._X0_H, c._X0_h, jit=True)
    assert not small.compiled
    b = c.built
    w = np.clip(np.zeros(b.n_w), b.lbx, b.ubx)
    g = np.clip(np.zeros(b.lbg.size), b.lbg, b.ubg)
    a, r = small(w, g, 1.0, X0, X0), c._readout(w, g, 1.0, X0, X0)
    for key in ("violation", "slack", "state_slack", "cost", "X0_excess"):
        assert a[key] == pytest.approx(r[key], rel=1e-14, abs=1e-15), key
    for key in ("U", "x_nominal", "x_learned"):
        np.testing.assert_array_equal(a[key], r[key])


@pytest.mark.parametrize("jit", [True, False])
def test_a_measurement_outside_the_premise_region_loses_the_guarantee(arm_design, ref, jit):
    # The tube's premise: the true state starts in X ∩ (W's region). The read-out reports
    # the excess (compiled or numpy); the step must name it and drop the guarantee.
    c = LBNMPC(arm_design, reference=ref, solver="rti", soft="terminal", jit=jit)
    H, h = c._X0_H, c._X0_h
    inside = X0.copy()
    assert float((H @ inside - h).max()) < 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c.step(inside, 0)
        assert "outside X ∩ W region" not in c.last.guarantee_reason
        i = int(np.argmax(H @ inside - h))
        d = H[i] / np.linalg.norm(H[i])
        t = (h[i] - H[i] @ inside) / (H[i] @ d) + 0.02 / np.linalg.norm(H[i])
        outside = inside + t * d
        excess = float((H @ outside - h).max())
        assert excess > 1e-3
        c.step(outside, 1)
    assert not c.last.guaranteed
    assert "outside X ∩ W region" in c.last.guarantee_reason, c.last.guarantee_reason
    assert f"{excess:.3g}" in c.last.guarantee_reason
