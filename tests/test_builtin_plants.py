"""The new built-in plants: each spec designs with the defaults and keeps X and U in a
closed loop; the CSTR's equilibrium comes from trim, and its wide window is refused."""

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
REQUIRED = ("terminal_invariance", "terminal_constraints", "terminal_decrease",
            "W_covers_samples", "tightened_nonempty")
#: The premises of the tube "auto" kept (the CSTR's is the contraction tube).
TUBE_PREMISES = {"remainder": ("error_dynamics_in_W_plus_R", "remainder_in_R"),
                 "contraction": ("contraction_rate", "contraction_sampled", "W_in_metric")}


@pytest.mark.slow
@pytest.mark.parametrize("name, steps", [("cart_pole", 60), ("quadrotor", 40), ("cstr", 40)])
def test_builtin_spec_designs_with_defaults_and_keeps_constraints(name, steps):
    spec = load_spec(EXAMPLES / f"{name}.toml")
    assert not {"tau", "Q_tube", "R_tube", "tube_gain", "W_region_x"} & set(spec["design"])
    spec["design"]["verify_samples"] = 4000  # fast; the CLI's verify uses the default
    d = design_from_spec(spec)
    checks = d.diagnostics["checks"]
    kind = d.diagnostics["tube"]["kind"]
    for key in REQUIRED + TUBE_PREMISES[kind]:
        assert checks[key]["holds"], (key, checks[key])
    if kind == "remainder":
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


def test_cstr_closed_loop_uses_full_cooling_and_keeps_the_window():
    """Started 2 K above the setpoint (1 K from the window's edge), the first input is
    full cooling — the input bound binds (margin 0) — and T never leaves the 3 K
    window; the nominal plan still reaches Ω (no fallback, every step guaranteed)."""
    spec = load_spec(EXAMPLES / "cstr.toml")
    spec["design"]["verify"] = False  # designed and verified in the test above
    d = design_from_spec(spec)
    plant = d.plant
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(plant), soft="terminal",
               reference=Reference.constant(plant.x_e, plant.u_e))
    res = simulate(c, np.asarray(spec["simulation"]["stabilize_x0"], float), 40)
    m = res.metrics()
    assert m["fallbacks"] == 0 and m["steps_without_guarantee"] == 0
    assert m["state_violations"] == 0 and m["input_violations"] == 0
    # The binding constraint: u(0) sits on U's lower bound (maximum cooling).
    assert res.u[0, 0] == pytest.approx(plant.U.lb[0], abs=1e-3)
    assert m["min_input_margin"] == pytest.approx(0.0, abs=1e-3)
    # T starts 1 K below X's upper bound and only falls; C_A keeps >= 0.09 mol/L.
    assert res.x[:, 1].max() <= plant.X.ub[1] - 1.0 + 1e-9
    assert m["min_state_margin"] > 0.05
    # It settles near the setpoint (the nominal target leaves a small offset: θ_true ≠ θ_0).
    assert abs(res.x[-1, 1] - plant.x_e[1]) < 0.5


def test_cstr_wide_window_is_refused_by_the_remainder_with_knobs():
    """Measured limitation (issue #13): over ±10 K the Arrhenius factor changes by ×2
    and the remainder fixed point diverges with the default gains; the stiffer gains the
    default retries make it converge but empty the tightened inputs. The error names the
    tightened set, the retry and the knobs. The default window (±3 K, ±0.1 mol/L) designs
    (above)."""
    from lbnmpc.design import design

    p = cstr(temperature_band=10.0, concentration_band=0.2)
    with pytest.raises(ValueError, match=r"U ⊖ K_tube C_\d+ is empty.*horizon N.*made "
                                         r"stiffer.*diverged"):
        design(p, np.diag([100.0, 10.0]), 1 / 20000 ** 2, 20, verify=False)


def test_cstr_5K_window_designs_after_the_default_retries_a_stiffer_tube_gain():
    """Issue #13: at ±5 K the linear-tube shares of lbnmpc.scaling are flat in r (all
    within SLACK of the least), so the gentlest r = 1e4 is taken first (ρ(A_K) = 0.983) and
    the remainder diverges; the default then retries stiffer factors (decades of r) and
    designs. A user's own tube weights are never retried: they fail as given."""
    from lbnmpc.design import design

    p = cstr(temperature_band=5.0)
    Q, R = np.diag([100.0, 10.0]), 1 / 20000 ** 2
    d = design(p, Q, R, 20, verify=False, tube="remainder")
    tw = d.diagnostics["tube_weights"]
    tried = tw["retried_after_divergence"]
    assert tried and tried[0]["r"] > tw["r"] and "no fixed point" in tried[0]["error"]
    assert d.diagnostics["remainder"]["share"].max() < 0.3 and d.alpha > 0
    Qb, Rb = np.diag([1 / 0.1 ** 2, 1 / 5 ** 2]), np.array([[1e4 / 20000 ** 2]])
    with pytest.raises(ValueError, match=r"no fixed point"):
        design(p, Q, R, 20, Q_tube=Qb, R_tube=Rb, verify=False, tube="remainder")


def test_cstr_5K_window_designs_without_a_retry_by_default():
    """Issue 24: with tube="auto" (the default) the ±5 K window designs at the first
    attempt — the contraction tube, where the remainder's fixed point diverges at the
    default gain — and the report names both candidates."""
    from lbnmpc.design import design

    d = design(cstr(temperature_band=5.0), np.diag([100.0, 10.0]), 1 / 20000 ** 2, 20,
               verify=False)
    rep = d.diagnostics["tube"]
    assert rep["kind"] == "contraction" and d.contraction is not None
    assert not rep["candidates"]["remainder"]["exists"]
    assert "no fixed point" in rep["candidates"]["remainder"]["error"]
    assert 0 < rep["candidates"]["contraction"]["left_share"] < 1
