"""The one results-file format every benchmark writes, so published numbers are generated.

Each benchmark's ``main`` ends with :func:`write`: a JSON file with the benchmark's own
details plus ``summary``, a list of rows ``{what, measured, target, holds}`` in words a
reader can check, the ``command`` that measured them and the machine they were measured
on. ``python examples/update_readme_results.py`` renders the rows of every
``docs/results/bench_*.json`` into the speed table of ``docs/performance.md`` and the
README, and ``tests/test_readme.py`` fails when a table differs from its files.

To refresh the published files: ``python benchmarks/run_all.py`` (all benchmarks, each
with ``--out docs/results/bench_<name>.json``, then the tables).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

#: Where the published results live (the default --out stays in the ignored results/).
PUBLISHED = ROOT / "docs" / "results"


def default_out(name: str) -> str:
    """The default ``--out`` of benchmark ``name``: ``results/<name>.json`` (not tracked)."""
    return str(ROOT / "results" / f"{name}.json")


def machine() -> dict[str, Any]:
    """Where and when the numbers were measured (the load shows how shared the cores were)."""
    import casadi
    import numpy

    return {"date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": numpy.__version__,
            "casadi": casadi.__version__, "loadavg": list(os.getloadavg())}


def row(what: str, measured: str, target: str = "—", holds: bool | None = None
        ) -> dict[str, Any]:
    """One row of the speed table; ``holds`` is None when the row has no target."""
    return {"what": what, "measured": measured, "target": target,
            "holds": None if holds is None else bool(holds)}


def write(out: str | os.PathLike, benchmark: str, rows: list[dict[str, Any]],
          details: dict[str, Any] | None = None, argv: list[str] | None = None) -> Path:
    """Write the results file of ``benchmark`` (atomically) and return its path."""
    argv = sys.argv[1:] if argv is None else argv
    # the command a reader runs to measure the rows again (without where it was saved)
    cleaned, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--out":
            skip = True
            continue
        if a.startswith("--out="):
            continue
        cleaned.append(a)
    command = " ".join(["python", f"benchmarks/{benchmark}.py", *cleaned])
    details = dict(details or {})
    # a benchmark's own machine record (e.g. the load at its start) is kept, completed
    own = details.pop("machine", None)
    data = {**details, "benchmark": benchmark, "command": command,
            "machine": {**(own if isinstance(own, dict) else {}), **machine()},
            "summary": rows}
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=str) + "\n")
    tmp.replace(path)
    print(f"(results written to {path})", file=sys.stderr)
    return path


def ms(seconds: float) -> str:
    """``seconds`` in ms with three significant digits."""
    return f"{1e3 * seconds:.3g} ms"


def secs(seconds: float) -> str:
    """``seconds`` with three significant digits."""
    return f"{seconds:.3g} s"
