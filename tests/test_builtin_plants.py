"""The new built-in plants: each spec designs with the defaults and keeps X and U in a
closed loop; the CSTR's equilibrium comes from trim."""

from pathlib import Path

import numpy as np
import pytest

from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import cstr
from lbnmpc.reference import Reference
from lbnmpc.simulation import simulate
from lbnmpc.spec import design_from_spec, load_spec

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

#: Checks every built-in spec must pass. robust_terminal (Lemma 1 for every w in W) is
#: reported, not required: it fails for these plants as for the paper's manipulator.
REQUIRED = ("terminal_invariance", "terminal_decrease", "W_covers_samples",
            "error_dynamics_in_W_plus_R", "tightened_nonempty")


@pytest.mark.parametrize("name, steps", [("cart_pole", 60), ("quadrotor", 40)])
def test_builtin_spec_designs_with_defaults_and_keeps_constraints(name, steps):
    spec = load_spec(EXAMPLES / f"{name}.toml")
    assert not {"tau", "Q_tube", "R_tube", "tube_gain", "W_region_x"} & set(spec["design"])
    spec["design"]["verify_samples"] = 4000  # fast; the CLI's verify uses the default
    d = design_from_spec(spec)
    checks = d.diagnostics["checks"]
    for key in REQUIRED:
        assert checks[key]["holds"], (key, checks[key])
    assert d.diagnostics["tube_weights"]["worst_share"] < 1
    plant = d.plant
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(plant), soft="terminal",
               reference=Reference.constant(plant.x_e, plant.u_e))
    x0 = np.asarray(spec["simulation"]["stabilize_x0"], float)
    m = simulate(c, x0, steps).metrics()
    assert m["state_violations"] == 0 and m["input_violations"] == 0
    assert m["model_error_outside_W"] == 0


def test_cstr_equilibrium_is_trimmed_in_badly_scaled_units():
    p = cstr()
    assert p.x_e[0] == 0.5
    assert p.x_e[1] == pytest.approx(350.0, rel=1e-12)
    assert p.u_e[0] == pytest.approx(-41666.67, rel=1e-6)
    r = p.step(p.x_e, p.u_e) - p.x_e
    assert np.abs(r).max() < 1e-12
    np.testing.assert_allclose(p.X.center, p.x_e, rtol=1e-12)


def test_cstr_default_design_is_refused_by_the_remainder_with_knobs():
    """Measured limitation (issue #13): over ±10 K the Arrhenius term's Jacobian changes
    by a factor 2, and the remainder fixed point diverges; the error names the knobs."""
    from lbnmpc.design import design

    p = cstr()
    with pytest.raises(ValueError, match=r"no fixed point.*on T.*Knobs"):
        design(p, np.diag([1 / 0.2 ** 2, 1 / 10 ** 2]), 1 / 20000 ** 2, 20, verify=False)
