"""The published table of the two tubes (docs/results/tubes.json, written by
examples/tube_table.py) is what the code gives today: its cheapest row re-designed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_tube_table_row_matches_a_fresh_design():
    from conftest import load_example

    mod = load_example("tube_table")
    stored = json.loads((ROOT / "docs" / "results" / "tubes.json").read_text())
    name = "pendulum, q in ±2.5 rad"
    old = next(r for r in stored["rows"] if r["name"] == name)
    case = dict(mod.cases())[name]
    for tube in ("remainder", "contraction", "auto"):
        new = mod.one(name, case, tube)
        assert new["designs"] == old[tube]["designs"], tube
        if new["designs"]:
            assert new["kind"] == old[tube]["kind"], tube
            assert new["binding"] == old[tube]["binding"], tube
            assert new["binding_share"] == pytest.approx(old[tube]["binding_share"],
                                                         rel=1e-6), tube
    assert (ROOT / "docs" / "results" / "tubes.md").read_text() == mod.table(stored["rows"])


def test_the_wide_pendulum_designs_without_the_retry_as_published():
    """Issue 24's criterion, read from the table: the remainder tube needs its retry at
    |q| <= 2.5, the default ("auto") does not."""
    stored = json.loads((ROOT / "docs" / "results" / "tubes.json").read_text())
    rows = {r["name"]: r for r in stored["rows"]}
    wide = rows["pendulum, q in ±2.5 rad"]
    assert wide["auto"]["designs"] and not wide["auto"]["retried"]   # without the retry
    assert wide["remainder"]["retried"]                 # where the remainder tube needs it
