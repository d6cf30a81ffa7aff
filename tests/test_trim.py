"""Trim: equilibria to machine precision, the Plant's polishing, and clear refusals."""

import casadi as ca
import numpy as np
import pytest

import lbnmpc
from lbnmpc import Plant, TrimError, trim
from lbnmpc.design import design
from lbnmpc.plants import pendulum, two_link_manipulator


def readme_pendulum(u_e: float) -> Plant:
    """The README's 20-line example, with a chosen u_e."""
    return Plant.from_continuous(
        lambda x, u, th: [x[1], -ca.sin(x[0]) - th[0] * x[1] + u[0]],
        nx=2, nu=1, Ts=0.05, ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]),
        theta_true=[0.4], X=([-1, -2], [1, 2]), U=([-2], [2]), u_e=[u_e])


@pytest.mark.slow
def test_readme_pendulum_with_u_e_1e8_designs_as_with_0():
    exact, near = readme_pendulum(0.0), readme_pendulum(1e-8)
    assert exact.equilibrium_polish is None
    pol = near.equilibrium_polish
    assert pol is not None and pol["u_e_given"] == [1e-8]
    assert pol["residual_given"][1] == pytest.approx(5e-10)
    assert np.abs(near.u_e).max() < 1e-15  # polished onto the true equilibrium u = 0
    np.testing.assert_array_equal(near.x_e, exact.x_e)  # the setpoint is kept as written
    kw = dict(Q=np.eye(2), R=0.1, N=10, W_region_x=([-1, -1], [1, 1]), verify=False)
    d0, d1 = design(exact, **kw), design(near, **kw)
    assert d1.alpha == pytest.approx(d0.alpha, rel=1e-9)
    np.testing.assert_allclose(d1.W.radius, d0.W.radius, rtol=1e-9)
    np.testing.assert_allclose(d1.tightening.offsets_x, d0.tightening.offsets_x, rtol=1e-9,
                               atol=1e-15)


def test_polished_plant_round_trips_bit_for_bit():
    p = readme_pendulum(1e-8)
    q = Plant.from_dict(p.to_dict())
    np.testing.assert_array_equal(q.u_e, p.u_e)
    assert q.equilibrium_polish is None  # already exact: loading changes nothing


def test_far_from_equilibrium_is_refused_with_residual_and_trim_hint():
    with pytest.raises(ValueError, match=r"not an equilibrium.*max 0\.005.*lbnmpc\.trim"):
        readme_pendulum(0.1)


def test_trim_setpoint_state_solves_input_to_machine_precision():
    p = pendulum()
    t = trim(p, x={"q": 0.5})
    assert t.free == ("x[q_dot]", "u[u]")
    assert t.u[0] == pytest.approx(9.81 * np.sin(0.5), rel=1e-15)
    r = p.step(t.x, t.u) - t.x
    assert np.all(np.abs(r) <= t.tolerance)
    assert np.abs(r).max() < 1e-14
    # The trim applies to the plant and the design linearizes there.
    q = t.apply(p)
    np.testing.assert_array_equal(q.x_e, t.x)
    assert q.equilibrium_polish is None


def test_trim_by_input_and_output_and_learned_theta():
    arm = two_link_manipulator()
    # Hold both torques at a value: the positions are free but not unique (no gravity).
    with pytest.raises(TrimError, match=r"not unique along x\[q1\], x\[q2\].*dimension 2"):
        trim(arm, u=[0.0, 0.0])
    # An output setpoint: q1 + q2 = 0.4 with q1 = 0.1.
    t = trim(arm, x={"q1": 0.1}, output=(lambda x, u: x[0] + x[1], 0.4))
    assert t.x[1] == pytest.approx(0.3, abs=1e-15)
    # The learned model has another equilibrium input for the same setpoint (pendulum:
    # damping does not act at rest, so use a plant where θ does: chen_allgower's μ).
    from lbnmpc.plants import chen_allgower

    ca_plant = chen_allgower()
    t0 = trim(ca_plant, x={"x1": -0.1})
    t1 = trim(ca_plant, x={"x1": -0.1}, theta=[0.6])
    assert abs(t0.u[0] - t1.u[0]) > 1e-3
    assert np.abs(ca_plant.step(t1.x, t1.u, [0.6]) - t1.x).max() < 1e-14


def test_trim_refusals_name_the_components():
    arm = two_link_manipulator()
    with pytest.raises(TrimError, match=r"5 free components.*for 4 equations; fix 1 more"):
        trim(arm, x={"q1": 0.3})
    with pytest.raises(TrimError, match=r"no equilibrium.*f\(q\) − q = 0\.05"):
        trim(pendulum(), x={"q": 0.5, "q_dot": 1.0})
    with pytest.raises(ValueError, match="unknown component 'theta'"):
        trim(arm, x={"theta": 1.0})
    with pytest.raises(TrimError, match="nothing to solve"):
        trim(arm, x=np.zeros(4), u=np.zeros(2))


def test_trim_is_exported():
    assert lbnmpc.trim is trim
