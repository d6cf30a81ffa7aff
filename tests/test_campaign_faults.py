"""Campaign faults: bad options, the folder lock, Ctrl-C, failing runs, dead workers, full disk.

Short regulation runs of a pendulum design; each fault is injected through
``theta_sampler`` (which knows its run from the SeedSequence's spawn key) or by replacing
the ``runs.jsonl`` writer, and every faulty campaign is resumed to the records of an
uninterrupted one.
"""

from __future__ import annotations

import errno
import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import lbnmpc.campaign.store as campaign_store
from lbnmpc.campaign import (
    BackendUnavailableError,
    CampaignInterrupted,
    CampaignLockedError,
    CampaignResult,
    CampaignWriteError,
    FailedRunsWarning,
    StaleLockWarning,
    campaign,
    uniform_theta,
)
from lbnmpc.design import design
from lbnmpc.plants import pendulum

#: Run by .ci/run in its second step; the README's test command skips them.
pytestmark = pytest.mark.slow

RUNS = 6
BASE = dict(seed=5, n_steps=10, scenario="regulation", backend="sequential", progress=False)

#: What ``flaky_sampler`` does: raise ``exc`` in the runs of ``runs`` (``once``: only the
#: first time), block run ``block`` until ``release`` is set.
FAULT: dict = {}


def _run_index(rng: np.random.Generator) -> int:
    return int(rng.bit_generator.seed_seq.spawn_key[-1])


def flaky_sampler(rng, plant):
    """``uniform_theta`` (same draws), with the faults of ``FAULT`` injected."""
    i = _run_index(rng)
    if i in FAULT.get("runs", ()):
        if FAULT.get("once"):
            FAULT["runs"] = set(FAULT["runs"]) - {i}
        raise FAULT["exc"](f"injected failure in run {i}")
    if i == FAULT.get("block"):
        FAULT["started"].set()
        assert FAULT["release"].wait(60)
    return uniform_theta(rng, plant)


def exit_sampler(rng, plant):
    """Kills its worker process in run 2 (only in a worker, not in the calling process)."""
    if _run_index(rng) == 2 and multiprocessing.parent_process() is not None:
        os._exit(1)
    return uniform_theta(rng, plant)


@pytest.fixture(autouse=True)
def _no_fault():
    FAULT.clear()
    yield
    FAULT.clear()


@pytest.fixture(scope="module")
def pend_design():
    return design(pendulum(), np.eye(2), 0.1, 10, W_region_x=([-1.5, -3.0], [1.5, 3.0]),
                  R_tube=1.0, verify=False)


@pytest.fixture(scope="module")
def reference(pend_design):
    """The uninterrupted campaign every faulty one must end up equal to."""
    return campaign(pend_design, RUNS, **BASE).outcomes()


def _valid_lines(out):
    recs = []
    for line in (out / "runs.jsonl").read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return recs


def _open_files(path):
    fds = "/proc/self/fd"
    if not os.path.isdir(fds):
        return []
    out = []
    for fd in os.listdir(fds):
        try:
            if os.readlink(os.path.join(fds, fd)) == str(path):
                out.append(fd)
        except OSError:
            pass
    return out


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize("kwargs, match", [
    ({"x0_spread": [1.0, 2.0, 3.0]}, "x0_spread"),   # 3 entries, nx = 2
    ({"x0_spread": -1.0}, "x0_spread"),
    ({"x0_spread": [0.1, np.nan]}, "x0_spread"),
    ({"scenario": "tracking"}, "scenario"),           # the manipulator's reference
    ({"n_steps": 0}, "n_steps"),
    ({"n_steps": 2.5}, "n_steps"),
    ({"n_jobs": 0}, "n_jobs"),
    ({"disturbance_scale": -0.5}, "disturbance_scale"),
    ({"disturbance": "gaussian"}, "disturbance"),
    ({"noise_std": float("inf")}, "noise_std"),
    ({"integrator": "rk45"}, "integrator"),
    ({"controller_options": {"no_such_option": 1}}, "controller"),
])
def test_bad_option_writes_nothing(pend_design, tmp_path, kwargs, match):
    out = tmp_path / "c"
    with pytest.raises(ValueError, match=match):
        campaign(pend_design, 2, out_dir=out, **{**BASE, **kwargs})
    assert not out.exists()


def test_corrected_rerun_after_bad_options(pend_design, tmp_path, reference):
    out = tmp_path / "c"
    out.mkdir()
    with pytest.raises(ValueError, match="x0_spread must be one number or 2 numbers"):
        campaign(pend_design, 2, x0_spread=[1.0, 2.0, 3.0], out_dir=out, **BASE)
    with pytest.raises(ValueError, match="scenario='tracking' is not available"):
        campaign(pend_design, 2, out_dir=out, **{**BASE, "scenario": "tracking"})
    assert list(out.iterdir()) == []
    r = campaign(pend_design, 2, out_dir=out, **BASE)
    assert r.outcomes() == reference[:2]


def test_dask_missing_is_a_clear_option_error(pend_design, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails
    out = tmp_path / "c"
    with pytest.raises(BackendUnavailableError, match=r"needs dask\[distributed\]: pip "
                                                      r"install") as ei:
        campaign(pend_design, 2, out_dir=out, **{**BASE, "backend": "dask"})
    assert isinstance(ei.value, ImportError) and isinstance(ei.value, ValueError)
    assert ei.value.backend == "dask"
    assert not out.exists()


def test_a_folder_without_saved_runs_is_free(pend_design, tmp_path, reference):
    """An older version wrote campaign.json and an empty runs.jsonl before failing."""
    out = tmp_path / "c"
    out.mkdir()
    (out / "campaign.json").write_text(json.dumps(
        {"format": "lbnmpc-campaign", "seed": 5, "design_sha256": "x",
         "config": {"x0_spread": [1, 2]}}))
    (out / "runs.jsonl").write_text("")
    r = campaign(pend_design, 2, out_dir=out, **BASE)
    assert r.outcomes() == reference[:2]
    assert json.loads((out / "campaign.json").read_text())["config"]["x0_spread"] == 0.02
    # Saved runs are protected: another campaign is refused, and the lock released.
    with pytest.raises(ValueError, match="different campaign"):
        campaign(pend_design, 2, out_dir=out, **{**BASE, "seed": 6})
    assert not (out / ".lock").exists()


# --------------------------------------------------------------------------- the lock
def _lock_info(pid, host=None):
    return json.dumps({"pid": pid, "host": host or socket.gethostname(),
                       "started": "2026-01-01T00:00:00+0000", "started_unix": time.time()})


def test_lock_of_a_live_process_refuses(pend_design, tmp_path):
    out = tmp_path / "c"
    out.mkdir()
    text = _lock_info(os.getpid())
    (out / ".lock").write_text(text)
    with pytest.raises(CampaignLockedError, match=f"pid {os.getpid()}") as ei:
        campaign(pend_design, 2, out_dir=out, **BASE)
    e = ei.value
    assert e.pid == os.getpid() and e.out_dir == out and e.lock_path == out / ".lock"
    assert str(out / ".lock") in str(e) and "delete" in str(e)
    assert (out / ".lock").read_text() == text  # not touched
    assert sorted(p.name for p in out.iterdir()) == [".lock"]
    # A lock from another machine cannot be checked: it is respected too.
    (out / ".lock").write_text(_lock_info(1, host="elsewhere.invalid"))
    with pytest.raises(CampaignLockedError, match="elsewhere.invalid"):
        campaign(pend_design, 2, out_dir=out, **BASE)


def test_second_campaign_on_the_folder_is_refused_while_the_first_runs(pend_design, tmp_path,
                                                                      reference):
    out = tmp_path / "c"
    FAULT.update(block=1, started=threading.Event(), release=threading.Event())
    res: dict = {}

    def first():
        res["r"] = campaign(pend_design, 3, theta_sampler=flaky_sampler, out_dir=out, **BASE)

    t = threading.Thread(target=first)
    t.start()
    try:
        assert FAULT["started"].wait(60)  # run 0 saved, run 1 running
        with pytest.raises(CampaignLockedError, match="in use by another campaign"):
            campaign(pend_design, 3, theta_sampler=flaky_sampler, out_dir=out, **BASE)
        assert [r["index"] for r in _valid_lines(out)] == [0]  # nothing recomputed
    finally:
        FAULT["release"].set()
        t.join(60)
    assert res["r"].outcomes() == reference[:3]
    assert not (out / ".lock").exists()


def test_stale_lock_is_taken_over_with_a_warning(pend_design, tmp_path, reference):
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()  # its pid no longer exists
    out = tmp_path / "c"
    out.mkdir()
    (out / ".lock").write_text(_lock_info(proc.pid))
    with pytest.warns(StaleLockWarning, match=f"pid {proc.pid}"):
        r = campaign(pend_design, 2, out_dir=out, **BASE)
    assert r.outcomes() == reference[:2]
    assert not (out / ".lock").exists()


# --------------------------------------------------------------------------- Ctrl-C
def test_ctrl_c_saves_releases_and_resumes(pend_design, tmp_path, reference):
    out = tmp_path / "c"
    FAULT.update(runs={3}, exc=KeyboardInterrupt, once=True)
    with pytest.raises(CampaignInterrupted) as ei:
        campaign(pend_design, RUNS, theta_sampler=flaky_sampler, out_dir=out, **BASE)
    e = ei.value
    assert isinstance(e, KeyboardInterrupt)
    assert e.n_saved == 3 and e.out_dir == out and e.n_runs == RUNS
    assert str(e) == (f"interrupted: 3 of {RUNS} runs saved in {out}; rerun the same "
                      f"command to resume")
    assert not (out / ".lock").exists()
    assert not _open_files(out / "runs.jsonl")
    assert [r["index"] for r in _valid_lines(out)] == [0, 1, 2]
    r = campaign(pend_design, RUNS, theta_sampler=flaky_sampler, out_dir=out, **BASE)
    assert r.summary["n_resumed"] == 3 and r.summary["n_computed"] == RUNS - 3
    assert r.outcomes() == reference


def test_sigint_to_a_loky_campaign(pend_design, tmp_path, reference):
    """Ctrl-C in a terminal: SIGINT to the whole process group, workers included."""
    pytest.importorskip("joblib")
    path = pend_design.save(tmp_path / "d.lbn")
    out = tmp_path / "c"
    # Enough work that the campaign is still running when the signal comes: 40 runs of
    # 60 steps took 0.9 s after the workers' start-up, so the signal often came after
    # the last run (exit 0) — 400 runs of 200 steps take ~30 s of work.
    n = 400
    script = (
        "import signal, sys\n"
        "from lbnmpc.campaign import campaign, CampaignInterrupted\n"
        "if __name__ == '__main__':\n"
        # A terminal's Ctrl-C semantics even when the test runner was started in the
        # background (nohup, `&` in a script): there SIGINT is inherited as ignored and
        # Python installs no KeyboardInterrupt handler — the campaign then ran to the end
        # and exited 0 (seen in a CI run started that way).
        "    signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "    try:\n"
        f"        campaign({str(path)!r}, {n}, seed=5, n_steps=200, scenario='regulation',\n"
        f"                 backend='loky', n_jobs=2, out_dir={str(out)!r}, progress=False)\n"
        "    except CampaignInterrupted as e:\n"
        "        print('SAVED', e.n_saved, flush=True)\n"
        "        sys.exit(130)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    runs = out / "runs.jsonl"
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 60 and proc.poll() is None:
            if runs.exists() and runs.read_text().count("\n") >= 2:
                break
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    n_saved = int(stdout.split()[1])
    assert 2 <= n_saved < n
    assert len(_valid_lines(out)) == n_saved
    assert not (out / ".lock").exists()


# --------------------------------------------------------------------------- failing runs
def test_a_failing_run_is_recorded_and_retried(pend_design, tmp_path, reference):
    out = tmp_path / "c"
    FAULT.update(runs={3}, exc=ValueError)
    with pytest.warns(FailedRunsWarning, match="1 of 6 runs failed .*run 3, ValueError"):
        r = campaign(pend_design, RUNS, theta_sampler=flaky_sampler, out_dir=out, **BASE)
    assert [x["index"] for x in r.records] == [0, 1, 2, 4, 5]
    assert r.outcomes() == [x for x in reference if x["index"] != 3]
    (f,) = r.failures
    assert f["index"] == 3 and f["failed"] is True and f["error_type"] == "ValueError"
    assert f["error_message"] == "injected failure in run 3" and "total_cost" not in f
    s = r.summary
    assert s["n_runs"] == RUNS - 1 and s["n_failed"] == 1 and s["failed_runs"] == [3]
    md = r.to_markdown()
    assert "Failed runs" in md and "run 3: ValueError: injected failure in run 3" in md
    loaded = CampaignResult.load(out)
    assert loaded.summary["failed_runs"] == [3] and loaded.failures == r.failures
    # The next call retries the failed run only (here with a sampler that now works).
    FAULT.clear()
    r2 = campaign(pend_design, RUNS, theta_sampler=flaky_sampler, out_dir=out, **BASE)
    assert r2.summary["n_computed"] == 1 and r2.summary["n_retried"] == 1
    assert r2.summary["n_resumed"] == RUNS - 1 and r2.summary["n_failed"] == 0
    assert r2.outcomes() == reference and not r2.failures
    assert [x["index"] for x in _valid_lines(out)] == list(range(RUNS))
    assert not any(x.get("failed") for x in _valid_lines(out))


def test_a_killed_worker_fails_only_its_run(pend_design, tmp_path, reference):
    pytest.importorskip("joblib")
    out = tmp_path / "c"
    with pytest.warns(FailedRunsWarning, match="run 2, TerminatedWorkerError"):
        r = campaign(pend_design, RUNS, theta_sampler=exit_sampler, out_dir=out,
                     **{**BASE, "backend": "loky", "n_jobs": 2})
    assert [f["index"] for f in r.failures] == [2]
    assert r.failures[0]["error_type"] == "TerminatedWorkerError"
    assert r.outcomes() == [x for x in reference if x["index"] != 2]
    assert sorted(x["index"] for x in _valid_lines(out)) == list(range(RUNS))
    assert not (out / ".lock").exists()


# --------------------------------------------------------------------------- full disk
def test_full_disk_stops_cleanly_and_resumes(pend_design, tmp_path, reference, monkeypatch):
    out = tmp_path / "c"
    k = 2
    real = campaign_store.append_record
    written = []

    def full_disk(fh, line):
        if len(written) >= k:
            fh.write(line[: len(line) // 2])  # what fit on the disk
            fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fh, line)
        written.append(line)

    monkeypatch.setattr(campaign_store, "append_record", full_disk)
    with pytest.raises(CampaignWriteError) as ei:
        campaign(pend_design, RUNS, out_dir=out, **BASE)
    e = ei.value
    assert isinstance(e, OSError) and e.errno == errno.ENOSPC
    assert e.n_saved == k and e.out_dir == out and e.path == out / "runs.jsonl"
    assert os.strerror(errno.ENOSPC) in str(e) and "resume" in str(e)
    assert not _open_files(out / "runs.jsonl")
    assert not (out / ".lock").exists()
    assert [x["index"] for x in _valid_lines(out)] == list(range(k))  # the cut line skipped
    monkeypatch.setattr(campaign_store, "append_record", real)
    r = campaign(pend_design, RUNS, out_dir=out, **BASE)
    assert r.summary["n_resumed"] == k and r.summary["n_computed"] == RUNS - k
    assert r.outcomes() == reference
    assert [x["index"] for x in _valid_lines(out)] == list(range(RUNS))
