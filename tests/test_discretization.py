"""The discretization error as D: bounded over the region, added to W by design(), so a
loop closed with RK4 keeps the model error inside W — and leaves it without."""

import warnings

import numpy as np
import pytest

from lbnmpc import Plant
from lbnmpc.design import design
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants.pendulum import pendulum
from lbnmpc.simulation import simulate
from lbnmpc.spec import parse_spec
from lbnmpc.tubes.discretization import bound_discretization, integration_error

FAST = {"W_samples": 300, "verify_samples": 300}


@pytest.fixture(scope="module")
def plant():
    return pendulum(Ts=0.05, angle_limit=0.6, theta_box=(0.3, 0.4), theta_true=0.38)


def test_bound_holds_on_fresh_samples_and_matches_the_taylor_term(plant):
    db = bound_discretization(plant, n_samples=2000, seed=0)
    E = integration_error(plant, "rk4", 10)
    rng = np.random.default_rng(7)
    n = 5000
    x = rng.uniform(plant.X.lb, plant.X.ub, (n, 2))
    u = rng.uniform(plant.U.lb, plant.U.ub, (n, 1))
    th = rng.uniform(0.3, 0.4, (n, 1))
    e = np.asarray(E.map(n)(x.T, u.T, th.T)).T
    assert np.all(e <= db.D.ub) and np.all(e >= db.D.lb)
    # The Euler step misses Ts²/2 q̈ in the angle: |q̈| <= 9.81 sin 0.6 + 0.4·3 + 10.
    taylor = 0.05 ** 2 / 2 * (9.81 * np.sin(0.6) + 0.4 * 3.0 + 10.0)
    assert db.raw.ub[0] == pytest.approx(taylor, rel=0.05)
    assert db.D.ub[0] == pytest.approx(1.05 * db.raw.ub[0])  # the 5 % margin
    assert db.label.startswith("sampled/optimized")


@pytest.mark.slow
def test_rk4_loop_stays_in_W_only_when_D_includes_the_discretization_error(plant):
    counts = {}
    for disc in (None, "rk4"):
        d = design(plant, 1.0, 0.1, 8, discretization=disc, **FAST)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            r = simulate(LBNMPC(d), [0.4, 0.0], 40, integrator="rk4")
        # simulate says beforehand that W does not cover the integration error
        said = [w for w in caught if "discretization='rk4'" in str(w.message)]
        assert bool(said) == (disc is None)
        assert r.meta["steps_outside_W_region"] == 0
        counts[disc] = r.meta["model_error_outside_W"]
    # Without D the angle row of W is 0 and every step with q̈ != 0 leaves it.
    assert counts[None] >= 35
    assert counts["rk4"] == 0
    assert "discretization" in d.diagnostics["W"]
    assert d.plant.D is not None and d.plant.D.ub[0] > 0.02


def test_discretization_needs_continuous_dynamics_and_a_computed_W(plant):
    def step(x, u, th):
        return [x[0] + 0.1 * x[1], x[1] + 0.1 * (u[0] - th[0] * x[1])]

    discrete = Plant.from_discrete(step, nx=2, nu=1, ntheta=1, theta_nominal=[0.3],
                                   theta_box=([0.2], [0.4]), X=([-1, -1], [1, 1]),
                                   U=([-1], [1]))
    with pytest.raises(ValueError, match="Plant.from_continuous"):
        bound_discretization(discrete)
    with pytest.raises(ValueError, match="with W given"):
        design(plant, 1.0, 0.1, 8, W=plant.X.__class__([0, 0], [0, 0.01]),
               discretization="rk4", **FAST)


def test_spec_key_discretization_is_a_choice():
    spec = parse_spec({"plant": {"name": "chen_allgower"},
                       "design": {"N": 5, "discretization": "rk4"}})
    assert spec["design"]["discretization"] == "rk4"
    with pytest.raises(Exception, match="design.discretization"):
        parse_spec({"plant": {"name": "chen_allgower"},
                    "design": {"N": 5, "discretization": "rk45"}})
