"""The contraction tube inside the design (issue 24): a closed loop in which a bound
binds keeps every constraint with the guarantee on; the robust terminal step holds by the
metric's own terminal set and fails when its premise is broken on purpose."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbnmpc.design import design
from lbnmpc.design_options import VerifyOptions
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import cstr, pendulum
from lbnmpc.reference import Reference
from lbnmpc.sets import Box
from lbnmpc.simulation import simulate
from lbnmpc.terminal import check_contraction_terminal

WIDE = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))


@pytest.fixture(scope="module")
def wide():
    """The pendulum at |q| <= 2.5 (cos q from -0.80 to 1): the remainder's fixed point
    diverges at the default gain, so ``tube="auto"`` takes the contraction tube."""
    d = design(pendulum().replace(X=WIDE), np.eye(2), 0.1, 10, verify_samples=5000)
    assert d.diagnostics["tube"]["kind"] == "contraction"
    assert not (d.diagnostics.get("tube_weights") or {}).get("retried_after_divergence")
    return d


def test_every_check_holds_and_lemma_1_is_certified(wide):
    checks = wide.diagnostics["checks"]
    assert all(c["holds"] for c in checks.values()), {k: c for k, c in checks.items()
                                                      if not c["holds"]}
    rob = checks["robust_terminal"]
    assert rob["terminal_set"] == "contraction" and rob["label"].startswith("certified")
    for name in ("contraction_rate", "contraction_sampled", "W_in_metric"):
        assert name in checks


def test_closed_loop_binds_and_keeps_the_constraints(wide):
    """Criterion (fixed before the run): started at q = 2.2 rad (0.3 from the bound),
    300 steps of LBNMPC with learning: 0 state and input violations, no step without the
    guarantee, no fallback, and a bound comes within 1 % of its room."""
    d = wide
    p = d.plant
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(p), soft="terminal",
               reference=Reference.constant(p.x_e, p.u_e))
    res = simulate(c, np.array([2.2, 0.0]), 300)
    m = res.metrics()
    assert m["state_violations"] == 0 and m["input_violations"] == 0
    assert m["steps_without_guarantee"] == 0 and m["fallbacks"] == 0
    rooms = np.concatenate([p.X.ub - p.x_e, p.U.ub - p.u_e])
    assert min(m["min_input_margin"] / rooms[2], m["min_state_margin"] / rooms[:2].min()) \
        <= 0.01, (m["min_input_margin"], m["min_state_margin"])
    assert np.abs(res.x[-1]).max() < 0.05


def test_cstr_5K_designs_with_the_contraction_tube_and_lemma_1_holds_by_a_polytope():
    """The CSTR over ±5 K designs (contraction tube, its difference-inclusion sets). No
    rate of the grid fits the infinite tube w̄/(1 − ρ) inside the heater's room, so the
    metric's own terminal set does not exist (said, labelled); the tighter sets leave a
    robust terminal polytope instead (before the difference inclusion: a "no")."""
    d = design(cstr(temperature_band=5.0), np.diag([100.0, 10.0]), 1 / 20000 ** 2, 20,
               verification=VerifyOptions(verify=False))
    assert d.diagnostics["tube"]["kind"] == "contraction" and d.contraction.ldi
    rob = d.diagnostics["checks"]["robust_terminal"]
    assert rob["holds"] and rob["label"].startswith("certified (maximal RPI polytope")
    assert "the ellipsoid fails" in rob["label"]
    ct = d.diagnostics["terminal"]["contraction"]
    assert not ct["holds"] and ct["r_max"] < ct["r_min"] and "infinite tube" in ct["label"]


def test_terminal_step_mutants_fail(wide):
    """The stored terminal set is re-checked from its numbers: understating ρ's effect
    (the model error w̄ doubled) or enlarging Ω by 20 % breaks Lemma 1's terminal step."""
    d = wide
    m, N = d.contraction, d.N
    args = (d.X_tight[N], d.U_tight[N], d.X_tight[N - 1], d.U_tight[N - 1])
    ok, _ = check_contraction_terminal(d.terminal, m.P, d.K_tube, m.rho, m.wbar, N, *args)
    assert ok >= 0
    big = dataclasses.replace(d.terminal, alpha=1.44 * d.terminal.alpha)
    assert check_contraction_terminal(big, m.P, d.K_tube, m.rho, m.wbar, N, *args)[0] < 0
    loud = check_contraction_terminal(d.terminal, m.P, d.K_tube, m.rho, 2 * m.wbar, N,
                                      *args)[0]
    slow = check_contraction_terminal(d.terminal, m.P, d.K_tube, min(0.9999, 1.05 * m.rho),
                                      m.wbar, N, *args)[0]
    assert loud < 0 and slow < 0, (loud, slow)


def test_contraction_requested_where_auto_would_not_still_runs_and_says_why():
    """A user can ask for the contraction tube; "auto" reports what it tried."""
    d = design(pendulum(), np.eye(2), 0.1, 8, verify=False, tube="contraction")
    assert d.diagnostics["tube"] == {"requested": "contraction", "kind": "contraction",
                                     "reason": "requested",
                                     "candidates": d.diagnostics["tube"]["candidates"]}
    with pytest.raises(ValueError, match="tube must be one of"):
        design(pendulum(), np.eye(2), 0.1, 8, tube="contracting")
