"""The docs' solver table is what the benchmark files say (issue 28), and every kept
back-end is fastest somewhere or is the reference."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def test_solver_table_is_generated_from_the_benchmark_files():
    import solver_table

    res = ROOT / "docs" / "results"
    mpc = json.loads((res / "bench_mpc.json").read_text())
    scale = json.loads((res / "bench_scale.json").read_text())
    text = solver_table.render(mpc, scale)
    assert (res / "solver_table.md").read_text() == text
    from lbnmpc.mpc.solvers import SOLVERS

    rows = {line.split("|")[1].strip().strip("`"): line for line in text.splitlines()
            if line.startswith("| `")}
    assert set(SOLVERS) <= set(rows)
    for name in SOLVERS:
        assert "nowhere" not in rows[name], rows[name]
