"""Gains in the other sign convention are refused with the fix (issue 27): python-control
returns K for u = −K x, lbnmpc's gains are u = u_e + K (x − x_e)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from lbnmpc import Design, design, from_control_gain
from lbnmpc.gains import as_gain
from lbnmpc.plants import pendulum
from lbnmpc.terminal import linearize


@pytest.fixture(scope="module")
def plant():
    return pendulum()


@pytest.fixture(scope="module")
def control_gain(plant):
    A, B = linearize(plant)
    K, _, _ = control.dlqr(A, B, np.eye(2), np.eye(1))
    return np.asarray(K)


def test_a_dlqr_gain_as_tube_gain_is_refused_with_the_fix(plant, control_gain):
    with pytest.raises(ValueError, match=r"python-control's u = −K x.*Pass −K"):
        design(plant, np.eye(2), 0.1, 6, verify=False, tube="remainder",
               tube_gain=control_gain)
    d = design(plant, np.eye(2), 0.1, 6, verify=False, tube="remainder",
               tube_gain=from_control_gain(control_gain))
    np.testing.assert_array_equal(d.K_tube, -control_gain)


def test_without_tube_takes_either_convention(plant, control_gain):
    A, B = linearize(plant)
    P = np.eye(2)
    with pytest.raises(ValueError, match="convention='control'"):
        Design.without_tube(plant, np.eye(2), 0.1, 5, P, control_gain)
    d = Design.without_tube(plant, np.eye(2), 0.1, 5, P, control_gain, convention="control")
    np.testing.assert_array_equal(d.K_terminal, -control_gain)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ d.K_terminal))) < 1
    with pytest.raises(ValueError, match="convention must be one of"):
        Design.without_tube(plant, np.eye(2), 0.1, 5, P, control_gain, convention="matlab")


def test_no_false_refusal():
    A, B = np.array([[1.2]]), np.array([[1.0]])
    # stabilizes neither way: not a convention question, passed through
    np.testing.assert_array_equal(as_gain([[0.0]], "K", A, B), [[0.0]])
    # stabilizes both ways: a stable A with a small gain of either sign
    A2 = np.array([[0.5]])
    np.testing.assert_array_equal(as_gain([[0.1]], "K", A2, B), [[0.1]])


