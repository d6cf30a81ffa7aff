"""Robustness campaigns: determinism across backends and workers, resume, report files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from lbnmpc.campaign import CampaignResult, campaign, extra_disturbance_box
from lbnmpc.design import design
from lbnmpc.plants import two_link_manipulator

#: Run by .ci/run in its second step; the README's test command skips them.
pytestmark = pytest.mark.slow

STEPS = 40
RUNS = 4


def make_design():
    p = two_link_manipulator()
    return design(p, 3000 * np.eye(4), np.eye(2), 7, tau=30,
                  W_region_x=([-np.pi / 2] * 2 + [-0.5] * 2, [np.pi / 2] * 2 + [0.5] * 2),
                  verify=False)


@pytest.fixture(scope="module")
def dsg():
    return make_design()


@pytest.fixture(scope="module")
def reference_result(dsg):
    return campaign(dsg, RUNS, seed=3, n_steps=STEPS, backend="sequential", progress=False)


def test_records_and_premises(reference_result, dsg):
    r = reference_result
    assert [rec["index"] for rec in r.records] == list(range(RUNS))
    box = dsg.plant.theta_box
    for rec in r.records:
        assert box.contains(np.array(rec["theta_true"]), tol=0)
        assert rec["steps"] == STEPS
        # Drawn as intended: the realized model error stays in W, the states in the region.
        assert rec["model_error_outside_W"] == 0 and rec["premises_held"]
        assert 0 < rec["w_utilization"] <= 1
        assert rec["state_violations"] == 0 and rec["input_violations"] == 0
    assert r.summary["n_runs"] == RUNS and r.summary["n_computed"] == RUNS
    assert r.worst is not None and r.worst["index"] == r.summary["worst_state_run"]
    assert r.worst["x"].shape == (STEPS + 1, 4)
    # Distinct runs draw distinct θ.
    assert len({tuple(rec["theta_true"]) for rec in r.records}) == RUNS


def test_disturbance_box_fits_in_W(dsg):
    D = extra_disturbance_box(dsg)
    raw_lb = np.asarray(dsg.diagnostics["W"]["raw_lb"])
    raw_ub = np.asarray(dsg.diagnostics["W"]["raw_ub"])
    assert np.all(raw_lb + D.lb >= dsg.W.lb - 1e-15)
    assert np.all(raw_ub + D.ub <= dsg.W.ub + 1e-15)
    # Room is left on the velocity rows (the position rows of W are flat at 0).
    assert np.all(D.ub[2:] > 0) and np.all(D.lb[2:] < 0)


def test_same_result_with_two_workers(reference_result, dsg):
    pytest.importorskip("joblib")
    r2 = campaign(dsg, RUNS, seed=3, n_steps=STEPS, backend="loky", n_jobs=2, progress=False)
    assert r2.outcomes() == reference_result.outcomes()
    # The runs were computed in worker processes, not in this one.
    assert os.getpid() not in {rec["timing"]["pid"] for rec in r2.records}


def test_same_result_on_dask_local_cluster(reference_result, dsg, tmp_path):
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client, LocalCluster

    path = dsg.save(tmp_path / "d.lbn")  # a file path is shipped to the cluster as a dict
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        r3 = campaign(path, RUNS, seed=3, n_steps=STEPS, backend="dask", scheduler=client,
                      progress=False)
        # The same client again, with the same design (the scattered copy is per call).
        r4 = campaign(dsg, 2, seed=3, n_steps=STEPS, scheduler=client, progress=False)
    assert r3.outcomes() == reference_result.outcomes()
    assert r4.outcomes() == reference_result.outcomes()[:2]


def test_design_dict_and_path_give_same_result(reference_result, dsg, tmp_path):
    path = dsg.save(tmp_path / "d.lbn")
    r = campaign(str(path), 2, seed=3, n_steps=STEPS, backend="sequential", progress=False)
    assert r.outcomes() == reference_result.outcomes()[:2]
    r = campaign(dsg.to_dict(), 1, seed=3, n_steps=STEPS, backend="sequential",
                 progress=False)
    assert r.outcomes() == reference_result.outcomes()[:1]


def test_resume_computes_only_missing_runs(reference_result, dsg, tmp_path):
    out = tmp_path / "camp"
    a = campaign(dsg, 2, seed=3, n_steps=STEPS, backend="sequential", out_dir=out,
                 progress=False)
    assert a.summary["n_computed"] == 2
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 2
    # A kill during a write leaves a cut line: it is ignored and recomputed nowhere.
    with open(out / "runs.jsonl", "a") as fh:
        fh.write('{"index": 3, "trunc')
    b = campaign(dsg, RUNS, seed=3, n_steps=STEPS, backend="sequential", out_dir=out,
                 progress=False)
    assert b.summary["n_resumed"] == 2 and b.summary["n_computed"] == 2
    assert {rec["timing"]["pid"] for rec in b.records[:2]} == \
        {rec["timing"]["pid"] for rec in a.records}
    assert b.records[:2] == a.records  # untouched, timing included
    assert b.outcomes() == reference_result.outcomes()
    # Everything done: nothing recomputed.
    c = campaign(dsg, RUNS, seed=3, n_steps=STEPS, backend="sequential", out_dir=out,
                 progress=False)
    assert c.summary["n_computed"] == 0 and c.records == b.records
    # Report files.
    for name in ("summary.md", "summary.json", "runs.jsonl", "hist_cost.png",
                 "hist_margins.png", "worst_trajectory.png", "worst_trajectory.npz",
                 "campaign.json"):
        assert (out / name).exists(), name
    runs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert [x["index"] for x in runs] == list(range(RUNS))
    s = json.loads((out / "summary.json").read_text())
    assert s["summary"]["n_runs"] == RUNS
    loaded = CampaignResult.load(out)
    assert loaded.outcomes() == b.outcomes()
    assert "state violations" in loaded.to_markdown()


def test_killed_campaign_resumes(reference_result, dsg, tmp_path):
    """SIGKILL a campaign process after its first run is written, then resume it."""
    path = dsg.save(tmp_path / "d.lbn")
    out = tmp_path / "camp"
    script = (f"from lbnmpc.campaign import campaign\n"
              f"campaign({str(path)!r}, {RUNS}, seed=3, n_steps={STEPS}, "
              f"backend='sequential', out_dir={str(out)!r}, progress=False)\n")
    proc = subprocess.Popen([sys.executable, "-c", script])
    runs = out / "runs.jsonl"
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 60 and proc.poll() is None:
            if runs.exists() and runs.read_text().count("\n") >= 1:
                break
            time.sleep(0.01)
    finally:
        proc.kill()
        proc.wait()
    n_written = len([x for x in runs.read_text().splitlines() if x.strip()])
    assert 1 <= n_written < RUNS  # killed mid-campaign
    # A design recomputed from scratch (other wall times inside) is the same campaign.
    r = campaign(make_design(), RUNS, seed=3, n_steps=STEPS, backend="sequential",
                 out_dir=out, progress=False)
    assert r.summary["n_resumed"] == n_written
    assert r.summary["n_computed"] == RUNS - n_written
    assert r.outcomes() == reference_result.outcomes()


def test_resume_refuses_a_different_campaign(dsg, tmp_path):
    out = tmp_path / "camp"
    campaign(dsg, 1, seed=3, n_steps=STEPS, backend="sequential", out_dir=out, progress=False)
    with pytest.raises(ValueError, match="different campaign"):
        campaign(dsg, 1, seed=4, n_steps=STEPS, backend="sequential", out_dir=out,
                 progress=False)
    with pytest.raises(ValueError, match="different campaign"):
        campaign(dsg, 1, seed=3, n_steps=STEPS, variant="ampc", backend="sequential",
                 out_dir=out, progress=False)


def test_argument_errors(dsg):
    with pytest.raises(ValueError, match="variant"):
        campaign(dsg, 1, variant="lqr", progress=False)
    with pytest.raises(ValueError, match="backend"):
        campaign(dsg, 1, backend="ray", progress=False)
    with pytest.raises(ValueError, match="scheduler"):
        campaign(dsg, 1, backend="loky", scheduler="tcp://127.0.0.1:1", progress=False)
    with pytest.raises(ValueError, match="scenario"):
        campaign(dsg, 1, scenario="circle", progress=False)
    with pytest.raises(TypeError, match="design"):
        campaign(42, 1, progress=False)
