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


def test_the_published_bench_mpc_rows_are_what_its_summary_makes_of_its_measurements(
        tmp_path):
    # `bench_mpc.py --summary-only` recomputes the rows from the stored measurements
    # (nothing timed, date and machine kept); the published rows are exactly that, so a
    # row's wording cannot drift from the numbers it is made of.
    import bench_mpc

    src = ROOT / "docs" / "results" / "bench_mpc.json"
    copy = tmp_path / "bench_mpc.json"
    copy.write_text(src.read_text())
    bench_mpc.main(["--summary-only", "--out", str(copy)])
    before, after = json.loads(src.read_text()), json.loads(copy.read_text())
    assert after == before
    issue26 = next(r for r in after["summary"] if "(issue 26)" in r["what"]
                   and "LBNMPC" in r["what"])
    for tail in ("p95", "p99", "max", "cold"):  # the row carries its whole tail
        assert tail in issue26["measured"], issue26
