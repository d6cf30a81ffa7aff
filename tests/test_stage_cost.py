"""A general stage cost ℓ(x, u) beside Q and R (issue 27; lbnmpc.terminal.stage_cost).

Criteria: the extra cost changes the plan (it is in the objective the controller
minimizes, with the exact Hessian of IPOPT); the Gauss–Newton cores refuse it with the
fix; the design checks condition (ii) with the whole cost and the check fails for a cost
that does not vanish at the equilibrium (it can fail); the cost survives the design file
as data; safety is untouched (the tightening and the tube are the same).
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from lbnmpc import LBNMPC, Design, design
from lbnmpc.design_options import VerifyOptions
from lbnmpc.plants import pendulum
from lbnmpc.terminal.stage_cost import as_stage_cost


def _ell(x, u):
    return 50.0 * (1.0 - ca.cos(x[0])) ** 2  # a soft-well penalty on the angle


@pytest.fixture(scope="module")
def designs():
    p = pendulum()
    vo = VerifyOptions(samples=4000)
    return (design(p, np.eye(2), 0.1, 10, verification=vo),
            design(p, np.eye(2), 0.1, 10, verification=vo, stage_cost=_ell))


def test_the_extra_cost_changes_the_plan_and_is_solved_by_ipopt(designs):
    d0, d1 = designs
    x0 = np.array([1.0, 0.0])
    c0, c1 = LBNMPC(d0, solver="ipopt"), LBNMPC(d1)
    assert c1.solver.name == "ipopt"  # auto picks the exact Hessian
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u0, u1 = c0.step(x0, 0), c1.step(x0, 0)
    assert abs(float(u1[0]) - float(u0[0])) > 1e-3
    # the reported optimal cost includes ℓ: it exceeds the quadratic part of its plan
    h = c1.history[-1]
    xl = np.asarray(h.x_learned)
    extra = sum(float(_ell(xl[k], h.u_plan[k])) for k in range(d1.N))
    assert extra > 0 and h.cost >= extra


def test_the_gauss_newton_cores_refuse_it_with_the_fix(designs):
    _, d1 = designs
    for solver in ("sqp", "sqp-condensed", "rti"):
        with pytest.raises(ValueError, match="use solver='ipopt'"):
            LBNMPC(d1, solver=solver)


def test_condition_ii_with_the_whole_cost_is_checked_and_can_fail(designs):
    _, d1 = designs
    chk = d1.diagnostics["checks"]["terminal_decrease_stage_cost"]
    assert chk["label"].startswith("sampled")
    assert (chk["margin"] >= 0) == chk["holds"]
    bad = design(pendulum(), np.eye(2), 0.1, 10, verification=VerifyOptions(verify=False),
                 stage_cost=lambda x, u: 1.0 + 0 * x[0])
    b = bad.diagnostics["checks"]["terminal_decrease_stage_cost"]
    assert not b["holds"] and b["margin"] < 0 and "ℓ(x_e, u_e) = 1" in b["label"]


def test_safety_does_not_depend_on_the_cost(designs):
    d0, d1 = designs
    for S0, S1 in zip(d0.X_tight + d0.U_tight, d1.X_tight + d1.U_tight, strict=True):
        assert np.array_equal(S0.h, S1.h)
    assert np.array_equal(d0.W.ub, d1.W.ub) and d0.alpha == d1.alpha


def test_the_cost_is_stored_as_data_and_round_trips(designs, tmp_path):
    _, d1 = designs
    back = Design.load(d1.save(tmp_path / "cost.lbn"))
    x, u = np.array([0.7, -0.2]), np.array([0.3])
    assert float(back.stage_cost(x, u)) == float(d1.stage_cost(x, u))
    with pytest.raises(ValueError, match="one expression"):
        as_stage_cost(lambda x, u: [x[0], x[1]], 2, 1)
