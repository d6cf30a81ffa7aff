"""Run every benchmark, publish its results file in docs/results/, then refill the tables.

Run: ``python benchmarks/run_all.py [--only bench_design bench_mpc ...]``

Each benchmark runs in its own process with ``--out docs/results/<name>.json`` (the
format of ``benchmarks/summary.py``); then ``examples/update_readme_results.py`` renders
the speed table of ``docs/performance.md`` and the front-page numbers of the README from
those files. Run it on a machine that is otherwise idle: the files record the load average.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: name -> extra arguments of the published run
BENCHMARKS: dict[str, list[str]] = {
    "bench_design": ["--runs", "3"],
    "bench_terminal": [],
    "bench_certify": [],
    "bench_tubes": [],
    "bench_estimator": [],
    "bench_mpc": [],
    "bench_loop": [],
    "bench_scale": ["--targets"],
    "bench_campaign": [],
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), default=None)
    args = ap.parse_args()
    names = args.only or [n for n in BENCHMARKS if (HERE / f"{n}.py").exists()]
    for name in names:
        out = ROOT / "docs" / "results" / f"{name}.json"
        cmd = [sys.executable, str(HERE / f"{name}.py"), *BENCHMARKS[name], "--out", str(out)]
        print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call(cmd, cwd=ROOT)
        print(f"== {name}: exit {rc} after {time.perf_counter() - t0:.0f} s", flush=True)
        if rc != 0:
            return rc
    return subprocess.call([sys.executable, str(ROOT / "examples" / "update_readme_results.py")],
                           cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main())
