"""The Plant model: affine split, discretization, Jacobians, equilibrium, bad input."""

import casadi as ca
import numpy as np
import pytest

from lbnmpc import Plant
from lbnmpc.plants import chen_allgower, two_link_manipulator
from lbnmpc.plants.manipulator import manipulator_rhs
from lbnmpc.sets import Box, HPolytope

PAPER_A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, -4.62, 2.59], [0, 0, 10.32, -23.39]])
PAPER_B = np.array([[0, 0], [0, 0], [0.34, -0.75], [-0.75, 6.78]])


@pytest.fixture(scope="module")
def arm():
    return two_link_manipulator()


def test_paper_A_B_are_continuous_time_jacobians_at_true_theta(arm):
    A, B = arm.jacobians(theta=arm.theta_true, time="continuous")
    np.testing.assert_allclose(np.round(A, 2), PAPER_A, atol=1e-12)
    np.testing.assert_allclose(np.round(B, 2), PAPER_B, atol=1e-12)
    # ...and not at the nominal guess: the tanh slope p7 sits inside A[3, 3].
    A0, _ = arm.jacobians(time="continuous")
    assert abs(A0[3, 3] - PAPER_A[3, 3]) > 1.0


def test_discrete_jacobian_is_euler_of_continuous(arm):
    Ac, Bc = arm.jacobians(time="continuous")
    Ad, Bd = arm.jacobians(time="discrete")
    np.testing.assert_allclose(Ad, np.eye(4) + arm.Ts * Ac, atol=1e-12)
    np.testing.assert_allclose(Bd, arm.Ts * Bc, atol=1e-12)


def test_model_step_is_euler_step(arm):
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform(-1, 1, 4)
        u = rng.uniform(-5, 5, 2)
        th = rng.uniform(0, 3, 2)
        xdot = np.asarray(arm.rhs(x, u, th)).ravel()
        np.testing.assert_allclose(arm.step(x, u, th), x + arm.Ts * xdot, atol=1e-13)
        np.testing.assert_allclose(arm.simulate_step(x, u, theta=th, integrator="euler",
                                                     substeps=1), x + arm.Ts * xdot, atol=1e-13)


def test_rk4_matches_fine_integration(arm):
    x = np.array([0.5, 0.2, 0.05, 0.1])
    u = np.array([1.0, -0.5])
    fine = arm.simulate_step(x, u, integrator="euler", substeps=20000)
    rk4 = arm.simulate_step(x, u, integrator="rk4", substeps=4)
    np.testing.assert_allclose(rk4, fine, atol=1e-6)
    # One RK4 step agrees with the hand-written classical scheme.
    f = lambda y: np.asarray(arm.rhs(y, u, arm.theta_true)).ravel()  # noqa: E731
    h = arm.Ts
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    np.testing.assert_allclose(arm.simulate_step(x, u, integrator="rk4", substeps=1),
                               x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), atol=1e-14)


def test_affine_split_reproduces_full_model(arm):
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform(-2, 2, 4)
        u = rng.uniform(-5, 5, 2)
        th = rng.uniform(-3, 3, 2)
        full = x + arm.Ts * np.asarray(ca.Function("r", [], [manipulator_rhs(
            ca.DM(x), ca.DM(u), ca.DM(th))])()["o0"]).ravel()
        split = np.asarray(arm.f0(x, u)).ravel() + arm.regressor(x, u) @ th
        np.testing.assert_allclose(split, full, atol=1e-12)
    np.testing.assert_allclose(arm.step(x, u), np.asarray(arm.f_nominal(x, u)).ravel())
    np.testing.assert_allclose(arm.step(x, u, arm.theta_true),
                               np.asarray(arm.f_true(x, u)).ravel())


def test_equilibrium(arm):
    np.testing.assert_allclose(arm.step(arm.x_e, arm.u_e), arm.x_e, atol=1e-14)
    ca_plant = chen_allgower()
    np.testing.assert_allclose(ca_plant.step(ca_plant.x_e, ca_plant.u_e), 0.0, atol=1e-14)


def test_second_plant_has_its_own_sizes():
    p = chen_allgower()
    assert (p.nx, p.nu, p.ntheta) == (2, 1, 1)
    A, B = p.jacobians(time="continuous")
    np.testing.assert_allclose(A, [[0, 1], [1, 0]])
    np.testing.assert_allclose(B, [[0.5], [0.5]])


def test_from_discrete_and_no_theta():
    p = Plant.from_discrete(lambda x, u: [x[0] + 0.1 * x[1], x[1] + 0.1 * u[0]], nx=2, nu=1)
    assert p.ntheta == 0
    np.testing.assert_allclose(p.step([1, 2], [3]), [1.2, 2.3])
    assert p.regressor([1, 2], [3]).shape == (2, 0)


def test_pair_sets_become_boxes():
    p = Plant.from_discrete(lambda x, u: [0.5 * x[0] + u[0]], nx=1, nu=1, X=(-1, 1), U=([-2], [2]))
    assert isinstance(p.X, Box) and isinstance(p.U, Box)
    assert p.U.contains([1.5]) and not p.U.contains([2.5])


def test_dict_round_trip(arm):
    q = Plant.from_dict(arm.to_dict())
    x = np.array([0.1, -0.2, 0.3, 0.4])
    u = np.array([1.0, 2.0])
    np.testing.assert_array_equal(q.step(x, u), arm.step(x, u))
    np.testing.assert_array_equal(q.jacobians(time="continuous")[0],
                                  arm.jacobians(time="continuous")[0])
    assert q.state_names == arm.state_names
    np.testing.assert_array_equal(q.X.lb, arm.X.lb)


def test_non_affine_theta_is_rejected():
    with pytest.raises(ValueError, match="not affine in theta"):
        Plant.from_continuous(lambda x, u, th: [th[0] ** 2 * x[0] + u[0]], nx=1, nu=1, Ts=0.1,
                              ntheta=1, theta_nominal=[1.0])


@pytest.mark.parametrize("kwargs, match", [
    ({"Ts": 0.0}, "Ts"),
    ({"Ts": -1.0}, "Ts"),
    ({"theta_nominal": [1.0, 2.0]}, "theta_nominal"),
    ({"theta_nominal": [np.nan]}, "theta_nominal"),
    ({"x_e": [1.0, 0.0]}, "equilibrium"),
    ({"x_e": [0.0]}, "x_e"),
    ({"X": ([1.0, 1.0], [-1.0, -1.0])}, "lower bound above upper"),
    ({"U": HPolytope(np.eye(2), np.ones(2))}, "U has dimension"),
    ({"theta_box": ([2.0], [3.0])}, "outside theta_box"),
])
def test_bad_input_names_the_argument(kwargs, match):
    base = dict(nx=2, nu=1, Ts=0.1, ntheta=1, theta_nominal=[1.0])
    base.update(kwargs)
    rhs = lambda x, u, th: [x[1], -th[0] * x[0] + u[0]]  # noqa: E731
    with pytest.raises((ValueError, TypeError), match=match):
        Plant.from_continuous(rhs, **base)


def test_wrong_rhs_size_and_signature():
    with pytest.raises(ValueError, match="must return 2"):
        Plant.from_continuous(lambda x, u: [x[0]], nx=2, nu=1, Ts=0.1)
    with pytest.raises(TypeError, match="must take"):
        Plant.from_continuous(lambda x, u: [x[0]], nx=1, nu=1, Ts=0.1, ntheta=1,
                              theta_nominal=[0.0])


def test_numeric_calls_check_shapes(arm):
    with pytest.raises(ValueError, match="x must have length 4"):
        arm.step([0, 0, 0], [0, 0])
    with pytest.raises(ValueError, match="u must be finite"):
        arm.step([0, 0, 0, 0], [np.nan, 0])
    with pytest.raises(ValueError, match="integrator"):
        arm.simulate_step(np.zeros(4), np.zeros(2), integrator="bogus")


def test_branching_on_theta_is_caught():
    with pytest.raises(ValueError, match="not affine in theta"):
        Plant.from_continuous(lambda x, u, th: [x[1], ca.if_else(th[0] > 0, x[0], -x[0]) + u[0]],
                              nx=2, nu=1, Ts=0.1, ntheta=1, theta_nominal=[1.0])


@pytest.mark.parametrize("nx, nu", [(-1, 1), (2.5, 1), (2, 0)])
def test_bad_sizes_are_clear_errors(nx, nu):
    with pytest.raises(ValueError, match="must be an integer"):
        Plant.from_discrete(lambda x, u: [x[0]], nx=nx, nu=nu)


def test_missing_theta_nominal():
    with pytest.raises(ValueError, match="theta_nominal is required"):
        Plant.from_continuous(lambda x, u, th: [th[0] * x[0] + u[0]], nx=1, nu=1, Ts=0.1,
                              ntheta=1)
