"""Sets in specs: one unambiguous form, ``{ lower = [...], upper = [...] }``.

The shipped manipulator specs once wrote ``theta_box = [[0.3, 1.2], [1.5, 2.6]]`` meaning
per-parameter intervals, and the parser read it as ``[lower, upper]``: Θ became
[0.3, 1.5] × [1.2, 2.6] instead of the README's and the library's [0.3, 1.2] × [1.5, 2.6].
These tests pin the shipped Θ to the library default and to the README, and check that
the list form (and malformed sets) are refused with the key path.
"""

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from lbnmpc.cli import main
from lbnmpc.plants import chen_allgower, two_link_manipulator
from lbnmpc.spec import (
    SpecError,
    default_spec_path,
    load_spec,
    parse_spec,
    plant_components,
    plant_from_spec,
)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "two_link.toml"
SHIPPED = [EXAMPLE, default_spec_path()]
AMBIGUOUS = ("write sets as { lower = [...], upper = [...] } (a list [[a, b], [c, d]] is "
             "ambiguous: per-parameter intervals or lower/upper vectors?)")
THETA_LINE = re.compile(r"^theta_box = .*$", flags=re.M)
ARM = two_link_manipulator()
X_NAMES = re.escape(", ".join(ARM.state_names))
U_NAMES = [re.escape(n) for n in ARM.input_names]


def _with_theta_box(text: str, value: str) -> str:
    """The spec ``text`` with its ``theta_box`` line replaced by ``theta_box = value``."""
    out, n = THETA_LINE.subn(f"theta_box = {value}", text)
    assert n == 1, "the spec must have exactly one theta_box line"
    return out


def _spec(theta_box: str | None = None, design: str = "") -> dict:
    """A small manipulator spec dictionary, as read from TOML."""
    tb = "" if theta_box is None else f"theta_box = {theta_box}\n"
    return tomllib.loads(f'[plant]\nname = "two_link_manipulator"\n{tb}'
                         f"[design]\nN = 7\n{design}")


def _intervals(box) -> list[tuple[float, float]]:
    return [(float(lo), float(hi)) for lo, hi in zip(box.lb, box.ub, strict=True)]


@pytest.mark.parametrize("path", SHIPPED, ids=["examples", "builtin"])
def test_shipped_theta_is_the_manipulator_default(path):
    default = two_link_manipulator().theta_box
    spec = load_spec(path)
    assert spec["plant"]["theta_box"] == {"lower": list(default.lb), "upper": list(default.ub)}
    built = plant_from_spec(spec).theta_box
    np.testing.assert_array_equal(built.lb, default.lb)
    np.testing.assert_array_equal(built.ub, default.ub)
    # The intended Θ, per parameter: p5 in [0.3, 1.2], p7 in [1.5, 2.6].
    assert dict(zip(plant_from_spec(spec).theta_names, _intervals(built), strict=True)) == {
        "p5": (0.3, 1.2), "p7": (1.5, 2.6)}


def test_shipped_specs_are_identical():
    assert default_spec_path().read_text() == EXAMPLE.read_text()


def _readme_thetas(text: str) -> list[list[tuple[float, float]]]:
    """Every ``Θ = [a, b] × [c, d]`` the README names (the manipulator's Θ is 2-D)."""
    interval = r"\[\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*\]"
    found = []
    for m in re.finditer(rf"Θ\s*=\s*({interval}(?:\s*×\s*{interval})+)", text):
        pairs = re.findall(interval, m.group(1))
        found.append([(float(a), float(b)) for a, b in pairs])
    return found


def test_readme_states_the_spec_theta():
    spec_theta = _intervals(plant_from_spec(load_spec(EXAMPLE)).theta_box)
    named = _readme_thetas((ROOT / "README.md").read_text())
    assert named, "the README names no Θ = [a, b] × [c, d]"
    for theta in named:
        assert theta == spec_theta, f"README's Θ {theta} is not the spec's {spec_theta}"
    # Per-parameter statements (p5 ∈ [a, b]) must agree too, wherever the README has one.
    for name, (lo, hi) in zip(("p5", "p7"), spec_theta, strict=True):
        for a, b in re.findall(rf"{name}\s*∈\s*\[([-+0-9.eE]+),\s*([-+0-9.eE]+)\]",
                               (ROOT / "README.md").read_text()):
            assert (float(a), float(b)) == (lo, hi)


def test_readme_theta_finder_sees_a_wrong_theta():
    # The README check is not vacuous: the finder reads both factors, in order.
    assert _readme_thetas("θ uniformly in Θ = [0.3, 1.5] × [1.2, 2.6], the") == [
        [(0.3, 1.5), (1.2, 2.6)]]


def test_old_list_form_through_the_cli(tmp_path, capsys):
    spec = tmp_path / "old.toml"
    spec.write_text(_with_theta_box(EXAMPLE.read_text(), "[[0.3, 1.2], [1.5, 2.6]]"))
    out = tmp_path / "d.lbn"
    assert main(["design", str(spec), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"plant.theta_box: {AMBIGUOUS}" in err
    assert "theta_box = { lower = [p5_min, p7_min], upper = [p5_max, p7_max] }" in err
    assert not out.exists()


def test_old_list_form_through_load_and_parse(tmp_path):
    text = _with_theta_box(EXAMPLE.read_text(), "[[0.3, 1.2], [1.5, 2.6]]")
    spec = tmp_path / "old.toml"
    spec.write_text(text)
    with pytest.raises(SpecError) as exc:
        load_spec(spec)
    assert str(exc.value).startswith(f"plant.theta_box: {AMBIGUOUS}")
    with pytest.raises(SpecError) as exc:
        parse_spec(tomllib.loads(text))
    assert str(exc.value).startswith(f"plant.theta_box: {AMBIGUOUS}")


@pytest.mark.parametrize("plant, key, value", [
    ("chen_allgower", "plant.theta_box", "[0.4, 0.6]"),
    ("two_link_manipulator", "design.W_region_x", "[[-1, -1, -1, -1], [1, 1, 1, 1]]"),
    ("two_link_manipulator", "design.W_region_u", "[[-1, 1], [-1, 1]]"),
])
def test_every_set_refuses_the_list_form(plant, key, value):
    table, name = key.split(".")
    text = (f'[plant]\nname = "{plant}"\n' + (f"{name} = {value}\n" if table == "plant" else "")
            + "[design]\nN = 7\n" + (f"{name} = {value}\n" if table == "design" else ""))
    with pytest.raises(SpecError) as exc:
        parse_spec(tomllib.loads(text))
    assert str(exc.value).startswith(f"{key}: {AMBIGUOUS}")


@pytest.mark.parametrize("theta_box, design, match", [
    ("{ lower = [1.2, 1.5], upper = [0.3, 2.6] }", "",
     r"^plant\.theta_box: lower > upper in component 0 \(p5\): lower\[0\] = 1\.2 > "
     r"upper\[0\] = 0\.3$"),
    ("{ lower = [0.3, 2.6], upper = [1.2, 1.5] }", "",
     r"^plant\.theta_box: lower > upper in component 1 \(p7\)"),
    (None, "W_region_u = { lower = [-1, 2], upper = [1, 1] }",
     rf"^design\.W_region_u: lower > upper in component 1 \({U_NAMES[1]}\)"),
])
def test_lower_above_upper_is_refused(theta_box, design, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(_spec(theta_box, design))


def test_lower_above_upper_through_the_cli(tmp_path, capsys):
    spec = tmp_path / "swapped.toml"
    spec.write_text(_with_theta_box(EXAMPLE.read_text(),
                                    "{ lower = [1.2, 2.6], upper = [0.3, 1.5] }"))
    assert main(["design", str(spec), "-o", str(tmp_path / "d.lbn"), "--quiet"]) == 2
    assert "plant.theta_box: lower > upper in component 0 (p5)" in capsys.readouterr().err


@pytest.mark.parametrize("theta_box, design, match", [
    ("{ lower = [0.3], upper = [1.2] }", "",
     r"^plant\.theta_box\.lower: needs 2 entries \(one per component p5, p7\), got 1$"),
    ("{ lower = [0.3, 1.5], upper = [1.2, 2.6, 3.0] }", "",
     r"^plant\.theta_box\.upper: needs 2 entries"),
    (None, "W_region_x = { lower = [-1, -1, -1], upper = [1, 1, 1] }",
     rf"^design\.W_region_x\.lower: needs 4 entries \(one per component {X_NAMES}\)"),
    (None, "W_region_u = { lower = [-1], upper = [1] }", r"^design\.W_region_u\.lower: needs 2"),
])
def test_wrong_length_is_refused(theta_box, design, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(_spec(theta_box, design))


@pytest.mark.parametrize("theta_box, match", [
    ("{ lower = [nan, 1.5], upper = [1.2, 2.6] }",
     r"^plant\.theta_box\.lower\[0\] \(p5\): must be finite"),
    ("{ lower = [0.3, 1.5], upper = [1.2, inf] }",
     r"^plant\.theta_box\.upper\[1\] \(p7\): must be finite"),
    ("{ lower = [0.3, 1.5] }", r"^plant\.theta_box: needs both lower and upper \(missing upper\)"),
    ("{ lower = [0.3, 1.5], upper = [1.2, 2.6], mid = [0.6, 1.8] }",
     r"^plant\.theta_box\.mid: unknown key"),
    ('{ lower = ["a", 1.5], upper = [1.2, 2.6] }',
     r"^plant\.theta_box\.lower: must be a list of numbers"),
    ("0.5", r"^plant\.theta_box: write sets as theta_box = \{ lower = \[p5_min"),
])
def test_malformed_sets_are_refused(theta_box, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(_spec(theta_box))


def test_a_one_dimensional_set_is_written_the_same_way():
    spec = parse_spec(tomllib.loads('[plant]\nname = "chen_allgower"\n'
                                    "theta_box = { lower = [0.45], upper = [0.55] }\n"
                                    "[design]\nN = 10\n"))
    box = plant_from_spec(spec).theta_box
    assert _intervals(box) == [(0.45, 0.55)]
    with pytest.raises(SpecError, match=r"^plant\.theta_box\.lower: needs 1 entries"):
        parse_spec(tomllib.loads('[plant]\nname = "chen_allgower"\n'
                                 "theta_box = { lower = [0.4, 0.5], upper = [0.6, 0.6] }\n"
                                 "[design]\nN = 10\n"))


@pytest.mark.parametrize("key", ["position_limit", "velocity_limit", "torque_limit"])
@pytest.mark.parametrize("value", ["-1.0", "0.0", "inf", "nan"])
def test_plant_limits_must_be_finite_and_positive(key, value):
    data = tomllib.loads(f'[plant]\nname = "two_link_manipulator"\n{key} = {value}\n'
                         "[design]\nN = 7\n")
    with pytest.raises(SpecError, match=rf"^plant\.{key}: must be finite and > 0"):
        parse_spec(data)


@pytest.mark.parametrize("name, factory", [("two_link_manipulator", two_link_manipulator),
                                           ("chen_allgower", chen_allgower)])
def test_component_names_match_the_plants(name, factory):
    # The parser checks set lengths against these before building the plant.
    plant = factory()
    assert plant_components(name) == {"theta": tuple(plant.theta_names),
                                      "x": tuple(plant.state_names),
                                      "u": tuple(plant.input_names)}
