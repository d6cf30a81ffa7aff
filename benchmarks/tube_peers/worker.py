"""Run one peer for one N in this process and print ``RESULT {json}`` as the last line.

Started by ``benchmarks/bench_tubes.py`` in a fresh subprocess whose time and address
space the parent limits; it can also be run by hand::

    python benchmarks/tube_peers/worker.py --peer zonoopt --variant pontry \\
        --problem results/bench_tubes_problem.json --N 10

``--probe`` only imports the peer and prints its version. Timing: the whole pipeline
(building the library's sets from the problem arrays, C_1..C_N, X ⊖ C_N and reading
its offsets) is timed per run; the first run is repeated while it is cheap, and the
median is over the repeats after the first (warm-up) when there are at least three.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

PEERS = {
    "ours": "tube_peers.peer_ours",
    "zonoopt": "tube_peers.peer_zonoopt",
    "polytope": "tube_peers.peer_polytope",
    "pytope": "tube_peers.peer_pytope",
    "pycddlib": "tube_peers.peer_cdd",
}


def _emit(obj: dict) -> None:
    print("RESULT " + json.dumps(obj, default=float), flush=True)


def _summary(times, phases, outs) -> dict:
    skip = 1 if len(times) >= 3 else 0
    body, ph = times[skip:], phases[skip:]
    core = [t - p.get("setup", 0.0) for t, p in zip(body, ph, strict=True)]
    names = dict.fromkeys(k for p in ph for k in p)
    out = dict(outs[-1])
    out["phases"] = {k: statistics.median(p.get(k, 0.0) for p in ph) for k in names}
    if "offsets" in out:  # every distinct answer (some peers are not deterministic)
        out["offsets_all"] = [list(r) for r in dict.fromkeys(tuple(o["offsets"])
                                                              for o in outs)]
    out["time"] = {"median": statistics.median(body), "min": min(body), "first": times[0],
                   "core_median": statistics.median(core), "runs": len(times)}
    return out


def _timed(fn, budget: float, max_reps: int, min_total: float, emit) -> None:
    """Run ``fn`` once, then again while cheap: until ``max_reps`` runs, or at least 5
    runs and ``min_total`` seconds spent, or the next run might pass ``budget / 2``.
    After every run ``emit`` gets the summary so far (so a later repeat that hits the
    parent's time limit loses nothing): the last output, with ``phases`` replaced by
    per-phase medians, and the timing; ``core`` is the time without the ``setup`` phase
    (building the library's objects from the problem arrays). The median is over the
    runs after the first (warm-up) when there are at least three."""
    times, phases, outs = [], [], []
    t_start = time.perf_counter()
    while True:
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        phases.append(out.get("phases", {}))
        outs.append(out)
        spent = time.perf_counter() - t_start
        final = (len(times) >= max_reps or (len(times) >= 5 and spent >= min_total)
                 or spent + times[-1] > 0.5 * budget)
        if final or times[-1] > 0.05:
            emit(_summary(times, phases, outs) | {"final": final})
        if final:
            return


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer", required=True, choices=sorted(PEERS))
    ap.add_argument("--variant", default=None)
    ap.add_argument("--problem")
    ap.add_argument("--N", type=int, default=5)
    ap.add_argument("--budget", type=float, default=60.0, help="seconds the parent allows")
    ap.add_argument("--max-reps", type=int, default=301)
    ap.add_argument("--min-total", type=float, default=1.0)
    ap.add_argument("--probe", action="store_true", help="import the peer, print its version")
    ap.add_argument("--mrpi-eps", type=float, default=None,
                    help="(ours only) time mrpi_outer(A_K, W, eps) instead")
    a = ap.parse_args(argv)
    last_ok: list[dict] = []
    try:
        mod = importlib.import_module(PEERS[a.peer])
        mod.import_lib()
        ver = mod.version()
        if a.probe:
            _emit({"status": "ok", "version": ver, "variants": mod.VARIANTS})
            return 0
        from tube_peers.common import load_problem

        prob = load_problem(a.problem)
        def emit(summary: dict) -> None:
            last_ok[:] = [{"status": "ok", "version": ver, **summary}]
            _emit(last_ok[0])

        if a.mrpi_eps is not None:
            _timed(lambda: mod.run_mrpi(prob, a.mrpi_eps), a.budget, 51, a.min_total, emit)
        else:
            _timed(lambda: mod.run(prob, a.N, a.variant), a.budget, a.max_reps, a.min_total,
                   emit)
    except BaseException as e:  # report, never hang: the parent reads the last line
        if isinstance(e, MemoryError):
            err = {"status": "memory", "error": "MemoryError (address-space limit)"}
        else:
            err = {"status": "error", "error": f"{type(e).__name__}: {e}"[:500],
                   "traceback": traceback.format_exc(limit=6)}
        if last_ok:  # a repeat failed: keep the runs that finished, say what happened
            _emit(last_ok[0] | {"note": f"a later repeat failed: {err['error']}"})
        else:
            _emit(err)
    return 0


if __name__ == "__main__":
    sys.exit(main())
