"""docs/results/terminal_knobs.json (python examples/terminal_knobs.py) is what the code
computes now: two rows re-designed (the chain's default, the two-link arm with the
smallest parameter box), every row judged by its own criterion."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_example

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def doc():
    return json.loads((ROOT / "docs" / "results" / "terminal_knobs.json").read_text())


@pytest.fixture(scope="module")
def mod():
    return load_example("terminal_knobs")


def test_every_row_follows_its_criterion(doc):
    assert doc["rows"]
    for r in doc["rows"]:
        f = r["first_that_holds"]
        if r["default"].get("holds"):
            assert f is None and r["tries"] == []
            continue
        holding = [t for t in r["tries"] if t.get("holds")]
        assert (f is None) == (not holding), r["design"]
        if f is not None:
            assert {"knob": holding[0]["knob"], "value": holding[0]["value"]} == f
        for t in r["tries"]:
            if t.get("designs") and not t["holds"]:
                assert t["margin"] is None or t["margin"] < 0


@pytest.mark.parametrize("name, knob, value", [
    ("pendulum_chain(3)", None, None),
    ("examples/two_link.toml", "Theta", 0.0),
])
def test_a_row_is_what_a_redesign_gives(doc, mod, name, knob, value):
    case = dict(mod.cases())[name]
    row = next(r for r in doc["rows"] if r["design"] == name)
    old = row["default"] if knob is None else next(
        t for t in row["tries"] if t["knob"] == knob and t["value"] == value)
    new = mod.redesign(case, knob, value)
    assert new["holds"] == old["holds"]
    assert new["margin"] == pytest.approx(old["margin"], rel=1e-6, abs=1e-9)
