"""examples/feasibility_map.py: the ``--quick`` map writes every cell and the figure."""

import importlib.util
import json
from pathlib import Path

import pytest

#: Run by .ci/run in its second step; the README's test command skips them.
pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "feasibility_map.py"

FIELDS = {"Ts", "N", "scenario", "status", "alpha", "steps", "simulated_s",
          "horizon_length_s", "error", "failure"}
RUN_FIELDS = {"first_hard_feasible_step", "first_hard_feasible_time_s",
              "hard_feasible_from_start", "never", "violated", "state_violations",
              "input_violations", "max_slack", "slack_at_start", "slack_at_end", "solver",
              "start_reach"}


@pytest.fixture(scope="module")
def quick_map(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("feasibility_map", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path_factory.mktemp("feasibility_map")
    js, png = out / "map.json", out / "map.png"
    doc = mod.main(["--quick", "--json", str(js), "--figure", str(png)])
    return mod, doc, js, png


def test_quick_map_writes_every_cell_with_its_fields(quick_map):
    mod, doc, js, png = quick_map
    data = json.loads(js.read_text())
    assert data == json.loads(json.dumps(doc))
    assert data["settings"]["quick"] is True
    assert set(data["criteria"]) >= {"first_hard_feasible_step", "never", "violated",
                                     "design_fails"}
    cells = data["cells"]
    grid = {(c["Ts"], c["N"], c["scenario"]) for c in cells}
    assert grid == {(t, n, s) for t in mod.QUICK_TS for n in mod.QUICK_N
                    for s in mod.SCENARIOS}
    assert len(cells) == len(grid)
    for c in cells:
        assert FIELDS <= set(c), c
        assert c["status"] in ("ok", "design fails")
        if c["status"] == "ok":
            assert RUN_FIELDS <= set(c), c
            assert c["alpha"] > 0 and c["error"] is None
            k = c["first_hard_feasible_step"]
            assert c["never"] == (k is None)
            if k is not None:
                assert 0 <= k < c["steps"]
                assert c["first_hard_feasible_time_s"] == pytest.approx(k * c["Ts"])
        else:
            assert c["alpha"] is None and c["error"]
    # The quick grid holds the paper's cell (a design, hard-infeasible at the start, kept
    # in X and U by the soft terminal constraint) and a design that fails.
    paper = [c for c in cells if (c["Ts"], c["N"]) == mod.PAPER_CELL]
    assert paper and all(c["status"] == "ok" and not c["hard_feasible_from_start"]
                         and not c["violated"] for c in paper)
    assert any(c["status"] == "design fails" for c in cells)


def test_quick_map_writes_the_figure(quick_map):
    _, _, _, png = quick_map
    assert png.exists() and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
