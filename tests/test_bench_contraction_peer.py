"""The published lbnmpc-vs-ampyc contraction-tube comparison
(``benchmarks/bench_contraction_peer.py``): its results file has the fields the script
writes, its verdicts follow from its numbers, and lbnmpc's numbers in it are what lbnmpc
computes now (drift: re-run the benchmark when this fails). The ampyc part is skipped when
ampyc (the ``bench`` extra) is not installed."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "bench_contraction_peer.json"
RTOL = 1e-6


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location(
        "bench_contraction_peer", ROOT / "benchmarks" / "bench_contraction_peer.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod         # its dataclass looks its module up there
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop(spec.name, None)


@pytest.fixture(scope="module")
def data():
    return json.loads(RESULTS.read_text())


def close(a, b, rtol=RTOL) -> bool:
    return abs(a - b) <= rtol * max(abs(a), abs(b), 1e-300)


def test_results_file_has_the_fields(bench, data):
    for key in ("benchmark", "command", "summary", "setup", "plants", "criteria", "machine"):
        assert key in data, key
    assert data["benchmark"] == "bench_contraction_peer"
    assert data["command"].startswith("python benchmarks/bench_contraction_peer.py")
    assert data["setup"]["N"] == bench.N and data["setup"]["reps"] >= 5
    for key in ("date_utc", "cpus", "platform", "python", "numpy", "cvxpy", "ampyc", "git"):
        assert key in data["machine"], key
    assert set(data["plants"]) == set(bench.PLANTS)
    for r in data["plants"].values():
        assert {"problem", "lbnmpc", "ampyc", "timing"} <= set(r)
        for rec in (r["lbnmpc"], r["ampyc"]["best"]["own"], r["ampyc"]["best_sN"]["s_N"]):
            assert {"rho", "wbar", "radius_N", "bounds", "binding", "share"} <= set(rec)
            assert len(rec["bounds"]) == 6
            assert max(b["share"] for b in rec["bounds"]) == rec["share"]
        for key in ("lbnmpc", "lbnmpc_hull_given", "ampyc_one_rho", "ampyc_sweep"):
            t = r["timing"][key]
            assert t["n"] == data["setup"]["reps"] == len(t["all_s"])
            assert t["min_s"] <= t["median_s"] <= t["p95_s"] <= t["max_s"]
        assert {"lbnmpc", "ampyc_one_rho"} <= set(r["timing"]["cold"])
    ids = {(v["id"], v["plant"]) for v in data["criteria"]}
    assert ids == {(c, p) for c in bench.CRITERIA for p in bench.PLANTS}
    assert (RESULTS.with_suffix(".md")).read_text() == bench.markdown(data)


def test_verdicts_follow_from_the_numbers(bench, data):
    assert bench.verdicts(data) == data["criteria"]


@pytest.mark.parametrize("name", ["pendulum", "segway"])
def test_lbnmpc_numbers_are_what_lbnmpc_computes_now(bench, data, name):
    stored = data["plants"][name]
    c = bench.case(name)
    np.testing.assert_allclose([c.W.lb, c.W.ub], stored["problem"]["W"], rtol=RTOL, atol=0)
    hull = bench.jacobian_hull(c.plant, c.X, c.U)
    np.testing.assert_allclose(hull.A, stored["problem"]["hull"]["A"], rtol=RTOL, atol=1e-12)
    fresh = bench.lbnmpc_record(c)
    old = stored["lbnmpc"]
    for key in ("rho", "wbar", "radius_N", "share", "rho_lmi"):
        assert close(fresh[key], old[key]), (key, fresh[key], old[key])
    assert fresh["binding"] == old["binding"]
    for a, b in zip(fresh["bounds"], old["bounds"], strict=True):
        assert a["bound"] == b["bound"]
        for key in ("coef", "room", "tightening", "share"):
            assert close(a[key], b[key]), (a["bound"], key, a[key], b[key])


def test_ampyc_numbers_reproduce(bench, data):
    pytest.importorskip("ampyc")
    am = bench.import_ampyc()
    for name in bench.PLANTS:
        stored = data["plants"][name]["ampyc"]["best"]
        c = bench.case(name)
        hull = bench.jacobian_hull(c.plant, c.X, c.U)
        ctrl = bench.ampyc_controller(am, c, hull)
        rec = bench.ampyc_records(c, hull, [(stored["rho"], bench.ampyc_solve(ctrl,
                                                                              stored["rho"]))])
        own = rec["best"]["own"]
        # an interior-point solution: reproducible on one machine, to the solver's
        # tolerance elsewhere
        assert close(own["share"], stored["own"]["share"], 1e-4), name
        assert close(own["wbar"], stored["own"]["wbar"], 1e-4), name
        # ampyc sees W's vertices (G times X's vertices)
        seen = {tuple(v) for v in np.round((c.G @ ctrl.sys.X.V.T).T, 12)}
        corners = {tuple(v) for v in np.round(np.array(np.meshgrid(
            *zip(c.W.lb, c.W.ub, strict=True), indexing="ij")).reshape(c.plant.nx, -1).T, 12)}
        assert seen == corners, name
