"""The claims table of ``lbnmpc reproduce``: criteria fixed in the code, and a short run
judges nothing."""

import json

import pytest

from lbnmpc.reproduce import reproduce


@pytest.mark.slow
def test_short_run_marks_every_claim_not_evaluated(tmp_path):
    summary = reproduce(tmp_path, steps=5, progress=False)
    claims = summary["claims"]
    assert len(claims) >= 15
    assert all(c["verdict"] == "not evaluated" and c["holds"] is None for c in claims)
    md = (tmp_path / "claims.md").read_text()
    assert md.count("not evaluated") == len(claims)
    assert "| yes |" not in md and "**no**" not in md
    # every row carries a criterion and says which samples it would need
    assert all(c["criterion"] and "needs >=" in c["steps"] for c in claims)
    assert json.loads((tmp_path / "summary.json").read_text())["claims"] == claims
