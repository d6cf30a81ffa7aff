"""Figures a reader can use: units on every axis, complete legends, scenario titles.

Short closed loops (30 steps) of the manipulator and the pendulum feed every plotting
function; each test checks what a reader of the figure relies on.
"""

import json
import re
from types import SimpleNamespace

import numpy as np
import pytest

from lbnmpc import Plant, plotting
from lbnmpc.cli import main
from lbnmpc.design import design
from lbnmpc.estimator import ConcurrentLearningEstimator
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import chen_allgower, pendulum, two_link_manipulator
from lbnmpc.reference import Reference
from lbnmpc.simulation import simulate
from lbnmpc.spec import simulate_from_spec

UNIT = re.compile(r"\[[^\]]+\]")
STEPS = 30


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def arm_runs(arm_design):
    d = arm_design
    track = simulate_from_spec(d, "tracking", steps=STEPS, label="LBNMPC (learning)")
    nolearn = simulate_from_spec(d, "tracking", steps=STEPS, label="LBNMPC (no learning)",
                                 learning=False)
    noisy = simulate_from_spec(d, "tracking", steps=STEPS, label="LBNMPC, noise 3e-3",
                               noise=3e-3)
    c = LBNMPC(d, estimator=ConcurrentLearningEstimator(d.plant),
               reference=Reference.constant(d.plant.x_e, d.plant.u_e))
    stab = simulate(c, [0.024, -0.016, 0.0, 0.04], STEPS, label="LBNMPC stabilization")
    return {"track": track, "nolearn": nolearn, "noisy": noisy, "stab": stab}


@pytest.fixture(scope="module")
def pend_design():
    return design(pendulum(), np.eye(2), 0.1 * np.eye(1), 10, W_region_x=([-1, -1], [1, 1]),
                  verify=False)


@pytest.fixture(scope="module")
def pend_run(pend_design):
    p = pend_design.plant
    c = LBNMPC(pend_design, estimator=ConcurrentLearningEstimator(p),
               reference=Reference.constant(p.x_e, p.u_e))
    return simulate(c, [0.3, 0.0], STEPS, label="pendulum LBNMPC")


def _figures(d, runs, plant):
    """Every plotting function's figure for one plant (``runs``: two closed loops)."""
    a, b = runs
    dims = (2, 3) if plant.nx >= 4 else (0, 1)
    return {
        "tracking": plotting.plot_tracking([a, b], "states", plant=plant),
        "errors": plotting.plot_tracking([a], "errors", errors=True, plant=plant, baseline=b),
        "inputs": plotting.plot_inputs([a, b], title="inputs", plant=plant),
        "estimates": plotting.plot_estimates([a, b], title="estimates", plant=plant),
        "cost": plotting.plot_cost([a, b], "cost", plant=plant),
        "stage_cost": plotting.plot_cost([a, b], "stage cost", optimal=False, plant=plant),
        "terminal": plotting.plot_terminal_region(d, b, (0, 1), "Ω"),
        "tightened": plotting.plot_tightened(d, dims=dims),
    }


@pytest.fixture(scope="module")
def arm_figures(arm_design, arm_runs):
    return _figures(arm_design, (arm_runs["track"], arm_runs["stab"]), arm_design.plant)


@pytest.fixture(scope="module")
def pend_figures(pend_design, pend_run):
    return _figures(pend_design, (pend_run, pend_run), pend_design.plant)


def _labelled(ax):
    """Labels of the curves and patches of an axis that are meant for a legend."""
    artists = list(ax.get_lines()) + list(ax.patches) + list(ax.collections)
    return {a.get_label() for a in artists if a.get_label() and not a.get_label().startswith("_")}


def _legend_texts(fig, ax):
    legends = list(fig.legends) + ([ax.get_legend()] if ax.get_legend() else [])
    return {t.get_text() for lg in legends for t in lg.get_texts()}


def _all_legend_texts(fig):
    return set().union(*(_legend_texts(fig, ax) for ax in fig.axes))


# ---------------------------------------------------------------------- axis labels
@pytest.mark.parametrize("which", ["arm_figures", "pend_figures"])
def test_every_axis_has_labels_with_units(which, request):
    for name, fig in request.getfixturevalue(which).items():
        assert fig.axes, name
        for ax in fig.axes:
            assert UNIT.search(ax.get_ylabel()), (name, ax.get_ylabel())
            xl = ax.get_xlabel()
            if not xl:
                # Stacked axes share one time axis: the bottom one carries its label.
                shared = [o.get_xlabel() for o in ax.get_shared_x_axes().get_siblings(ax)]
                xl = next((s for s in shared if s), "")
            assert UNIT.search(xl), (name, xl)


def test_manipulator_labels_name_velocities_and_torques(arm_figures):
    ylabels = [ax.get_ylabel() for ax in arm_figures["tracking"].axes]
    assert ylabels == ["q1 [rad]", "q2 [rad]", "q̇1 [rad/s]", "q̇2 [rad/s]"]
    assert [ax.get_ylabel() for ax in arm_figures["inputs"].axes] == ["τ1 [N·m]", "τ2 [N·m]"]
    est = [ax.get_ylabel() for ax in arm_figures["estimates"].axes]
    assert est[0] == "p5 [N·m·s/rad]" and est[2] == "p7 [N·m]"
    assert [ax.get_xlabel() for ax in arm_figures["estimates"].axes[2:]] == ["t [s]"] * 2
    tl = arm_figures["tightened"].axes
    assert (tl[0].get_xlabel(), tl[0].get_ylabel()) == ("q̇1 [rad/s]", "q̇2 [rad/s]")
    assert arm_figures["terminal"].axes[0].get_xlabel() == "q1 [rad]"


def test_pendulum_labels(pend_figures):
    assert [ax.get_ylabel() for ax in pend_figures["tracking"].axes] == ["q [rad]",
                                                                         "q̇ [rad/s]"]
    assert pend_figures["inputs"].axes[0].get_ylabel() == "u [rad/s²]"
    assert pend_figures["estimates"].axes[0].get_ylabel() == "damping [1/s]"


def test_unitless_plant_gets_no_empty_brackets():
    ca = chen_allgower()
    assert ca.state_units == ca.input_units == ca.theta_units == ()
    assert plotting.axis_label("x1", "") == "x1"
    assert plotting.axis_label("mu", "") == "μ"


@pytest.mark.parametrize("name, shown", [("q1_dot", "q̇1"), ("q_dot", "q̇"), ("q2_ddot", "q̈2"),
                                         ("tau1", "τ1"), ("mu", "μ"), ("p5", "p5"),
                                         ("damping", "damping"), ("x_1", "x1")])
def test_display_name(name, shown):
    assert plotting.display_name(name) == shown


# ---------------------------------------------------------------------- legends
@pytest.mark.parametrize("which", ["arm_figures", "pend_figures"])
def test_legends_name_every_curve(which, request):
    for name, fig in request.getfixturevalue(which).items():
        assert any(_labelled(ax) for ax in fig.axes), name  # not vacuous: curves are named
        for ax in fig.axes:
            missing = _labelled(ax) - _legend_texts(fig, ax)
            assert not missing, (name, missing)


def test_tracking_legend_has_runs_reference_and_baseline(arm_figures, arm_runs):
    texts = _all_legend_texts(arm_figures["tracking"])
    assert {"LBNMPC (learning)", "LBNMPC stabilization", "reference x_r"} <= texts
    assert "LBNMPC stabilization (baseline)" in _all_legend_texts(arm_figures["errors"])


def test_estimates_legend_has_true_values(arm_figures, pend_figures):
    texts = _all_legend_texts(arm_figures["estimates"])
    assert "p5 true = 1.1" in texts and "p7 true = 2.35" in texts
    assert "damping true = 0.5" in _all_legend_texts(pend_figures["estimates"])


def test_baseline_is_drawn_above_noisy_runs(arm_runs):
    fig = plotting.plot_tracking([arm_runs["noisy"], arm_runs["nolearn"]], errors=True,
                                 baseline=arm_runs["track"])
    for ax in fig.axes:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        base = lines["LBNMPC (learning) (baseline)"]
        for label in ("LBNMPC, noise 3e-3", "LBNMPC (no learning)"):
            other = lines[label]
            assert base.get_zorder() > other.get_zorder()
            # ...and the others stay visible around it: wider, translucent.
            assert other.get_linewidth() > base.get_linewidth() and other.get_alpha() < 1


def test_terminal_region_names_the_trajectory(arm_figures):
    texts = _all_legend_texts(arm_figures["terminal"])
    assert "closed-loop state" in texts and "tracking error" not in texts
    assert any(t.startswith("Ω") for t in texts) and "equilibrium x_e" in texts


# ---------------------------------------------------------------------- titles
def test_stabilize_plots_are_not_titled_tracking(arm_design, tmp_path, monkeypatch):
    path = arm_design.save(tmp_path / "d.lbn")
    figs = {}

    def capture(fig, p):
        figs[p.name] = fig
        return p

    monkeypatch.setattr(plotting, "save", capture)
    rc = main(["simulate", str(path), "--scenario", "stabilize", "--steps", "5", "--out",
               str(tmp_path / "s")])
    assert rc == 0 and {"states.png", "errors.png", "inputs.png", "cost.png"} <= set(figs)
    for name, fig in figs.items():
        titles = [fig.get_suptitle()] + [ax.get_title() for ax in fig.axes]
        text = " ".join(titles).lower()
        assert "tracking" not in text, (name, titles)
        assert "stabilization" in text, (name, titles)


# ---------------------------------------------------------------------- tightened sets
def test_tightened_stage0_is_x_cap_w_region(arm_design, arm_figures):
    assert arm_design.W_region is not None
    left, right = arm_figures["tightened"].axes
    labels = _labelled(left)
    assert "X ∩ W region" in labels and "X ⊖ C₀" not in labels
    assert any(lab.startswith("(X ∩ W region) ⊖ T") for lab in labels)
    # The stage-0 set drawn is X ∩ region: its projection is the region's velocity box.
    stage0 = next(p for p in left.patches if p.get_label() == "X ∩ W region")
    v = stage0.get_xy()
    np.testing.assert_allclose([v[:, 0].min(), v[:, 0].max()], [-0.5, 0.5], atol=1e-9)
    assert {lab[0] for lab in _labelled(right)} == {"T"} and "$T_k$" in right.get_title()


def test_stage_labels_without_region_or_remainder():
    d = SimpleNamespace(W_region=None, remainder=None)
    assert plotting.stage_set_labels(d, [0, 3, 12]) == {0: "X", 3: "X ⊖ C₃", 12: "X ⊖ C₁₂"}


# ---------------------------------------------------------------------- plant units
def test_manipulator_units_and_names():
    arm = two_link_manipulator()
    assert arm.state_names == ("q1", "q2", "q1_dot", "q2_dot")
    assert arm.state_units == ("rad", "rad", "rad/s", "rad/s")
    assert arm.input_units == ("N·m", "N·m")
    assert arm.theta_units == ("N·m·s/rad", "N·m")
    p = pendulum()
    assert (p.state_units, p.input_units, p.theta_units) == (("rad", "rad/s"), ("rad/s²",),
                                                             ("1/s",))


def test_units_round_trip_through_dict():
    arm = two_link_manipulator()
    data = json.loads(json.dumps(arm.to_dict()))
    back = Plant.from_dict(data)
    assert (back.state_units, back.input_units, back.theta_units) == (
        arm.state_units, arm.input_units, arm.theta_units)
    assert back.to_dict() == data


def test_dict_without_units_loads_unitless_and_writes_back_unchanged():
    data = two_link_manipulator().to_dict()
    for key in ("state_units", "input_units", "theta_units"):
        del data[key]
    back = Plant.from_dict(data)
    assert back.state_units == back.input_units == back.theta_units == ()
    assert back.to_dict() == data


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(state_units=("rad",)), ValueError, "state_units must be empty.*2 entries"),
    (dict(input_units="N·m"), TypeError, "input_units must be a sequence"),
    (dict(theta_units=(1,)), TypeError, "theta_units must contain strings"),
])
def test_bad_units_are_rejected(kwargs, err, match):
    with pytest.raises(err, match=match):
        pendulum().replace(**kwargs)


# ---------------------------------------------------------------------- markdown
def test_markdown_cells_escape_pipes():
    assert plotting.md_escape("|u| <= 5") == r"\|u\| <= 5"
    assert plotting.md_escape("a\nb") == "a b"
    table = plotting.markdown_table(["claim", "holds"], [["|u| <= 5", "yes"],
                                                         ["final |θ̂ − θ|", 1]])
    for line in table.splitlines():
        # Cells split at unescaped pipes only: always the two columns.
        assert len(re.split(r"(?<!\\)\|", line)) == 4, line
    with pytest.raises(ValueError, match="3 cells"):
        plotting.markdown_table(["a", "b"], [[1, 2, 3]])


def test_terminal_region_curves_lie_on_the_boundary_of_omega(arm_design, arm_figures,
                                                              pend_design, pend_figures):
    """The section (other states at x_e) is a level curve V_f = α; the projection's
    points are the support points of Ω in the plane (nothing of Ω lies outside)."""
    for d, fig in ((arm_design, arm_figures["terminal"]), (pend_design, pend_figures["terminal"])):
        T, dims = d.terminal, [0, 1]
        lines = {ln.get_label(): ln.get_xydata() for ln in fig.axes[0].get_lines()}
        sec = lines["Ω section through x_e" if d.plant.nx > 2 else "Ω"]
        full = np.tile(T.x_e, (len(sec), 1))
        full[:, dims] = sec
        np.testing.assert_allclose(T.value(full), T.alpha, rtol=1e-9)
        if d.plant.nx > 2:
            prj = lines["Ω projection"] - T.x_e[dims]
            # x in the projection's boundary ⇔ x' ((αP⁻¹)[dims, dims])⁻¹ x = 1.
            S = T.alpha * np.linalg.inv(T.P)[np.ix_(dims, dims)]
            np.testing.assert_allclose(np.einsum("ki,ij,kj->k", prj, np.linalg.inv(S), prj),
                                       1.0, rtol=1e-9)


# ---------------------------------------------------------------------- issue 27: the point shows
def _bound_lines(ax):
    """The lines of X's bounds on ``ax`` (red, dotted)."""
    return [ln for ln in ax.get_lines() if ln.get_color() == "r" and ln.get_linestyle() == ":"]


def test_tracking_draws_the_bounds_of_x(arm_runs, arm_design):
    """X's bounds are lines on the state panels (q̇ ∈ [−1, 1] is near the curves), and the
    legend names them even though the first panel (q1, bound far off) has none; fails if
    the bounds are not drawn or the legend takes the first panel's curves only."""
    fig = plotting.plot_tracking([arm_runs["track"]], plant=arm_design.plant)
    levels = {round(float(y), 9) for ax in fig.axes[2:4] for ln in _bound_lines(ax)
              for y in ln.get_ydata()}
    assert {-1.0, 1.0} <= levels
    assert "bound of X" in _all_legend_texts(fig)


def test_error_panels_draw_x_minus_the_reference(arm_runs, arm_design):
    """For errors the bound is x_max − x_r(t), a curve; fails if X is drawn unshifted."""
    r = arm_runs["track"]
    fig = plotting.plot_tracking([r], errors=True, plant=arm_design.plant)
    ax = fig.axes[3]                                         # q̇2: X is ±1 rad/s
    ys = [ln.get_ydata() for ln in _bound_lines(ax)]
    want = np.array([-1.0 - r.x_ref[:, 3], 1.0 - r.x_ref[:, 3]])
    assert len(ys) == 2 and all(any(np.allclose(y, w) for y in ys) for w in want)


def test_zoom_column_scales_to_the_curves_after_the_transient(arm_runs, arm_design):
    """The right column starts at zoom_after and its y range is the curves' range there
    (far narrower than the transient's); fails if the zoom keeps the full axis."""
    r = arm_runs["track"]
    t0 = float(r.t[10])
    fig = plotting.plot_tracking([r], errors=True, plant=arm_design.plant, zoom_after=t0)
    left, right = fig.axes[:4], fig.axes[4:8]
    for i, ax in enumerate(right):
        e = (r.x[:, i] - r.x_ref[:, i])[r.t >= t0]
        lo, hi = ax.get_ylim()
        assert ax.get_xlim()[0] == pytest.approx(t0)
        assert lo <= e.min() and hi >= e.max()
        assert hi - lo <= 1.2 * (e.max() - e.min()) + 1e-9
        assert hi - lo < np.ptp(left[i].get_ylim())
    assert "zoom" in right[0].get_title()
    with pytest.raises(ValueError, match="zoom_after.*after the end"):
        plotting.plot_tracking([r], zoom_after=1e3)


def test_cost_panel_ends_at_the_summed_stage_cost(arm_runs, arm_design):
    """The bottom panel is Σ ℓ from cost_after on, per run: its end values are the sums a
    "x % lower cost" claim compares; fails if it sums from 0 or plots ℓ itself."""
    a, b = arm_runs["nolearn"], arm_runs["track"]
    t0 = float(a.t[5])
    fig = plotting.plot_tracking([a, b], plant=arm_design.plant, cost_after=t0)
    cost = fig.axes[-1]
    ends = sorted(ln.get_ydata()[-1] for ln in cost.get_lines())
    want = sorted(float(np.sum(r.stage_cost[r.t[:-1] >= t0])) for r in (a, b))
    np.testing.assert_allclose(ends, want, rtol=1e-12)
    assert "Σ ℓ" in cost.get_ylabel() and UNIT.search(cost.get_ylabel())
