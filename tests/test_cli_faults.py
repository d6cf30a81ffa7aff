"""The command line's remaining faults of issue #25, numbered as the items of the issue.

Each test failed on the code before its fix. The convention they check (see
tests/test_cli_errors.py): a user error is one line ``error: ...`` on stderr and exit
code 2, nothing is left half-written, resources are checked before they are spent.
Small designs (the README's pendulum, a cart-pole with few samples) keep the file fast.
"""

import json
import os
import re
import signal
import subprocess
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lbnmpc import cli
from lbnmpc.cli import EXIT_INTERRUPTED, EXIT_TERMINATED, main

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "two_link.toml"


def _with(text: str, key: str, value: str, table: str = "design") -> str:
    """``text`` (a spec) with ``key = value`` in its ``[table]``."""
    new, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
    return new if n else text.replace(f"[{table}]\n", f"[{table}]\n{key} = {value}\n", 1)


def _small(text: str) -> str:
    return _with(_with(text, "verify_samples", "200"), "W_samples", "200")


#: The example spec with small sample counts (a design in a few seconds).
SMALL = _small(SPEC.read_text())


def _spec(tmp_path: Path, text: str = SMALL, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _one_error(capsys, rc: int, *needles: str) -> str:
    """Exit code 2 and exactly one ``error:`` line on stderr (no traceback) holding
    every needle; returns that line."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _never(*args, **kwargs):
    raise AssertionError("the command started its work before checking its arguments")


def _temporaries(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.startswith(".lbnmpc-")]


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory) -> Path:
    """The README's 20-line example: a pendulum of Plant.from_continuous, no units."""
    from lbnmpc import Plant
    from lbnmpc.design import design

    plant = Plant.from_continuous(
        lambda x, u, th: [x[1], -np.sin(x[0]) - th[0] * x[1] + u[0]], nx=2, nu=1, Ts=0.05,
        ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]), theta_true=[0.4],
        X=([-1, -2], [1, 2]), U=([-2], [2]))
    assert plant.state_units == ()
    d = design(plant, Q=np.eye(2), R=0.1, N=10, W_region_x=([-1, -1], [1, 1]))
    path = tmp_path_factory.mktemp("pendulum") / "pendulum.lbn"
    d.save(path)
    return path


@pytest.fixture(scope="module")
def cart_pole(tmp_path_factory) -> Path:
    """A cart-pole design (four states, like the manipulator) made by the CLI."""
    out = tmp_path_factory.mktemp("cart_pole")
    spec = _spec(out, _small((ROOT / "examples" / "cart_pole.toml").read_text()))
    assert main(["design", str(spec), "-o", str(out / "cp.lbn"), "--quiet"]) == 0
    return out / "cp.lbn"


# --------------------------------------------------------------------------- 1
@pytest.mark.parametrize("data", [b"\xff\xfe[plant]\n", b"\x89PNG\r\n\x1a\n\x00\x00\x00"])
def test_1_binary_spec_file_is_one_line(tmp_path, capsys, data):
    spec = tmp_path / "binary.toml"
    spec.write_bytes(data)
    _one_error(capsys, main(["design", str(spec), "-o", str(tmp_path / "d.lbn")]),
               f"{spec}: not a TOML spec", "is not UTF-8 text")
    assert not (tmp_path / "d.lbn").exists()


@pytest.mark.parametrize("key", ["verify_samples", "W_samples"])
def test_1_huge_sample_count_is_refused_with_its_estimate(tmp_path, capsys, key):
    out = tmp_path / "d.lbn"
    t0 = time.perf_counter()
    rc = main(["design", str(_spec(tmp_path, _with(SMALL, key, str(10 ** 12)))), "-o",
               str(out), "--quiet"])
    assert time.perf_counter() - t0 < 10
    line = _one_error(capsys, rc, f"design.{key} = 1000000000000", "of memory (estimate)",
                      f"lower design.{key}")
    assert "MemoryError" not in line and " TB " in line
    assert not out.exists()


def _casadi_interrupt(*args, **kwargs):
    """What CasADi makes of a Ctrl-C inside a solver call (measured on `reproduce`)."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as exc:
        raise SystemError("<built-in function _function_buffer_eval> returned a result "
                          "with an exception set") from exc


def test_1_ctrl_c_inside_casadi_exits_130(tmp_path, capsys, monkeypatch):
    import lbnmpc.reproduce

    monkeypatch.setattr(lbnmpc.reproduce, "design_from_spec", _casadi_interrupt)
    rc = main(["reproduce", "--out", str(tmp_path / "res"), "--steps", "5"])
    err = capsys.readouterr().err
    assert rc == EXIT_INTERRUPTED == 130, err
    assert err.splitlines()[-1] == "interrupted" and "SystemError" not in err


# --------------------------------------------------------------------------- 2
@pytest.mark.slow
def test_2_campaign_report_of_the_readme_pendulum(pendulum, tmp_path, capsys):
    out = tmp_path / "c"
    rc = main(["campaign", str(pendulum), "--runs", "2", "--steps", "5", "--scenario",
               "stabilize", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    assert (out / "worst_trajectory.png").exists()
    with np.load(out / "worst_trajectory.npz") as z:
        assert z["state_units"].tolist() == ["", ""]
        assert z["input_units"].tolist() == [""]


# --------------------------------------------------------------------------- 3
def test_3_reference_registry():
    from lbnmpc.plants import cart_pole, two_link_manipulator
    from lbnmpc.reference import PAPER_REFERENCE_PLANTS, paper_reference_problem

    assert PAPER_REFERENCE_PLANTS == {"two_link_manipulator"}
    assert paper_reference_problem(two_link_manipulator()) is None
    assert "'cart_pole' has none" in paper_reference_problem(cart_pole())
    narrow = paper_reference_problem(two_link_manipulator(position_limit=0.3))
    assert "leaves the state set X" in narrow


def test_3_simulate_refuses_tracking_for_the_cart_pole(cart_pole, tmp_path, capsys,
                                                      monkeypatch):
    import lbnmpc.spec

    monkeypatch.setattr(lbnmpc.spec, "simulate_from_spec", _never)
    out = tmp_path / "sim"
    _one_error(capsys, main(["simulate", str(cart_pole), "--scenario", "tracking", "--out",
                             str(out)]),
               "--scenario tracking:", "'cart_pole' has none", "use --scenario stabilize")
    assert not out.exists()
    # The library refuses it as well.
    monkeypatch.undo()
    from lbnmpc.design import Design

    with pytest.raises(ValueError, match="scenario 'tracking' is not available"):
        lbnmpc.spec.simulate_from_spec(Design.load(cart_pole), "tracking", steps=2)


def test_3_campaign_refuses_tracking_for_the_cart_pole(cart_pole, tmp_path, capsys):
    out = tmp_path / "c"
    line = _one_error(capsys, main(["campaign", str(cart_pole), "--scenario", "tracking",
                                    "--runs", "1", "--steps", "2", "--out", str(out)]),
                      "--scenario tracking is not available", "'cart_pole' has none",
                      "use --scenario stabilize")
    assert "scenario='" not in line
    assert not (out / "runs.jsonl").exists()


def test_3_reproduce_refuses_a_spec_of_another_plant(tmp_path, capsys, monkeypatch):
    import lbnmpc.reproduce

    monkeypatch.setattr(lbnmpc.reproduce, "design_from_spec", _never)
    out = tmp_path / "res"
    _one_error(capsys, main(["reproduce", "--spec", str(ROOT / "examples" / "cart_pole.toml"),
                             "--out", str(out)]),
               "plant.name = 'cart_pole'", "two-link manipulator",
               "name = 'two_link_manipulator'")
    narrow = _spec(tmp_path, _with(SMALL, "position_limit", "0.3", "plant"))
    _one_error(capsys, main(["reproduce", "--spec", str(narrow), "--out", str(out)]),
               "the paper's reference leaves the state set X", "plant.position_limit")
    assert not out.exists()


# --------------------------------------------------------------------------- 4
def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
        else os.cpu_count()


def test_4_workers_capped_at_runs_and_cpus(pendulum, tmp_path, capsys, monkeypatch):
    import lbnmpc.campaign as cm

    seen = {}

    def fake(design, n_runs, **kw):
        seen.update(kw)
        raise KeyboardInterrupt

    monkeypatch.setattr(cm, "campaign", fake)
    rc = main(["campaign", str(pendulum), "--jobs", "1000", "--runs", "2", "--out",
               str(tmp_path / "c")])
    assert rc == EXIT_INTERRUPTED
    assert seen["n_jobs"] == min(2, _cpus())
    notes = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("note:")]
    assert len(notes) == 1 and f"--jobs 1000 capped to {seen['n_jobs']}" in notes[0]
    # The library caps as well (the summary reports the workers used).
    from lbnmpc.resources import worker_count

    assert worker_count(1000, 2) == min(2, _cpus()) and worker_count(-1, 10 ** 6) == _cpus()


def test_4_campaign_output_must_fit_on_disk(pendulum, tmp_path, capsys, monkeypatch):
    import lbnmpc.campaign.runner
    import lbnmpc.resources

    monkeypatch.setattr(lbnmpc.campaign.runner, "_run_tasks", _never)
    monkeypatch.setattr(lbnmpc.resources.shutil, "disk_usage",
                        lambda p: SimpleNamespace(total=2 ** 30, used=0, free=10 * 2 ** 20))
    out = tmp_path / "c"
    line = _one_error(capsys, main(["campaign", str(pendulum), "--runs", "100000",
                                    "--scenario", "stabilize", "--out", str(out)]),
                      "a campaign of --runs 100000 (--steps 300, nx = 2, nu = 1)",
                      "(estimate)", "has only 10.0 MB free", "lower --runs")
    assert " MB " in line
    assert not (out / "runs.jsonl").exists()
    # Memory: the records of every run are held by the calling process.
    monkeypatch.undo()
    monkeypatch.setattr(lbnmpc.campaign.runner, "_run_tasks", _never)
    monkeypatch.setattr(lbnmpc.resources, "available_memory", lambda: 100 * 2 ** 20)
    _one_error(capsys, main(["campaign", str(pendulum), "--runs", "100000", "--scenario",
                             "stabilize", "--out", str(out)]),
               "--runs 100000", "of memory (estimate)", "only 100.0 MB is available")


def test_4_design_and_controller_memory_name_N_and_nx(pendulum, tmp_path, capsys,
                                                      monkeypatch):
    import sys

    import lbnmpc.mpc
    import lbnmpc.resources

    monkeypatch.setattr(lbnmpc.resources, "available_memory", lambda: 50 * 2 ** 20)
    # lbnmpc.design is also the name of the function the package exports
    monkeypatch.setattr(sys.modules["lbnmpc.design"], "design", _never)
    out = tmp_path / "big.lbn"
    _one_error(capsys, main(["design", str(_spec(tmp_path, _with(SMALL, "N", "1000"))),
                             "-o", str(out), "--quiet"]),
               "the design with design.N = 1000 at nx = 4, nu = 2", "of memory (estimate)",
               "lower design.N")
    assert not out.exists()
    # simulate: the controller is estimated before it is built.
    monkeypatch.setattr(lbnmpc.resources, "available_memory", lambda: 2 ** 20)
    monkeypatch.setattr(lbnmpc.mpc, "LBNMPC", _never)
    _one_error(capsys, main(["simulate", str(pendulum), "--scenario", "stabilize", "--steps",
                             "2", "--out", str(tmp_path / "sim")]),
               "the controller of the design with N = 10 at nx = 2", "of memory")
    # The case, N = 1000 at nx = 24 (OOM-killed at 18 GB): estimated above it.
    from lbnmpc.resources import controller_memory_estimate, design_memory_estimate

    assert design_memory_estimate(1000, 24, 12) > 18 * 2 ** 30
    assert controller_memory_estimate(1000, 24, 12) > 18 * 2 ** 30


# --------------------------------------------------------------------------- 5
def test_5_design_interrupted_leaves_the_old_pair(pendulum, tmp_path, capsys, monkeypatch):
    import lbnmpc.spec
    from lbnmpc.design import Design

    out, report = tmp_path / "d.lbn", tmp_path / "d_report"
    out.write_bytes(b"old design")
    report.mkdir()
    (report / "design.md").write_text("old report")
    monkeypatch.setattr(lbnmpc.spec, "design_from_spec",
                        lambda spec, progress: Design.load(pendulum))

    def interrupt(fig, path):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_save_figure", interrupt)
    spec = _spec(tmp_path)
    assert main(["design", str(spec), "-o", str(out), "--quiet"]) == EXIT_INTERRUPTED
    assert out.read_bytes() == b"old design"
    assert (report / "design.md").read_text() == "old report"
    assert sorted(p.name for p in report.iterdir()) == ["design.md"]
    assert _temporaries(tmp_path) == []
    monkeypatch.undo()
    monkeypatch.setattr(lbnmpc.spec, "design_from_spec",
                        lambda spec, progress: Design.load(pendulum))
    assert main(["design", str(spec), "-o", str(out), "--quiet"]) == 0
    assert Design.load(out).N == 10
    assert (report / "design.md").read_text() != "old report"
    assert (report / "tightened_sets.png").exists()
    assert _temporaries(tmp_path) == [] and _temporaries(report) == []


def test_5_reproduce_interrupted_leaves_no_results(pendulum, tmp_path, capsys, monkeypatch):
    import lbnmpc.plotting
    import lbnmpc.reproduce
    from lbnmpc.design import Design

    monkeypatch.setattr(lbnmpc.reproduce, "design_from_spec",
                        lambda spec, progress: Design.load(pendulum))

    def interrupt(*args, **kwargs):  # after design.lbn and design.md are written
        raise KeyboardInterrupt

    monkeypatch.setattr(lbnmpc.plotting, "plot_tightened", interrupt)
    out = tmp_path / "results"
    assert main(["reproduce", "--out", str(out), "--steps", "5"]) == EXIT_INTERRUPTED
    assert not out.exists()
    out.mkdir()
    (out / "claims.md").write_text("old claims")
    assert main(["reproduce", "--out", str(out), "--steps", "5"]) == EXIT_INTERRUPTED
    assert sorted(p.name for p in out.iterdir()) == ["claims.md"]
    assert (out / "claims.md").read_text() == "old claims"
    assert _temporaries(tmp_path) == []


# --------------------------------------------------------------------------- 6
def test_6_fewer_runs_keep_the_saved_ones(pendulum, tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["campaign", str(pendulum), "--steps", "5", "--scenario", "stabilize", "--out",
            str(out)]
    assert main([*argv, "--runs", "3"]) == 0
    capsys.readouterr()
    assert main([*argv, "--runs", "2"]) == 0
    err = capsys.readouterr().err
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert [json.loads(ln)["index"] for ln in lines] == [0, 1, 2]
    assert json.loads((out / "summary.json").read_text())["summary"]["n_runs"] == 2
    notes = [ln for ln in err.splitlines() if ln.startswith("note:")]
    assert len(notes) == 1 and "1 more runs (index >= 2)" in notes[0], err
    assert "1 more runs" in (out / "summary.md").read_text()


class _Term(Exception):
    """Raised by the test's own SIGTERM handler (so the old code cannot kill pytest)."""


def test_6_sigterm_stops_like_ctrl_c(pendulum, tmp_path, capsys, monkeypatch):
    import lbnmpc.campaign as cm

    def ours(signum, frame):
        raise _Term

    def terminated(design, n_runs, **kw):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        raise AssertionError("SIGTERM did not stop the command")

    monkeypatch.setattr(cm, "campaign", terminated)
    old = signal.signal(signal.SIGTERM, ours)
    try:
        rc = main(["campaign", str(pendulum), "--runs", "2", "--out", str(tmp_path / "c")])
        assert signal.getsignal(signal.SIGTERM) is ours  # restored
    finally:
        signal.signal(signal.SIGTERM, old)
    err = capsys.readouterr().err
    assert rc == EXIT_TERMINATED == 143
    assert err.splitlines()[-1].startswith("interrupted: 0 of 2 runs saved in")
    assert "\n  143  terminated (SIGTERM" in cli.EXIT_CODES_EPILOG


# --------------------------------------------------------------------------- 7
def test_7_version(capsys):
    from lbnmpc import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"lbnmpc {__version__}\n"


@pytest.mark.parametrize("table", ["design", "simulation"])
def test_7_negative_seed_names_its_key(tmp_path, capsys, table):
    head, sim = SMALL.split("[simulation]\n")
    if table == "design":
        head = re.sub(r"^seed = 0$", "seed = -1", head, flags=re.M)
    else:
        sim = re.sub(r"^seed = 0$", "seed = -1", sim, flags=re.M)
    spec = _spec(tmp_path, head + "[simulation]\n" + sim)
    assert spec.read_text().count("seed = -1") == 1
    _one_error(capsys, main(["design", str(spec), "-o", str(tmp_path / "d.lbn")]),
               f"{table}.seed: must be an integer >= 0", "got -1")


def test_7_campaign_errors_speak_of_options(pendulum, tmp_path, capsys, monkeypatch):
    out = tmp_path / "c"
    line = _one_error(capsys, main(["campaign", str(pendulum), "--scenario", "tracking",
                                    "--out", str(out)]),
                      "--scenario tracking is not available", "use --scenario stabilize")
    assert "scenario='regulation'" not in line and "Reference" not in line
    import lbnmpc.campaign as cm

    def missing(design, n_runs, **kw):
        raise cm.BackendUnavailableError("loky", "joblib", "joblib", "pip install joblib")

    monkeypatch.setattr(cm, "campaign", missing)
    line = _one_error(capsys, main(["campaign", str(pendulum), "--out", str(out)]),
                      "needs joblib: pip install joblib")
    assert "backend=" not in line


def test_7_stale_lock_notice_is_one_line(pendulum, tmp_path, capsys):
    import socket

    dead = subprocess.Popen(["true"])
    dead.wait()
    out = tmp_path / "c"
    out.mkdir()
    (out / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(),
                                           "started": "then", "started_unix": 0.0}))
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        rc = main(["campaign", str(pendulum), "--runs", "1", "--steps", "2", "--scenario",
                   "stabilize", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    stale = [ln for ln in err.splitlines() if "stale lock" in ln]
    assert len(stale) == 1 and stale[0].startswith(f"note: {out}: took over the stale "
                                                   f"lock"), err
    assert "warnings.warn" not in err and "StaleLockWarning" not in err


def test_7_help_says_the_solver_default_once():
    subs = cli.build_parser()._subparsers._group_actions[0].choices
    text = " ".join(subs["campaign"].format_help().split())
    assert text.count("(default: auto") == 1


def test_7_factory_result_with_the_right_article(tmp_path, capsys):
    (tmp_path / "intplant.py").write_text("def make():\n    return 3\n")
    spec = _spec(tmp_path, '[plant]\nfactory = "intplant:make"\n\n[design]\nN = 5\n')
    _one_error(capsys, main(["design", str(spec), "-o", str(tmp_path / "d.lbn")]),
               "intplant:make returned an int, not a lbnmpc.Plant")


# --------------------------------------------------------------------------- 8
def _fake_run(T: int, nx: int, nu: int, theta_true, theta_end) -> SimpleNamespace:
    th = np.tile(np.asarray(theta_true, float), (T + 1, 1))
    th[-1] = theta_end
    return SimpleNamespace(
        n_steps=T, x=np.zeros((T + 1, nx)), x_ref=np.zeros((T + 1, nx)),
        u_ref=np.zeros((T, nu)), stage_cost=np.ones(T), theta_hat=th,
        theta_true=np.asarray(theta_true, float), optimal_cost=np.linspace(1.0, 0.0, T),
        first_hard_feasible_step=lambda: 0)


def _metrics() -> dict:
    return {"input_violations": 0, "min_input_margin": 1.0, "state_violations": 0,
            "min_state_margin": 1.0, "model_error_outside_W": 0,
            "steps_outside_W_region": 0, "steps_without_guarantee": 0,
            "first_hard_feasible_step": 0, "max_slack": 0.0}


@pytest.mark.parametrize("ends, holds", [((1.17, 1.05), False), ((1.05, 1.17), False),
                                         ((1.05, 0.95), True)])
def test_8_estimates_claim_is_judged_at_every_noise_level(pendulum, monkeypatch, ends, holds):
    import lbnmpc.reproduce
    from lbnmpc.design import Design
    from lbnmpc.reproduce import _claims

    monkeypatch.setattr(lbnmpc.reproduce, "reference_decrease", lambda *a, **k: {
        "fraction": 1.0, "steps": 0, "label": "stub", "worst": 0.0, "first_failure": None})
    d = Design.load(pendulum)
    T, tt = 100, [0.4]  # Ts = 0.05: 2 s of transient, 2 s of steady state
    R = {k: _fake_run(T, 2, 1, tt, tt) for k in ("lbnmpc", "nolearn", "ampc", "nmpc",
                                                 "stabilize")}
    R["noise1"] = _fake_run(T, 2, 1, tt, [0.4 * ends[0]])  # ends at 17 % (or 5 %) error
    R["noise3"] = _fake_run(T, 2, 1, tt, [0.4 * ends[1]])
    m = {k: _metrics() for k in R}
    claim = next(c for c in _claims(d, R, m) if c.claim.startswith("The estimates stay"))
    assert "σ = 1e-3" in claim.criterion and "σ = 3e-3" in claim.criterion
    assert "10 %" in claim.criterion  # the threshold is unchanged
    assert "σ = 1e-3: θ̂" in claim.value and "σ = 3e-3: θ̂" in claim.value
    assert claim.holds is holds


# --------------------------------------------------------------------------- security
def test_a_factory_spec_says_which_module_it_imports_before_importing_it(tmp_path, capsys):
    """docs/security.md: a spec with a factory runs code, and the CLI says so first."""
    (tmp_path / "noisy_plant.py").write_text(
        "import sys\nsys.stderr.write('MODULE CODE RAN\\n')\n\ndef make():\n    return 3\n")
    spec = _spec(tmp_path, '[plant]\nfactory = "noisy_plant:make"\n\n[design]\nN = 5\n')
    rc = main(["design", str(spec), "-o", str(tmp_path / "d.lbn")])
    err = capsys.readouterr().err
    assert rc == 2
    note = f"note: importing noisy_plant (plant.factory of {spec}): a spec with a factory"
    assert note in err and "MODULE CODE RAN" in err, err
    assert err.index(note) < err.index("MODULE CODE RAN"), err


def test_a_builtin_plant_spec_prints_no_import_note(tmp_path, capsys):
    spec = _spec(tmp_path, SMALL)
    main(["design", str(spec), "-o", str(tmp_path / "d.lbn")])
    assert "note: importing" not in capsys.readouterr().err
