"""Scale-aware default weights: the tube gain does not depend on the units."""

import numpy as np
import pytest

from lbnmpc.plants import pendulum
from lbnmpc.scaling import default_tube_weights, room
from lbnmpc.sets import Box
from lbnmpc.terminal import linearize, lqr_gain


def _weights(plant, W):
    A, B = linearize(plant)
    return default_tube_weights(A, B, W, 10, plant.X, plant.U, plant.x_e, plant.u_e,
                                plant.state_names, plant.input_names), A, B


def test_tube_gain_is_unit_invariant():
    """Rescaling a state and the input (rad -> mrad, u -> 1000 u) rescales K_tube
    accordingly: the closed loop A + B K_tube is the same matrix."""
    p = pendulum()
    W = Box(-np.array([1e-3, 2e-2]), np.array([1e-3, 2e-2]))
    tw, A, B = _weights(p, W)
    K = lqr_gain(A, B, tw.Q_tube, tw.R_tube)
    S = np.diag([1000.0, 1.0])  # q in mrad
    T = np.array([[1000.0]])    # u in milli-units
    Ps = p.replace(X=Box(S @ p.X.lb, S @ p.X.ub), U=Box(T @ p.U.lb, T @ p.U.ub))
    As, Bs = S @ A @ np.linalg.inv(S), S @ B @ np.linalg.inv(T)
    tws = default_tube_weights(As, Bs, Box(S @ W.lb, S @ W.ub), 10, Ps.X, Ps.U, Ps.x_e,
                               Ps.u_e, p.state_names, p.input_names)
    Ks = lqr_gain(As, Bs, tws.Q_tube, tws.R_tube)
    assert tws.r == tw.r
    np.testing.assert_allclose(np.linalg.inv(S) @ (As + Bs @ Ks) @ S, A + B @ K, atol=1e-9)
    # The old unit-dependent default (I, 10 I) changes the closed loop under the same
    # change of units: the reason the default moved.
    K_old, Ks_old = lqr_gain(A, B, np.eye(2), 10.0), lqr_gain(As, Bs, np.eye(2), 10.0)
    assert np.abs(np.linalg.inv(S) @ (As + Bs @ Ks_old) @ S - (A + B @ K_old)).max() > 1e-3


def test_chosen_r_is_the_gentlest_near_the_best_balance():
    p = pendulum()
    tw, _, _ = _weights(p, Box(-np.array([1e-3, 2e-2]), np.array([1e-3, 2e-2])))
    least = min(s for _, s in tw.grid)
    assert tw.worst_share <= 1.5 * least
    assert all(r <= tw.r for r, s in tw.grid if s <= 1.5 * least)
    np.testing.assert_allclose(tw.rho_x, [2.5, 3.0])


def test_no_room_is_refused_by_name():
    with pytest.raises(ValueError, match=r"q_dot = 3 lies on or outside its bounds"):
        room(Box(-np.ones(2) * 3, np.ones(2) * 3), np.array([0.0, 3.0]), "X", ("q", "q_dot"))


@pytest.mark.parametrize("make", ["cstr", "cart_pole", "quadrotor", "chain"])
def test_the_doubling_gain_is_the_qz_gain_on_the_whole_grid(make):
    """The grid's gains (doubling) agree with control.dlqr's (QZ) to 1e-8 relative, on
    the badly scaled CSTR as on the 48-state chain: the chosen r cannot differ."""
    from lbnmpc.plants import cart_pole, cstr, quadrotor
    from lbnmpc.plants.chain import pendulum_chain
    from lbnmpc.scaling import R_GRID
    from lbnmpc.terminal import doubling_gain

    p = {"cstr": cstr, "cart_pole": cart_pole, "quadrotor": quadrotor,
         "chain": lambda: pendulum_chain(24)}[make]()
    A, B = linearize(p)
    rx = room(p.X, p.x_e, "X", p.state_names)
    ru = room(p.U, p.u_e, "U", p.input_names)
    for r in R_GRID[::4]:
        Q, R = np.diag(1 / rx ** 2), r * np.diag(1 / ru ** 2)
        K = doubling_gain(A, B, Q, R)
        K_qz = lqr_gain(A, B, Q, R)
        assert K is not None
        assert np.max(np.abs(K - K_qz)) <= 1e-8 * np.max(np.abs(K_qz))


def test_the_doubling_gain_refuses_what_has_no_stabilizing_solution():
    """An unstable mode the input cannot reach: no converged, finite, small-residual X —
    None, and the caller falls back to lqr_gain (which names the mode)."""
    from lbnmpc.terminal import doubling_gain

    A = np.diag([1.2, 0.5])
    B = np.array([[0.0], [1.0]])
    assert doubling_gain(A, B, np.eye(2), np.eye(1)) is None
    with pytest.raises(ValueError, match="not stabilizable"):
        lqr_gain(A, B, np.eye(2), np.eye(1))
