"""Offset-free learning: the set point's equilibrium recomputed on the learned model.

A pendulum whose stiffness θ (g/l) is guessed 20 % low, held at q = 0.5 rad: the input
that holds it there is θ sin 0.5, so the nominal target's u_r is wrong by 0.94 and the
cost trades state error against input deviation — an offset, with or without learning.
Thresholds fixed before the runs: offset > 0.02 rad with the nominal target, < 0.005 rad
with the learned one.
"""

import casadi as ca
import numpy as np
import pytest

from lbnmpc import Plant
from lbnmpc.design import design
from lbnmpc.design_options import TubeOptions
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC, LearnedTarget
from lbnmpc.sets import Box
from lbnmpc.simulation import simulate

SETPOINT = 0.5


def _rhs(x, u, th):
    return ca.vertcat(x[1], -th[0] * ca.sin(x[0]) - 0.3 * x[1] + u[0])


@pytest.fixture(scope="module")
def d():
    plant = Plant.from_continuous(
        _rhs, nx=2, nu=1, Ts=0.05, ntheta=1, theta_nominal=[7.85], theta_true=[9.81],
        theta_box=Box([7.0], [10.5]), X=Box([-0.2, -2.0], [1.2, 2.0]),
        U=Box([-10.0], [10.0]), state_names=("q", "q_dot"), input_names=("u",),
        trim={"x": {"q": SETPOINT}})
    # The contraction tube's ellipsoids: with its difference-inclusion sets (the default)
    # the tightened sets are roomier and the terminal constraint does not bind at rest,
    # so the centering mutant below is not seen (measured: 5.4e-5 rad both ways).
    return design(plant, 1.0, 0.1, 10, W_samples=300, verify_samples=300,
                  tube=TubeOptions(contraction={"ldi": False}))


def _offset(d, target: bool, terminal: bool) -> tuple[float, LBNMPC]:
    est = ConcurrentLearningEstimator(d.plant)
    tgt = LearnedTarget(d, x={"q": SETPOINT}) if target else None
    c = LBNMPC(d, est, target=tgt, terminal=terminal)
    r = simulate(c, [0.2, 0.0], 120)
    assert r.guaranteed.all() and r.meta["model_error_outside_W"] == 0
    assert r.theta_hat[-1][0] == pytest.approx(9.81, rel=1e-3)  # learning converged
    return float(np.mean(np.abs(r.x[-20:, 0] - SETPOINT))), c


def test_learned_target_removes_the_offset_the_nominal_target_leaves(d):
    nominal, _ = _offset(d, target=False, terminal=False)
    learned, c = _offset(d, target=True, terminal=False)
    assert nominal > 0.02  # measured 0.045
    assert learned < 0.005  # measured 5e-5
    # The target moved to the learned equilibrium: u = θ_true sin 0.5, inside U ⊖ K T_N.
    assert c.target.u[0] == pytest.approx(9.81 * np.sin(SETPOINT), rel=1e-3)
    assert all(h.accepted for h in c.target.history)
    assert d.U_tight[-1].contains(c.target.u)


def test_with_the_terminal_constraint_the_learned_target_removes_the_offset(d):
    """Issue 23's criterion: offset < 0.005 rad with the terminal constraint on. The
    terminal set is centered where the nominal plan ends when the loop rests at the
    target (the nominal model N steps from it under its input); centered at the target
    itself, as before, the loop settled at a compromise: 0.044 rad (nominal target:
    0.052); at the nominal equilibrium of the target's input, 0.072 rad."""
    learned, c = _offset(d, target=True, terminal=True)
    assert learned < 0.005, learned                          # measured 8e-6
    tgt = c.target
    xc = tgt.x.copy()
    for _ in range(d.N):
        xc = np.asarray(d.plant.f_nominal(xc, tgt.u)).ravel()
    np.testing.assert_allclose(tgt.center_x, xc, atol=1e-12)
    assert tgt.center_x[0] > SETPOINT + 0.05                 # not the target: θ0 < θ
    # at rest the plan is the target's input and the nominal plan ends at the center
    last = c.history[-1]
    np.testing.assert_allclose(last.u_plan[:, 0], tgt.u[0], atol=1e-3)
    np.testing.assert_allclose(last.x_nominal[-1], tgt.center_x, atol=1e-3)


def test_mutant_terminal_set_at_the_target_keeps_the_offset(d, monkeypatch):
    """The old centering (the target itself) brings the offset back: the test above can
    fail."""
    monkeypatch.setattr(LearnedTarget, "center", property(lambda self: self.reference))
    learned, _ = _offset(d, target=True, terminal=True)
    assert learned > 0.02, learned


def test_target_refuses_an_equilibrium_outside_the_tightened_sets(d):
    tgt = LearnedTarget(d, x={"q": SETPOINT})
    ref = tgt.update([40.0])  # would need u = 40 sin 0.5 = 19 > 10
    assert not tgt.history[-1].accepted and "U ⊖ K_tube T_N" in tgt.history[-1].reason
    assert ref.u[0, 0] == pytest.approx(d.plant.u_e[0])
    with pytest.raises(ValueError, match="X ⊖ T_N"):
        LearnedTarget(d, x={"q": 1.19})
    with pytest.raises(ValueError, match="not both"):
        LBNMPC(d, target=tgt, reference=tgt.reference)
