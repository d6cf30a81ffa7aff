"""Rich displays in Jupyter: ``_repr_html_`` of designs, sets, closed loops and campaigns.

A cell that ends in one of these objects must show the numbers a reader checks (α, N, the
checks with their labels exact/certified/sampled, violations, margins) and, for a 2-D set
or a design, a small inline figure; ``repr`` stays as it was.
"""

import re

import numpy as np
import pytest

from lbnmpc import display
from lbnmpc.campaign import campaign
from lbnmpc.design import design
from lbnmpc.mpc import LBNMPC
from lbnmpc.plants import pendulum
from lbnmpc.plotting import stage_set_labels
from lbnmpc.reference import Reference
from lbnmpc.sets import Box, Ellipsoid, HPolytope, Zonotope
from lbnmpc.sets.html import COLORS
from lbnmpc.simulation import simulate


def _text(html: str) -> str:
    """The visible text of an HTML fragment (tags and the style block removed)."""
    html = re.sub(r"<style>.*?</style>", "", html, flags=re.S)
    html = re.sub(r"<svg.*?</svg>", "[figure]", html, flags=re.S)
    return re.sub(r"<[^>]+>", " ", html)


@pytest.fixture(scope="module")
def pend_design():
    return design(pendulum(angle_limit=1.5), np.eye(2), 0.1, 10, R_tube=1.0,
                  verify_samples=2000)


@pytest.fixture(scope="module")
def pend_run(pend_design):
    p = pend_design.plant
    c = LBNMPC(pend_design, solver="sqp", reference=Reference.constant(p.x_e, p.u_e))
    return simulate(c, [0.4, 0.0], 10, label="pendulum <test>")


# ---------------------------------------------------------------------- sets
@pytest.mark.parametrize("S, kind", [
    (Box(np.array([-1.0, -2.0]), np.array([1.0, 2.0])), "Box"),
    (Zonotope(np.zeros(2), np.array([[1.0, 0.5, 0.2], [0.0, 1.0, -0.3]])), "Zonotope"),
    (HPolytope(np.vstack([np.eye(2), -np.eye(2), [[1.0, 1.0]]]),
               np.array([1.0, 1.0, 1.0, 1.0, 1.5])), "HPolytope"),
    (Ellipsoid(np.diag([1.0, 4.0]), 2.0), "Ellipsoid"),
])
def test_2d_sets_show_hull_and_figure(S, kind):
    html = S._repr_html_()
    text = _text(html)
    assert f"{kind} in R^2" in text
    assert "<svg" in html and "</svg>" in html
    hull = S.interval_hull()
    for v in (*hull.lb, *hull.ub):
        assert display.fmt(v) in text          # the interval hull's numbers
    assert "exact" in text                     # the hull's label
    assert repr(S) == {"Box": "Box(lb=[-1.0, -2.0], ub=[1.0, 2.0])",
                       "Zonotope": "Zonotope(dim=2, generators=3)",
                       "HPolytope": "HPolytope(dim=2, facets=5)",
                       "Ellipsoid": "Ellipsoid(dim=2, alpha=2)"}[kind]


def test_higher_dimensional_and_empty_sets():
    html = Box(np.zeros(4), np.ones(4))._repr_html_()
    assert "<svg" not in html and "dimension 4: no figure" in _text(html)
    empty = HPolytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, -2.0]))
    text = _text(empty._repr_html_())
    assert "empty" in text and "Chebyshev radius" in text
    z = Zonotope(np.zeros(4), np.eye(4))._repr_html_()
    assert "4 generators" in _text(z)


# ---------------------------------------------------------------------- design
def test_design_shows_alpha_N_and_labelled_checks(pend_design):
    d = pend_design
    html = d._repr_html_()
    text = _text(html)
    assert f"{d.alpha:.6g}" in text and "terminal level α" in text
    assert f"horizon N {d.N}" in " ".join(text.split())
    checks = d.diagnostics["checks"]
    for name, c in checks.items():
        assert name in text and c["label"] in text
    assert "exact" in text and "sampled" in text
    assert "✓ holds" in text
    # a failing check is shown as failing: the remainder tube's robust terminal condition
    # fails on this pendulum (the default's contraction tube meets it)
    bad = design(pendulum(angle_limit=1.5), np.eye(2), 0.1, 10, R_tube=1.0,
                 verify_samples=500, tube="remainder")
    assert not bad.diagnostics["checks"]["robust_terminal"]["holds"]
    assert "✗ FAILS" in _text(bad._repr_html_())
    assert "heuristic" in text                       # the tracking terminal set
    # The figure itself (not only the check table) shows X, the tightened sets and Ω.
    svg = re.search(r"<svg.*?</svg>", html, flags=re.S).group(0)
    for label in ("X", "Ω", stage_set_labels(d, [d.N])[d.N]):
        assert f">{label}</text>" in svg, label
    assert display.fmt(float(d.W.radius[1])) in text
    assert repr(d).startswith("Design(plant=Plant('pendulum'")


def test_check_rows_read_margins_and_old_values():
    rows = display.check_rows({
        "a": {"holds": True, "label": "exact", "margin": 0.25, "meaning": "room left"},
        "b": {"holds": False, "label": "sampled (10 points)", "value": 3.0},
        "c": "True"})
    assert rows[0][2] == "exact" and rows[0][4] == "0.25 (room left)"
    assert rows[1][2] == "sampled" and "FAILS" in rows[1][1] and rows[1][4] == "3 (value)"
    assert rows[2][3] == "unlabelled"


# ---------------------------------------------------------------------- closed loops
def test_simulation_result_shows_metrics(pend_run):
    r = pend_run
    m = r.metrics()
    html = r._repr_html_()
    text = _text(html)
    assert "pendulum &lt;test&gt;" in html          # labels are escaped
    assert "10 (0.5 s)" in text
    assert "state violations (exact, every sample against X)" in text
    assert display.fmt(m["total_cost"]) in text
    assert display.fmt(m["min_state_margin"]) in text
    assert "premise" in text and "<svg" in html
    assert repr(r).startswith("SimulationResult(label='pendulum <test>'")


def test_campaign_result_shows_summary(pend_design):
    p = pend_design.plant
    c = campaign(pend_design, 2, seed=0, solver="sqp", n_steps=5,
                 scenario=Reference.constant(p.x_e, p.u_e), backend="sequential",
                 progress=False)
    html = c._repr_html_()
    text = _text(html)
    s = c.summary
    assert "2 runs of lbnmpc" in text
    assert f"{s['runs_with_state_violation']} / 2" in text
    assert display.fmt(s["min_state_margin"]) in text
    assert "<svg" in html
    assert repr(c).startswith("CampaignResult(records=")


def test_svg_escapes_and_handles_degenerate_input():
    svg = display.svg_figure([(np.array([[0.0, 0.0]]), {"label": "a < b"})], "x & y", "z")
    assert "a &lt; b" in svg and "x &amp; y" in svg and "<circle" in svg
    # A legend entry is drawn in its item's colour and dash (a zero line's default too).
    svg = display.line_svg(np.arange(3.0), np.array([1.0, -1.0, 2.0]), label="m", zero="0")
    assert svg.count('stroke="#d62728" stroke-width="0.8" stroke-dasharray="3 2"') == 1
    assert 'stroke="#d62728" stroke-width="1.5" stroke-dasharray="3 2"/><text' in svg
    assert f'stroke="{COLORS[0]}" stroke-width="1.5"/><text' in svg
    assert display.svg_figure([(np.zeros((0, 2)), {})]) == ""
    assert display.fmt(None) == "—" and display.fmt(np.inf) == "∞"
    assert display.fmt([1.0, 2.5]) == "[1, 2.5]"
