"""The solver options of the online MPC (issue 6): same results as IPOPT, failures caught."""

import time

import casadi as ca
import numpy as np
import pytest

from lbnmpc.design import design
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC
from lbnmpc.mpc.solvers import REMOVED, RTI_STATUS, SOLVERS, compile_cached
from lbnmpc.reference import paper_reference
from lbnmpc.simulation import simulate

X0 = np.array([0.5, 0.2, 0.05, 0.1])
T = 40


@pytest.fixture(scope="module")
def ref(arm, arm_design):
    return paper_reference(arm, T, arm_design.N)


def run(c, arm, steps=T):
    """Inputs and realized cost of a closed loop from the paper's x0."""
    r = simulate(c, X0, steps, plant=arm)
    return r.u, float(r.stage_cost.sum())


@pytest.fixture(scope="module")
def ipopt_runs(arm, arm_design, ref):
    out = {}
    for key, kw in (("lbnmpc", {"soft": "terminal"}), ("soft_all", {"soft": True}),
                    ("nmpc", {"variant": "nmpc", "soft": "terminal"})):
        c = LBNMPC(arm_design, reference=ref, solver="ipopt", **kw)
        out[key] = run(c, arm)
    return out


def test_solver_names(arm_design, ref):
    """Issue 28: at most five names; a removed one says why it was removed."""
    assert SOLVERS == ("auto", "ipopt", "sqp", "sqp-condensed", "rti")
    with pytest.raises(ValueError, match="solver must be one of"):
        LBNMPC(arm_design, reference=ref, solver="osqp")
    for name in ("fatrop", "sqp-hpipm", "sqp-qrqp", "rti-qrqp", "sqp-ms", "sqp-codegen",
                 "sqp-exact"):
        assert name in REMOVED
        with pytest.raises(ValueError, match=f"solver '{name}' was removed"):
            LBNMPC(arm_design, reference=ref, solver=name)


CASES = [(s, p) for s in ("sqp", "sqp-condensed", "rti")
         for p in ("lbnmpc", "soft_all", "nmpc")]


@pytest.mark.parametrize(("solver", "problem"), CASES)
def test_same_closed_loop_as_ipopt(arm, arm_design, ref, ipopt_runs, solver, problem):
    kw = {"lbnmpc": {"soft": "terminal"}, "soft_all": {"soft": True},
          "nmpc": {"variant": "nmpc", "soft": "terminal"}}[problem]
    c = LBNMPC(arm_design, reference=ref, solver=solver, **kw)
    U, cost = run(c, arm)
    U0, cost0 = ipopt_runs[problem]
    assert not any(h.fallback for h in c.history), [h.status for h in c.history
                                                    if h.fallback]
    if solver == "rti":
        # One QP per sample (more only while a hard row is violated): an approximation,
        # close to the converged loop in cost; the inputs differ in the transients.
        assert abs(cost - cost0) / cost0 < 5e-3
        assert any(h.status == RTI_STATUS for h in c.history)
        assert np.median([h.iterations for h in c.history]) <= 2
    else:
        assert np.max(np.abs(U - U0)) < 1e-3
        assert abs(cost - cost0) / cost0 < 1e-4


@pytest.mark.parametrize("soft", ["terminal", True])
def test_rti_with_a_step_tolerance_tracks_the_converged_loop(arm, arm_design, ref,
                                                             ipopt_runs, soft):
    # The same back-off as the IPOPT run, so that both solve the same problem.
    c = LBNMPC(arm_design, reference=ref, solver="rti", soft=soft,
               solver_options={"rti_step_tol": 1e-2, "rti_max_iter": 5},
               constraint_backoff=1e-6)
    U, cost = run(c, arm)
    U0, cost0 = ipopt_runs["lbnmpc" if soft == "terminal" else "soft_all"]
    assert np.max(np.abs(U - U0)) < 1e-3
    assert abs(cost - cost0) / cost0 < 1e-4


def test_learning_run_matches_ipopt(arm, arm_design, ref):
    res = {}
    for solver in ("ipopt", "sqp", "sqp-condensed", "rti"):
        c = LBNMPC(arm_design, estimator=ConcurrentLearningEstimator(arm), reference=ref,
                   soft="terminal", solver=solver)
        res[solver] = run(c, arm)
        assert not any(h.fallback for h in c.history)
    for solver in ("sqp", "sqp-condensed", "rti"):
        assert abs(res[solver][1] - res["ipopt"][1]) / res["ipopt"][1] < 1e-3


@pytest.mark.parametrize("solver", ["ipopt"])
def test_plans_satisfy_constraints_and_trajectories_are_consistent(arm, arm_design, ref,
                                                                   solver):
    # Multiple shooting: the gaps are real constraints, so the predicted nominal
    # trajectory agreeing with the model's rollout is a property of the solution (the
    # condensed solvers compute it by rollout, which would make the check vacuous).
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal")
    x = X0.copy()
    for k in range(10):
        u = c.step(x, k)
        h = c.last
        assert not h.fallback
        assert h.constraint_violation < 1e-6
        # the nominal trajectory is the nominal model's rollout of the plan
        xs = [x]
        for uk in h.u_plan:
            xs.append(arm.step(xs[-1], uk))
        np.testing.assert_allclose(h.x_nominal, np.array(xs), atol=1e-7)
        x = arm.simulate_step(x, u)


def _impossible(c):
    """Make the hard terminal constraint impossible (ellipsoid level below its minimum)."""
    b = c.built
    b.ubg[b.idx_g_terminal] = -2.0


@pytest.mark.parametrize("solver", ["sqp", "sqp-condensed", "rti", "ipopt"])
def test_impossible_problem_is_reported_and_falls_back(arm_design, ref, solver):
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft=False)
    x = ref.x[0] + 1e-3  # next to the reference: the hard problem is feasible
    c.step(x, 0)
    c.step(x, 1)
    assert not c.last.fallback, c.last.status
    _impossible(c)
    u = c.step(x, 2)
    assert c.last.fallback and not c.last.success
    # The impossible terminal constraint also breaks Lemma 1's candidate: the recovery
    # problem runs and the step is reported without a guarantee.
    assert c.last.recovery and not c.last.guaranteed
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 5 + 1e-9)


def test_rti_failure_then_recovers(arm, arm_design, ref):
    c = LBNMPC(arm_design, reference=ref, solver="rti", soft="terminal")
    x = X0.copy()
    for k in range(12):
        if k == 5:
            c.inject_failure(1)
        u = c.step(x, k)
        x = arm.simulate_step(x, u)
    fb = [h.fallback for h in c.history]
    assert fb[5] and not any(fb[6:])
    # after a fallback (no multipliers) the RTI converges once, then iterates again
    assert c.history[6].status == "Solve_Succeeded"
    assert c.history[8].status == RTI_STATUS


def test_stage_structure_of_the_nlp(arm_design, ref):
    for kw in ({"soft": False}, {"soft": "terminal"}, {"soft": True},
               {"variant": "nmpc"}, {"variant": "ampc"}):
        b = LBNMPC(arm_design, reference=ref, **kw).built
        N = arm_design.N
        assert len(b.stage_nx) == N + 1 and len(b.stage_nu) == N
        assert len(b.stage_ng) == N + 1
        assert sum(b.stage_nx) + sum(b.stage_nu) == b.n_w
        assert sum(b.stage_ng) + sum(b.stage_nx[1:]) == b.lbg.size
        assert b.idx_u.shape == (N, 2)
        # gap rows x_{k+1} − F: +I on the next stage's states
        J = ca.Function("J", [b.nlp["x"], b.nlp["p"]],
                        [ca.jacobian(b.nlp["g"], b.nlp["x"])])(np.zeros(b.n_w),
                                                               np.zeros(b.n_p))
        J = np.array(J)
        col = b.stage_nx[0] + b.stage_nu[0]
        for k, rows in enumerate(b.idx_g_gap):
            np.testing.assert_array_equal(J[np.ix_(rows, range(col, col + len(rows)))],
                                          np.eye(len(rows)))
            col += b.stage_nx[k + 1] + (b.stage_nu[k + 1] if k + 1 < N else 0)


def test_compile_cached_reuses_the_library(tmp_path, monkeypatch):
    monkeypatch.setenv("LBNMPC_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 3)
    f = ca.Function("cache_probe", [x], [ca.sin(x) * 2])
    g1 = compile_cached(f)
    libs = list(tmp_path.glob("cache_probe_*.so"))
    assert len(libs) == 1
    built_at = libs[0].stat().st_mtime_ns
    # A second call must load the cached library, not compile again.
    import subprocess

    def no_compiler(*a, **k):
        raise AssertionError("compile_cached ran the compiler for a cached function")

    monkeypatch.setattr(subprocess, "run", no_compiler)
    monkeypatch.setattr(subprocess, "check_call", no_compiler)
    monkeypatch.setattr(subprocess, "check_output", no_compiler)
    t0 = time.perf_counter()
    g2 = compile_cached(f)
    assert time.perf_counter() - t0 < 2.0
    assert list(tmp_path.glob("cache_probe_*.so")) == libs
    assert libs[0].stat().st_mtime_ns == built_at
    v = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.array(g1(v)).ravel(), 2 * np.sin(v))
    np.testing.assert_allclose(np.array(g2(v)).ravel(), 2 * np.sin(v))


def test_stabilization_matches_ipopt(arm_design):
    """Small objective values: the SQP's stationarity tolerance must not stop early."""
    x0 = np.array([0.03, -0.02, 0.0, 0.05])
    res = {}
    for solver in ("ipopt", "sqp", "rti"):
        c = LBNMPC(arm_design, solver=solver)
        res[solver] = float(simulate(c, x0, 40).stage_cost.sum())
    for solver in ("sqp", "rti"):
        assert abs(res[solver] - res["ipopt"]) / res["ipopt"] < 1e-4


def test_second_plant_cold_start_and_soft():
    """Chen–Allgower: full Gauss–Newton steps from a cold guess oscillate; the cold start
    goes to IPOPT and the warm SQP matches it."""
    from lbnmpc.plants import chen_allgower

    p = chen_allgower()
    # remainder=False: its input gain changes sign at x2 = 0.25, the fixed point diverges.
    d = design(p, 0.5 * np.eye(2), np.eye(1), 10, tau=0.5, verify=False,
               W_region_x=([-0.5, -0.5], [0.5, 0.5]), W_region_u=([-1.0], [1.0]),
               remainder=False)
    for soft in (False, True):
        costs = {}
        for solver in ("ipopt", "sqp"):
            c = LBNMPC(d, solver=solver, soft=soft)
            costs[solver] = float(simulate(c, [0.2, -0.2], 30).stage_cost.sum())
            assert not any(h.fallback for h in c.history)
        assert abs(costs["sqp"] - costs["ipopt"]) / costs["ipopt"] < 1e-4


# ------------------------------------------------------------------ issue 15: scale
KEPT = ("auto", "sqp", "sqp-condensed", "rti")


@pytest.fixture(scope="module")
def chain_design():
    """A large problem: the chain with nx = 12 (stage size 24 + 6 in the LBNMPC)."""
    from lbnmpc.plants.chain import pendulum_chain

    p = pendulum_chain(6)
    return design(p, 10.0 * np.eye(p.nx), np.eye(p.nu), 10, verify=False)


def _chain_loop(d, solver, steps=12):
    p = d.plant
    c = LBNMPC(d, solver=solver, soft="terminal")
    m = p.nx // 2
    x = np.concatenate([0.3 * np.cos(np.arange(m)), np.zeros(m)])
    U = []
    for k in range(steps):
        U.append(c.step(x, k))
        x = np.asarray(p.step(x, U[-1], p.theta_true), float).ravel()
    return c, np.array(U)


@pytest.mark.parametrize("solver", [s for s in KEPT if s != "rti"])
def test_kept_backends_reach_ipopt_on_the_small_problem(arm, arm_design, ref, ipopt_runs,
                                                        solver):
    c = LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal")
    U, cost = run(c, arm)
    U0, cost0 = ipopt_runs["lbnmpc"]
    assert not any(h.fallback for h in c.history), [h.status for h in c.history
                                                    if h.fallback]
    assert np.max(np.abs(U - U0)) < 1e-3
    assert abs(cost - cost0) / cost0 < 1e-4


@pytest.mark.parametrize("solver", KEPT)
def test_kept_backends_reach_ipopt_on_the_large_problem(chain_design, solver):
    c0, U0 = _chain_loop(chain_design, "ipopt")
    c, U = _chain_loop(chain_design, solver)
    assert not any(h.fallback for h in c.history), [h.status for h in c.history
                                                    if h.fallback]
    # rti: one QP per step, an approximation of the converged plan (4e-2 seen on the
    # transient's second step, 1e-13 once it has settled)
    assert np.max(np.abs(U - U0)) < (5e-2 if solver == "rti" else 1e-5)


def test_auto_picks_what_the_rule_says(arm_design, chain_design, ref):
    from lbnmpc.mpc.solvers import AUTO_DENSE_MAX, auto_solver

    small = LBNMPC(arm_design, reference=ref, soft="terminal")  # the default is "auto"
    assert small.solver.name == auto_solver(small.built) == "sqp"
    # the measured crossover (bench_scale): "sqp" faster on the 2-link chain at N = 20
    # (4 · 20 · 2) and on the 3-link one at N = 10 (6 · 10 · 3), "sqp-condensed" on the
    # 2-link chain at N = 30 (4 · 30 · 2); the manipulator is 4 · 7 · 2
    assert 6 * 10 * 3 <= AUTO_DENSE_MAX < 4 * 30 * 2
    large = LBNMPC(chain_design, soft="terminal", solver="auto")
    assert large.solver.name == auto_solver(large.built) == "sqp-condensed"
    # a long horizon on a small plant: nx·N·nu = 200 is small, but the symbolic Gram
    # (N³·nu²·nx = 2e6) measured twice as slow as the numeric condensing
    from lbnmpc.mpc.solvers import AUTO_GRAM_MAX
    from lbnmpc.plants.chain import pendulum_chain

    p = pendulum_chain(1)
    d = design(p, 10.0 * np.eye(p.nx), np.eye(p.nu), 100, verify=False)
    long_ = LBNMPC(d, soft="terminal")
    assert 2 * 100 * 1 <= AUTO_DENSE_MAX and 100 ** 3 * 2 > AUTO_GRAM_MAX >= 50 ** 3 * 2
    assert long_.solver.name == auto_solver(long_.built) == "sqp-condensed"


def test_numeric_condensing_matches_casadi_differentiation(chain_design):
    # The QP data of the numeric condensing against an independent oracle at the same
    # point: CasADi differentiating the composition w(z) (the states simulated from the
    # inputs) — the sensitivities S = ∂w/∂z, the Gauss–Newton Hessian Sᵀ H_gn(w) S
    # (with a terminal multiplier), the gradient and the kept rows.
    c = LBNMPC(chain_design, soft="terminal", solver="sqp-condensed")
    s = c.solver.function
    b = c.built
    rng = np.random.default_rng(0)
    z = 0.3 * rng.standard_normal(s.nz)
    p = 0.2 * rng.standard_normal(b.n_p)
    lam = np.zeros(s.nc)
    lam[s.i_row_term] = 0.7
    s.lin.arg[0][:], s.lin.arg[1][:], s.lin.arg[2][:] = z, p, lam
    s.lin()
    s._qp_data(lam)
    zs, ps = ca.SX.sym("z", s.nz), ca.SX.sym("p", b.n_p)
    w = b.w_of_z(zs, ps)
    nlp = ca.Function("nlp", [b.nlp["x"], b.nlp["p"]], [b.nlp["f"], b.nlp["g"]])
    f, g = nlp(w, ps)
    lam_g = np.zeros(b.lbg.size)
    lam_g[s.rows] = lam[:s.rows.size]
    S = ca.jacobian(w, zs)
    H = ca.mtimes([S.T, b.hess_gn(w, ps, 1.0, ca.DM(lam_g)), S])
    oracle = ca.Function("o", [zs, ps], [H, ca.gradient(f, zs), ca.jacobian(g, zs)])
    H, grad, A = (np.asarray(v) for v in oracle(z, p))
    # Regularization only differs (the full space's 1e-8 on the cost-free trajectory and
    # the slack carries against the numeric condensing's 1e-8 on the slack alone).
    u = np.arange(b.idx_u.size)
    np.testing.assert_allclose(s.Hq[np.ix_(u, u)], H[np.ix_(u, u)], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.Hq, H, rtol=0, atol=2e-8)
    assert np.max(np.abs(H[np.ix_(u, u)])) > 0.1
    np.testing.assert_allclose(s.grad, grad.ravel(), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s.Aq[:s.rows.size], A[s.rows], rtol=1e-9, atol=1e-12)
    # the bounded states' rows are rows of S
    Sz = np.asarray(ca.Function("s", [zs, ps], [S])(z, p))
    np.testing.assert_allclose(s.Aq[s.rows.size:], Sz[s.y[s.sb]], rtol=1e-9, atol=1e-12)


def test_symbolic_qp_data_matches_the_numeric_condensing(chain_design):
    # "sqp" writes H and A with one SX function; "sqp-condensed" computes them with
    # numpy. Same point, same terminal multiplier: the same QP (to rounding).
    s_num = LBNMPC(chain_design, soft="terminal", solver="sqp-condensed").solver.function
    s_sym = LBNMPC(chain_design, soft="terminal", solver="sqp").solver.function
    assert s_sym.condensing == "symbolic" and s_num.condensing == "numeric"
    assert not s_sym.working_set and s_num.working_set
    # the numeric one batches a stage's nominal and learned blocks; the symbolic one
    # writes the blocks out one by one, so the comparison below checks the batching too
    assert len(s_num.steps) < len(s_num.blocks)
    rng = np.random.default_rng(1)
    z = 0.3 * rng.standard_normal(s_num.nz)
    p = 0.2 * rng.standard_normal(s_num.n_p)
    for lam_t in (0.0, 0.7, -0.2):  # a negative estimate counts as 0 in both
        lam = np.zeros(s_num.nc)
        lam[s_num.i_row_term] = lam_t
        for s in (s_num, s_sym):
            s.lin.arg[0][:], s.lin.arg[1][:], s.lin.arg[2][:] = z, p, lam
            s.lin()
            s._qp_data(lam)
        scale = np.max(np.abs(s_num.Hq))
        np.testing.assert_allclose(s_sym.Hq, s_num.Hq, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(s_sym.Aq, s_num.Aq, rtol=0, atol=1e-12)
        assert np.array_equal(s_sym.Hq, s_sym.Hq.T)
    # the symbolic data reach the QP (its h and a buffers are the function's outputs)
    qi = s_sym.qp.i_in
    assert np.shares_memory(s_sym.qp.arg[qi["h"]], s_sym.Hq)
    assert np.shares_memory(s_sym.qp.arg[qi["a"]], s_sym.Aq)


def _random_qp(rng, n, m, g_scale, box):
    """A random strictly convex QP (rows in [-1, 1], variables in [-box, box]) and
    qpOASES's solution with its multipliers (round-off ones set to 0)."""
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    g = rng.standard_normal(n) * g_scale
    A = rng.standard_normal((m, n))
    lba, uba = -np.ones(m), np.ones(m)
    lbx, ubx = -box * np.ones(n), box * np.ones(n)
    qp = ca.conic("t", "qpoases", {"h": ca.Sparsity.dense(n, n),
                                   "a": ca.Sparsity.dense(m, n)}, {"printLevel": "none"})
    sol = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    x, la, lx = (np.asarray(sol[k]).ravel() for k in ("x", "lam_a", "lam_x"))
    la[np.abs(la) < 1e-12], lx[np.abs(lx) < 1e-12] = 0.0, 0.0
    return (H, g, A, lba, uba, lbx, ubx), (x, la, lx)


def test_working_set_qp_accepts_only_optimal_working_sets():
    # A random strictly convex QP solved by qpOASES; its working set must reproduce the
    # solution and multipliers, and a wrong working set must be refused.
    from lbnmpc.mpc.solvers.qp import working_set_qp

    (H, g, A, lba, uba, lbx, ubx), (x, la, lx) = _random_qp(np.random.default_rng(1), 8, 6,
                                                            5.0, 0.3)
    assert np.count_nonzero(la) + np.count_nonzero(lx) >= 2  # some rows/bounds active
    got = working_set_qp(H, g, A, lba, uba, lbx, ubx, la, lx)
    assert got is not None
    np.testing.assert_allclose(got[0], x, atol=1e-9)
    np.testing.assert_allclose(got[1], la, atol=1e-8)
    np.testing.assert_allclose(got[2], lx, atol=1e-8)
    # the unconstrained working set is not optimal here (some bound is violated)
    assert working_set_qp(H, g, A, lba, uba, lbx, ubx, 0 * la, 0 * lx) is None
    # nor is the right set with one bound on the wrong side
    j = int(np.flatnonzero(lx)[0])
    wrong = lx.copy()
    wrong[j] = -wrong[j]
    assert working_set_qp(H, g, A, lba, uba, lbx, ubx, la, wrong) is None


def test_working_set_repairs_reach_the_qp_solution_from_a_nearby_working_set():
    """A warm start's working set is off by a few members when the plan moves: from the
    optimal set with one or two members dropped or wrongly added, the repairs reach
    qpOASES's solution on random strictly convex QPs (each accepted only by the KKT
    check); with no repair every one of those starts is refused."""
    from lbnmpc.mpc.solvers.qp import REPAIRS, working_set_qp

    rng = np.random.default_rng(3)
    tried = reached = 0
    for _ in range(60):
        n, m = int(rng.integers(4, 25)), int(rng.integers(2, 15))
        (H, g, A, lba, uba, lbx, ubx), (x, la, lx) = _random_qp(rng, n, m, 3.0, 0.4)
        ws = np.concatenate([np.sign(la), np.sign(lx)])
        for j in rng.permutation(ws.size)[:int(rng.integers(1, 3))]:
            # drop an active member, or add an inactive one at a random side
            ws[j] = 0.0 if ws[j] else rng.choice([-1.0, 1.0])
        start = (ws[:m], ws[m:])
        if working_set_qp(H, g, A, lba, uba, lbx, ubx, *start) is not None:
            continue  # the change did not matter (a degenerate member)
        tried += 1
        got = working_set_qp(H, g, A, lba, uba, lbx, ubx, *start, repairs=REPAIRS)
        if got is not None:
            reached += 1
            np.testing.assert_allclose(got[0], x, atol=1e-8)
    assert tried >= 30 and reached >= 0.7 * tried, (tried, reached)  # 48 of 60 seen


def test_working_set_qp_recovers_constructed_kkt_points():
    # QPs built around a known KKT point (active rows, equalities and fixed bounds with
    # multipliers of the right sign): the shortcut must return that point and multipliers,
    # and refuse once one multiplier has the wrong sign.
    from lbnmpc.mpc.solvers.qp import working_set_qp

    rng = np.random.default_rng(5)
    for _ in range(60):
        n, m = int(rng.integers(3, 30)), int(rng.integers(1, 20))
        M = rng.standard_normal((n, n))
        H = M @ M.T + 0.1 * np.eye(n)
        A = rng.standard_normal((m, n))
        x = 0.3 * rng.standard_normal(n)
        ax = A @ x
        act = np.zeros(m, bool)
        act[rng.permutation(m)[:max(1, min(m, n) // 3)]] = True
        la = np.zeros(m)
        la[act] = rng.choice([-1.0, 1.0], act.sum()) * (0.1 + rng.random(act.sum()))
        lba, uba = ax - 1 - rng.random(m), ax + 1 + rng.random(m)
        lba[act & (la < 0)], uba[act & (la > 0)] = ax[act & (la < 0)], ax[act & (la > 0)]
        eq = act & (rng.random(m) < 0.3)
        lba[eq], uba[eq] = ax[eq], ax[eq]
        fx = rng.random(n) < 0.2
        lx = np.zeros(n)
        lx[fx] = rng.choice([-1.0, 1.0], fx.sum()) * (0.1 + rng.random(fx.sum()))
        lbx, ubx = x - 1 - rng.random(n), x + 1 + rng.random(n)
        lbx[fx & (lx < 0)], ubx[fx & (lx > 0)] = x[fx & (lx < 0)], x[fx & (lx > 0)]
        g = -(H @ x + A.T @ la + lx)
        got = working_set_qp(H, g, A, lba, uba, lbx, ubx, la, lx)
        assert got is not None
        np.testing.assert_allclose(got[0], x, atol=1e-8)
        np.testing.assert_allclose(got[1], la, atol=1e-8)
        np.testing.assert_allclose(got[2], lx, atol=1e-8)
        ineq = np.flatnonzero(act & ~eq)
        if ineq.size:  # an inequality held at the side its multiplier's sign does not say
            j = int(ineq[0])
            g2 = g + 2 * la[j] * A[j]  # the same point, multiplier -la[j]
            assert working_set_qp(H, g2, A, lba, uba, lbx, ubx, la, lx) is None


def test_working_set_qp_refuses_an_inaccurate_slack_solve():
    # A slack carries 1e-8 curvature and a 1e3 linear cost: the Schur complement then
    # loses digits, and the shortcut once returned points 1.5e-5 off the QP's solution
    # (an active row left inside its bound) that passed its feasibility test. The result
    # must be the solution to rounding, or None (then qpOASES solves the QP).
    from lbnmpc.mpc.solvers.qp import working_set_qp

    rng = np.random.default_rng(0)
    refused = 0
    for _ in range(40):
        n = 6
        H = np.diag(np.r_[rng.uniform(1, 100, n - 1), 1e-8])
        a = np.r_[rng.standard_normal(n - 1), -1.0]
        x = np.r_[rng.standard_normal(n - 1), 600.0]
        g = -(H @ x + 1e3 * a)  # KKT with the row active, multiplier 1e3
        uba = np.array([a @ x])
        got = working_set_qp(H, g, a[None, :], np.array([-np.inf]), uba, np.full(n, -1e3),
                              np.full(n, 1e3), np.array([1e3]), np.zeros(n))
        if got is None:
            refused += 1
            continue
        np.testing.assert_allclose(got[0], x, atol=1e-8)
        assert abs(a @ got[0] - uba[0]) <= 1e-9
    assert refused < 40  # the well-conditioned cases still take the shortcut


def test_complementarity_measure():
    from lbnmpc.mpc.solvers.qp import complementarity

    lo = np.array([-1.0, -np.inf, 0.0, -2.0])   # lb - c
    up = np.array([1.0, 0.0, 3.0, 0.0])         # ub - c
    # no multipliers; an upper multiplier at an active upper side; an equality (either sign)
    assert complementarity(np.zeros(4), lo, up) == 0.0
    assert complementarity(np.array([0.0, 5.0, 0.0, 0.0]), lo, up) == 0.0
    assert complementarity(np.array([0.0, 0.0, -2.0, 0.0]), lo, up) == 0.0  # at lb (c = lb)
    # a positive multiplier on a row 1 below its upper side; scaled by min(|λ|, 1)
    assert complementarity(np.array([3.0, 0.0, 0.0, 0.0]), lo, up) == 1.0
    assert complementarity(np.array([0.25, 0.0, 0.0, 0.0]), lo, up) == 0.25
    # a negative multiplier where the lower side is unbounded: infinitely wrong
    assert complementarity(np.array([0.0, -1.0, 0.0, 0.0]), lo, up) == np.inf


def test_batched_substitution_keeps_chains_sequential():
    # Blocks (rows, prev, cols, zc, e_sl, e_shape, f_sl, f_shape, sign): two blocks of
    # the same stage (disjoint previous rows) batch; a chain whose second block reads the
    # first one's output rows must not (a batched matmul would read stale values).
    from lbnmpc.mpc.solvers.condensing import batched_runs

    def blk(rows, prev, e0, f0):
        return (slice(*rows), slice(*prev), slice(0, 3), slice(0, 1), slice(e0, e0 + 4),
                (2, 2), slice(f0, f0 + 2), (2, 1), None)

    pair = [blk((4, 6), (0, 2), 0, 0), blk((6, 8), (2, 4), 4, 2)]
    assert [len(r) for r in batched_runs(pair)] == [2]
    chain = [blk((2, 4), (0, 2), 0, 0), blk((4, 6), (2, 4), 4, 2)]
    assert [len(r) for r in batched_runs(chain)] == [1, 1]


def test_sparse_and_dense_row_jacobians_give_the_same_qp(chain_design, monkeypatch):
    # J_y of the kept rows is dense while rows × states <= DENSE_JY_MAX, sparse above:
    # both paths must write the same QP rows (each forced here).
    import lbnmpc.mpc.solvers.core as S

    monkeypatch.setattr(S, "DENSE_JY_MAX", 10**9)
    dense = LBNMPC(chain_design, soft="all", solver="sqp-condensed").solver.function
    monkeypatch.setattr(S, "DENSE_JY_MAX", 0)
    sparse = LBNMPC(chain_design, soft="all", solver="sqp-condensed").solver.function
    assert dense.Jy_dense is not None and sparse.Jy_dense is None
    assert dense.rows.size > 1  # soft state rows are kept rows here
    rng = np.random.default_rng(2)
    z = 0.3 * rng.standard_normal(dense.nz)
    p = 0.2 * rng.standard_normal(dense.n_p)
    lam = np.zeros(dense.nc)
    for s in (dense, sparse):
        s.lin.arg[0][:], s.lin.arg[1][:], s.lin.arg[2][:] = z, p, lam
        s.lin()
        s._qp_data(lam)
    np.testing.assert_allclose(sparse.Aq, dense.Aq, rtol=0, atol=1e-12)
    assert np.max(np.abs(dense.Aq[:dense.rows.size])) > 0.1


def test_cold_start_by_the_core_is_cheap_and_matches_ipopt_on_the_arm(arm, arm_design, ref,
                                                                      ipopt_runs):
    """Issue 26: cold_start="core" solves the first step with the core from the terminal
    controller's rollout (4 full steps on the arm) instead of IPOPT, same closed loop."""
    c = LBNMPC(arm_design, reference=ref, solver="sqp", soft="terminal",
               solver_options={"cold_start": "core"})
    U, cost = run(c, arm)
    first = c.history[0]
    assert first.success and first.iterations <= 10
    U0, cost0 = ipopt_runs["lbnmpc"]
    assert np.max(np.abs(U - U0)) < 1e-3 and abs(cost - cost0) / cost0 < 1e-4


def test_cold_start_by_the_core_can_find_a_worse_local_minimum():
    """A "no", kept (why COLD_START stays "ipopt"): on Chen–Allgöwer's soft problem the
    core's cold start converges to another KKT point, and the closed loop costs more."""
    from lbnmpc.mpc.solvers import COLD_START
    from lbnmpc.plants import chen_allgower

    assert COLD_START == "ipopt"
    p = chen_allgower()
    d = design(p, 0.5 * np.eye(2), np.eye(1), 10, tau=0.5, verify=False,
               W_region_x=([-0.5, -0.5], [0.5, 0.5]), W_region_u=([-1.0], [1.0]),
               remainder=False)
    costs = {}
    for cold in ("ipopt", "core"):
        c = LBNMPC(d, solver="sqp", soft=True, solver_options={"cold_start": cold})
        costs[cold] = float(simulate(c, [0.2, -0.2], 30).stage_cost.sum())
    assert costs["core"] > 1.2 * costs["ipopt"]  # measured 2.74 vs 1.72


def test_the_first_warm_step_after_ipopt_uses_the_working_set(chain_design, monkeypatch):
    """Issue 26: an interior-point solution's multipliers are never exactly zero; below
    ACTIVE_TOL of the largest they count as inactive, so the first warm step after the
    cold IPOPT solve guesses the active set (every QP from the working set on the chain
    nx = 12) instead of handing qpOASES a cold start (0.6 s on nx = 48, N = 20)."""
    import lbnmpc.mpc.solvers.core as core

    p = chain_design.plant
    m = p.nx // 2
    x0 = np.concatenate([0.3 * np.cos(np.arange(m)), np.zeros(m)])
    used = {}
    default = core.ACTIVE_TOL
    for tol in (default, 0.0):
        monkeypatch.setattr(core, "ACTIVE_TOL", tol)
        c = LBNMPC(chain_design, soft="terminal", solver="sqp-condensed")
        c.step(x0, 0)
        c.step(np.asarray(p.step(x0, c.last.u, p.theta_true)).ravel(), 1)
        st = c.solver.function.stats()
        used[tol] = (st["qp_from_working_set"], c.last.iterations)
    n_ws, n_it = used[default]
    assert n_ws == n_it
    assert used[0.0][0] < used[0.0][1]  # the mutant: every multiplier counted active


@pytest.mark.parametrize("solver", ["sqp", "rti"])
def test_the_fused_iteration_takes_the_unfused_loops_steps(arm, arm_design, ref, solver):
    """The symbolic core's iteration as one CasADi call (lbnmpc.mpc.solvers.fused) must
    take the same steps as the loop of separate calls: same inputs, statuses and
    iteration counts over a learning closed loop (a dropped slack raise, a wrong sign of
    Aᵀλ or the terminal multiplier shows here)."""
    runs = []
    for fused in (True, False):
        c = LBNMPC(arm_design, reference=ref, solver=solver, soft="terminal", jit=False,
                   estimator=ConcurrentLearningEstimator(arm))
        assert c.solver.function.fused is not None
        if not fused:
            c.solver.function.fused = None
        r = simulate(c, X0, 25, plant=arm)
        runs.append((r.u, [h.status for h in c.history], [h.iterations for h in c.history],
                     np.array([h.slack for h in c.history])))
    (u1, s1, i1, sl1), (u2, s2, i2, sl2) = runs
    np.testing.assert_allclose(u1, u2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sl1, sl2, rtol=1e-9, atol=1e-12)  # the slacks raised alike
    assert s1 == s2 and i1 == i2
    assert max(i1) >= 2  # a second QP ran somewhere (the step after one is fused too)


def test_qrqp_keeps_the_unfused_loop(arm_design, ref):
    """qrqp's failures return 0 from its call (error_on_fail off), so a fused iteration
    could not see them: the symbolic core keeps the separate calls and reads its stats."""
    c = LBNMPC(arm_design, reference=ref, solver="sqp", jit=False,
               solver_options={"qp": "qrqp"})
    assert c.solver.function.fused is None
    assert LBNMPC(arm_design, reference=ref, solver="sqp", jit=False).solver.function.fused
