"""Defects an independent audit found in the checks (issue 23), each broken on purpose.

Every test builds the failure the audit saw — a mutated design step, a check fed an
understated bound, a facet that touches Ω to rounding — and asserts the check now says
so. The verdicts and margins follow one convention: ``margin >= 0`` exactly when a check
holds.
"""

from __future__ import annotations

import importlib
from dataclasses import replace

import numpy as np
import pytest

from lbnmpc.design import design
from lbnmpc.plants import pendulum
from lbnmpc.sets import Box, Zonotope
from lbnmpc.terminal import certify_decrease, robust_terminal
from lbnmpc.tubes import ErrorTube

# The modules themselves (lbnmpc.design the attribute is the function of that name).
design_mod = importlib.import_module("lbnmpc.design")
terminal_mod = importlib.import_module("lbnmpc.terminal_choice")
robust_mod = importlib.import_module("lbnmpc.terminal.robust")


@pytest.fixture(scope="module")
def pend():
    # The remainder tube and the LQR ellipsoid: what the audit examined.
    return design(pendulum(), Q=np.eye(2), R=0.1, N=6, verify_samples=2000, tube="remainder")


def test_robust_holds_never_contradicts_its_own_direct_samples(arm_design, monkeypatch):
    # The audit forced ε = 0: the contraction bound then "holds", while the direct samples
    # of the candidate's terminal step (gaps at vertices of E) leave Ω.
    d = arm_design
    monkeypatch.setattr(robust_mod, "max_p_norm", lambda E, P: (0.0, True))
    rob = robust_terminal(d.plant, d.terminal, d.gaps[-1], d.X_tight[d.N - 1],
                          d.U_tight[d.N - 1], n_samples=2000)
    assert rob.sampled_worst > 0  # measured 0.266 on the README's manipulator design
    assert not rob.holds and "direct sample leaves Ω" in rob.label
    assert rob.margin < 0


def test_alpha_changed_after_the_level_search_fails_a_terminal_check(monkeypatch):
    real = terminal_mod.design_terminal

    def inflated(*args, **kwargs):
        t = real(*args, **kwargs)
        return replace(t, alpha=1.5 * t.alpha)

    monkeypatch.setattr(terminal_mod, "design_terminal", inflated)
    d = design(pendulum(), Q=np.eye(2), R=0.1, N=6, verify_samples=2000, tube="remainder")
    ch = d.diagnostics["checks"]
    assert not (ch["terminal_decrease"]["holds"] and ch["terminal_constraints"]["holds"]), \
        d.summary()
    assert "FAILS" in d.summary()


def test_alpha_beyond_condition_i_fails_the_exact_check(monkeypatch):
    real = terminal_mod.design_terminal

    def inflated(*args, **kwargs):
        t = real(*args, **kwargs)
        return replace(t, alpha=100 * t.alpha)

    monkeypatch.setattr(terminal_mod, "design_terminal", inflated)
    monkeypatch.setattr(terminal_mod, "robust_terminal", lambda *a, **k: _no_robust())
    d = design(pendulum(), Q=np.eye(2), R=0.1, N=6, verify_samples=500, tube="remainder")
    c = d.diagnostics["checks"]["terminal_constraints"]
    assert not c["holds"] and c["margin"] < 0 and c["label"].startswith("exact")


def _no_robust():
    return robust_mod.RobustTerminalReport(
        holds=False, label="fails: (skipped in this test)", alpha=1.0, beta=1.0,
        epsilon=1.0, epsilon_exact=True, rho=1.0, alpha_needed=2.0,
        decrease_holds_at_beta=True, decrease_worst_at_beta=0.0, input_margin=0.0,
        state_margin=0.0, sampled_worst=0.0, n_samples=0)


def test_remainder_check_tests_r_in_R_alone(pend):
    """An R 3 % too small passes ``w + r ∈ W ⊕ R`` (W's 5 % margin covers it) but not the
    check of r alone."""
    d = pend
    plant = d.plant
    A_K = d.A + d.B @ d.K_tube
    R = d.remainder
    small = Box(0.97 * R.lb, 0.97 * R.ub)
    region = d.W_region
    X_con = Box(np.maximum(plant.X.lb, region[0].lb), np.minimum(plant.X.ub, region[0].ub))
    U_con = Box(np.maximum(plant.U.lb, region[1].lb), np.minimum(plant.U.ub, region[1].ub))
    et = ErrorTube(W=d.W, remainder=small, gaps=d.gaps, tube=d.tube, iterations=1,
                   history=(), converged=True, remainder_share=np.zeros(2), bound=None)
    # A remainder bounded to 0.97 of the (tight, optimized) bound is exceeded somewhere.
    checks = design_mod._remainder_checks(plant, et, A_K, d.K_tube, X_con, U_con, 20000, 0)
    assert checks["error_dynamics_in_W_plus_R"]["holds"]
    assert not checks["remainder_in_R"]["holds"] and checks["remainder_in_R"]["margin"] < 0


def test_every_margin_sign_matches_its_verdict(pend):
    for name, c in pend.diagnostics["checks"].items():
        if c.get("margin") is not None:
            assert (c["margin"] >= 0) == c["holds"], (name, c)


def test_certificate_margin_sign_matches_its_verdict(pend):
    t = pend.terminal
    ok = certify_decrease(pend.plant, t.P, t.K, t.Q, t.R, t.alpha, t.x_e, t.u_e)
    assert ok.certified and ok.margin >= 0
    bad = certify_decrease(pend.plant, t.P, t.K, t.Q, t.R, 400 * t.alpha, t.x_e, t.u_e)
    assert not bad.certified and bad.margin < 0


def test_condition_iv_is_decided_with_outward_rounding():
    # A facet that Ω ⊕ E touches: in floating point the plain margin is +-1e-16 by luck;
    # with the rounding bound subtracted it fails either way (conservative, never lucky).
    P, center = np.eye(2), np.zeros(2)
    E = Zonotope(np.zeros(2), np.zeros((2, 0)))
    for ub in (1.0, np.nextafter(1.0, 2.0)):
        S = Box([-5.0, -5.0], [ub, 5.0])
        m = robust_mod._facet_margin(S, center, np.eye(2), np.linalg.inv(P), 1.0, E, "X", 2)
        assert m < 0
    S = Box([-5.0, -5.0], [1.0 + 1e-9, 5.0])  # clear room: holds
    assert robust_mod._facet_margin(S, center, np.eye(2), np.eye(2), 1.0, E, "X", 2) > 0
