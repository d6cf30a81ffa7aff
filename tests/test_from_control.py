"""A way in from python-control (issue 27): Plant.from_statespace and Plant.from_iosys,
labels carried over, round-tripping with linearize(as_statespace=True)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from lbnmpc import Plant, design
from lbnmpc.terminal import linearize

X = ([-1.0, -2.0], [1.0, 2.0])
U = ([-3.0], [3.0])


def _upd(t, x, u, params):
    return [x[1], -params["g"] * np.sin(x[0]) - params["c"] * x[1] + u[0]]


def test_discrete_statespace_round_trips():
    A = np.array([[1.0, 0.1], [-0.2, 0.95]])
    B = np.array([[0.0], [0.1]])
    sys = control.ss(A, B, np.eye(2), 0, dt=0.1, states=["q", "q_dot"], inputs=["u"])
    p = Plant.from_statespace(sys, X=X, U=U)
    assert p.Ts == 0.1 and p.state_names == ("q", "q_dot") and p.input_names == ("u",)
    back = linearize(p, as_statespace=True)
    np.testing.assert_allclose(back.A, A, atol=1e-12)
    np.testing.assert_allclose(back.B, B, atol=1e-12)
    assert back.dt == 0.1
    # and once more: the plant of the returned system is the same plant
    again = linearize(Plant.from_statespace(back, X=X, U=U), as_statespace=True)
    np.testing.assert_allclose(again.A, A, atol=1e-12)


def test_continuous_statespace_is_sampled_exactly():
    sys = control.ss([[0.0, 1.0], [-4.0, -0.5]], [[0.0], [1.0]], np.eye(2), 0)
    p = Plant.from_statespace(sys, Ts=0.05, X=X, U=U)
    zoh = control.sample_system(sys, 0.05, method="zoh")
    A, B = linearize(p)
    np.testing.assert_allclose(A, zoh.A, atol=1e-12)
    np.testing.assert_allclose(B, zoh.B, atol=1e-12)


def test_bad_statespace_input_is_refused():
    sys = control.ss([[0.0]], [[1.0]], [[1.0]], 0)
    with pytest.raises(ValueError, match="needs Ts > 0"):
        Plant.from_statespace(sys, X=([-1], [1]), U=([-1], [1]))
    sysd = control.ss([[0.5]], [[1.0]], [[1.0]], 0, dt=0.1)
    with pytest.raises(ValueError, match="disagrees"):
        Plant.from_statespace(sysd, Ts=0.2)
    with pytest.raises(TypeError, match="control.StateSpace"):
        Plant.from_statespace(np.eye(2))


def test_continuous_iosys_with_an_uncertain_parameter():
    sys = control.nlsys(_upd, None, states=["q", "q_dot"], inputs=["u"],
                        params={"g": 9.81, "c": 0.3}, name="pend")
    p = Plant.from_iosys(sys, Ts=0.05, theta=("g",), theta_box=([9.0], [10.5]),
                         theta_true=[10.0], X=X, U=U)
    assert (p.name, p.ntheta, p.theta_names) == ("pend", 1, ("g",))
    x, u = np.array([0.3, -0.4]), np.array([0.7])
    for th in (9.81, 10.0):
        euler = x + 0.05 * np.array(_upd(0, x, u, {"g": th, "c": 0.3}))
        np.testing.assert_allclose(p.step(x, u, [th]), euler, atol=1e-12)
    d = design(p, np.eye(2), 0.1, 6, verify=False)
    assert d.N == 6


def test_discrete_iosys_and_its_errors():
    def step(t, x, u, params):
        return [x[0] + 0.1 * x[1], x[1] + 0.1 * (params["k"] * u[0] - x[0])]

    sys = control.nlsys(step, None, states=2, inputs=1, dt=0.1, params={"k": 1.0})
    p = Plant.from_iosys(sys, theta=("k",), theta_box=([0.5], [1.5]), X=X, U=U)
    assert p.Ts == 0.1 and p.ntheta == 1
    with pytest.raises(ValueError, match="not among the system's params"):
        Plant.from_iosys(sys, theta=("mass",), X=X, U=U)
    with pytest.raises(ValueError, match="disagrees"):
        Plant.from_iosys(sys, Ts=0.2, X=X, U=U)
    cont = control.nlsys(_upd, None, states=2, inputs=1, params={"g": 9.81, "c": 0.3})
    with pytest.raises(ValueError, match="needs Ts"):
        Plant.from_iosys(cont, X=X, U=U)
    with pytest.raises(TypeError, match="NonlinearIOSystem"):
        Plant.from_iosys(object())

    def not_affine(t, x, u, params):
        return [x[1], -np.sin(params["g"] * x[0]) + u[0]]

    bad = control.nlsys(not_affine, None, states=2, inputs=1, params={"g": 1.0})
    with pytest.raises(ValueError, match="affine"):
        Plant.from_iosys(bad, Ts=0.05, theta=("g",), theta_box=([0.5], [1.5]), X=X, U=U)
