"""lbnmpc.knobs and ``lbnmpc knobs``: the smallest change of one knob that makes Lemma 1's
terminal step hold, measured by re-designs — the same answer as the published table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lbnmpc.cli import main
from lbnmpc.knobs import KNOBS, changed_spec, knob_search
from lbnmpc.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def arm():
    return load_spec(ROOT / "examples" / "two_link.toml")


def test_each_knob_changes_its_own_key(arm):
    th = arm["plant"]["theta_box"]
    s = changed_spec(arm, "N", 2.0)
    assert s["design"]["N"] == 2 * arm["design"]["N"] and s["design"]["verify"] is False
    s = changed_spec(arm, "Theta_width", 0.5)
    lo, hi = s["plant"]["theta_box"]["lower"], s["plant"]["theta_box"]["upper"]
    for j, t0 in enumerate(arm["plant"]["theta_nominal"]):
        assert hi[j] - lo[j] == pytest.approx(0.5 * (th["upper"][j] - th["lower"][j]))
        assert lo[j] <= t0 <= hi[j]
        assert s["plant"]["theta_true"][j] == pytest.approx((lo[j] + hi[j]) / 2)
    assert s["design"]["terminal_set"] == "polytope"
    s = changed_spec(arm, "Theta", 0.0)  # the hull of θ0 and the true θ
    for j, (t0, tt) in enumerate(zip(arm["plant"]["theta_nominal"],
                                     arm["plant"]["theta_true"], strict=True)):
        assert s["plant"]["theta_box"]["lower"][j] == pytest.approx(min(t0, tt))
        assert s["plant"]["theta_box"]["upper"][j] == pytest.approx(max(t0, tt))
    assert changed_spec(arm, "tube", "contraction")["design"]["tube"] == "contraction"
    assert arm["design"]["N"] == load_spec(ROOT / "examples" / "two_link.toml")["design"]["N"]
    with pytest.raises(ValueError, match="knob must be one of"):
        changed_spec(arm, "Q", 2.0)
    with pytest.raises(ValueError, match="knob must be one of"):
        knob_search(arm, ("N", "horizon"))


@pytest.mark.slow
def test_the_search_finds_the_published_change_for_the_arm(arm):
    """The arm: Θ × 0.5 fails, Θ × 0.25 holds — as docs/results/terminal_knobs.json."""
    rows = json.loads((ROOT / "docs" / "results" / "terminal_knobs.json").read_text())["rows"]
    pub = next(r for r in rows if r["design"] == "examples/two_link.toml")
    seen = []
    r = knob_search(arm, ("Theta_width",), on_try=seen.append)
    assert not r.default.holds and r.default.margin < 0
    assert r.first_that_holds is not None and r.first_that_holds.value == 0.25
    assert pub["first_that_holds"] == {"knob": "Theta_width", "value": 0.25}
    assert [t.value for t in r.tries] == [0.5, 0.25] and len(seen) == 3
    assert r.to_text().endswith("smallest change that holds: Θ width × 0.25 around θ0")


def test_cli_on_a_design_that_holds(tmp_path, capsys):
    out = tmp_path / "k.json"
    assert main(["knobs", str(ROOT / "examples" / "cstr.toml"), "--json", str(out)]) == 0
    assert "smallest change that holds: — (holds with the defaults)" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["default"]["holds"] and doc["tries"] == []


def test_cli_exits_1_when_no_change_holds(tmp_path, capsys):
    """The arm with the contraction tube only: no try holds (exit 1), every try listed."""
    out = tmp_path / "k.json"
    assert main(["knobs", str(ROOT / "examples" / "two_link.toml"), "--knobs", "tube",
                 "--json", str(out)]) == 1
    text = capsys.readouterr().out
    assert "tube = contraction: fails, margin -" in text
    assert text.rstrip().endswith("smallest change that holds: none of these")
    assert [t["knob"] for t in json.loads(out.read_text())["tries"]] == ["tube"]


def test_cli_user_errors_are_one_line_before_any_design(tmp_path, capsys):
    spec = ROOT / "examples" / "cstr.toml"
    assert main(["knobs", str(spec), "--knobs", "N,foo"]) == 2
    err = capsys.readouterr().err
    assert "'foo' is not a knob" in err and err.count("\n") == 1
    assert main(["knobs", str(spec), "--json", str(tmp_path)]) == 2  # a folder
    assert capsys.readouterr().err.startswith("error: ")
    assert set(KNOBS) == {"N", "Theta", "tube", "Theta_width"}


def test_a_theta_knob_without_a_parameter_box_is_refused_before_any_design(arm, monkeypatch,
                                                                           tmp_path, capsys):
    import copy

    import lbnmpc.knobs as knobs

    spec = copy.deepcopy(arm)
    del spec["plant"]["theta_box"]
    monkeypatch.setattr(knobs, "redesign", lambda *a, **k: pytest.fail("designed first"))
    with pytest.raises(ValueError, match="need plant.theta_box"):
        knob_search(spec, ("N", "Theta_width"))
    text = (ROOT / "examples" / "two_link.toml").read_text()
    path = tmp_path / "no_box.toml"
    path.write_text("\n".join(ln for ln in text.splitlines()
                              if not ln.startswith("theta_box")) + "\n")
    assert main(["knobs", str(path), "--knobs", "Theta_width"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "theta_box" in err and err.count("\n") == 1


def test_the_user_guide_quotes_the_published_cart_pole_answer():
    """docs/user-guide/offline.md quotes the cart-pole's smallest change: it must be the one
    examples/terminal_knobs.py wrote."""
    rows = json.loads((ROOT / "docs" / "results" / "terminal_knobs.json").read_text())["rows"]
    f = next(r for r in rows if "cart_pole" in r["design"])["first_that_holds"]
    text = (ROOT / "docs" / "user-guide" / "offline.md").read_text()
    assert f["knob"] == "Theta_width"
    assert f'"Θ width × {f["value"]} around θ0"' in " ".join(text.split())
    assert f"to {round(100 * f['value']):d} % of the box" in " ".join(text.split())
