"""The contraction tube's pieces (issue 24): the certified Jacobian hull, the LMI metric,
and the premise test that can fail — the sampled incremental contraction over the region,
independent of the hull and the LMIs, with ρ understated by 10 % or one hull vertex
dropped (both seen failing)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbnmpc.plants import cstr, pendulum
from lbnmpc.sets import Box
from lbnmpc.tubes import bound_disturbance
from lbnmpc.tubes.contraction import (
    ContractionInfeasibleError,
    contraction_tube,
    jacobian_hull,
    sample_contraction,
    vertex_rate,
)

#: The pendulum at |q| <= 2.5 rad: cos q runs from -0.80 to 1, so the box-remainder tube
#: designs only after its retry (issue 24).
WIDE = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))


@pytest.fixture(scope="module")
def pend():
    return pendulum()


@pytest.fixture(scope="module")
def wide_tube(pend):
    W = bound_disturbance(pend, WIDE, pend.U).W
    return contraction_tube(pend, W, 10, WIDE, pend.U)


def test_hull_encloses_sampled_jacobians(pend):
    import casadi as ca

    hull = jacobian_hull(pend, WIDE, pend.U)
    assert hull.label.startswith("certified") and hull.n_vertices == 2 ** hull.varying
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    fx = ca.Function("A", [x, u], [ca.jacobian(pend.f_nominal(x, u), x)])
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(2000):
        xs = rng.uniform(WIDE.lb, WIDE.ub)
        A = np.asarray(fx(xs, rng.uniform(pend.U.lb, pend.U.ub)))
        assert np.all(A >= hull.A_lo) and np.all(A <= hull.A_hi)
        samples.append(A)
    # Tight, not vacuous: each entry's enclosure within 10 % of its sampled range.
    S = np.array(samples)
    width, seen = hull.A_hi - hull.A_lo, S.max(0) - S.min(0)
    assert np.all(width <= 1.1 * seen + 1e-12), (width, seen)


def test_wide_pendulum_has_a_tube_that_takes_little_room(wide_tube):
    t = wide_tube
    assert 0 < t.rho < 1 and t.share < 0.5
    assert np.all(np.diff(t.s) > 0) and t.s[0] == 0
    assert t.rho >= t.rho_lmi * (1 - 1e-6)  # recomputed, never below what was solved


def test_sampled_contraction_holds(pend, wide_tube):
    assert sample_contraction(pend, wide_tube, WIDE, pend.U) <= 1.0


def test_mutant_rho_understated_fails(pend, wide_tube):
    low = dataclasses.replace(wide_tube, rho=0.9 * wide_tube.rho)
    assert sample_contraction(pend, low, WIDE, pend.U) > 1.0


def test_mutant_one_vertex_dropped_fails(pend):
    W = bound_disturbance(pend, WIDE, pend.U).W
    hull = jacobian_hull(pend, WIDE, pend.U)
    rates, excess = [], []
    for i in range(hull.n_vertices):
        keep = [j for j in range(hull.n_vertices) if j != i]
        cut = dataclasses.replace(hull, A=hull.A[keep], B=hull.B[keep])
        t = contraction_tube(pend, W, 10, WIDE, pend.U, hull=cut)
        rates.append(sample_contraction(pend, t, WIDE, pend.U))
        excess.append(vertex_rate(hull, t.P, t.K) / t.rho - 1)
    assert max(rates) > 1.0, rates
    # the full hull sees what the cut one misses: its rate exceeds the claimed ρ
    assert max(excess) > 1e-3, excess


def test_infeasible_region_names_the_knobs():
    plant = cstr()
    W = Box(-1e3 * np.ones(2), 1e3 * np.ones(2))
    with pytest.raises(ContractionInfeasibleError, match="W_region"):
        contraction_tube(plant, W, 20, rho_grid=(0.5,))
