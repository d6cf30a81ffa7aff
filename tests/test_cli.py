"""The command line on a small spec: design → verify → simulate, and bad specs."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lbnmpc.cli import main
from lbnmpc.spec import SpecError, load_spec, parse_spec

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "two_link.toml"


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    rc = main(["design", str(SPEC), "-o", str(out / "d.lbn"), "--quiet"])
    assert rc == 0
    return out


def test_design_writes_file_and_report(designed):
    assert (designed / "d.lbn").stat().st_size > 1000
    assert (designed / "d_report" / "design.md").read_text().startswith("# Design")
    assert (designed / "d_report" / "tightened_sets.png").exists()


def test_verify_passes_and_fails(designed, tmp_path, capsys):
    assert main(["verify", str(designed / "d.lbn"), "--samples", "5000"]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    assert re.match(r"\d+ of \d+ hold", last), last
    # A deliberately too large α must fail the invariance check with exit code 1.
    from lbnmpc.design import Design

    d = Design.load(designed / "d.lbn")
    from dataclasses import replace

    bad = replace(d, terminal=d.terminal.with_alpha(d.alpha * 1e4))
    bad.save(tmp_path / "bad.lbn")
    assert main(["verify", str(tmp_path / "bad.lbn"), "--samples", "5000"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_simulate_writes_metrics_and_plots(designed, tmp_path):
    out = tmp_path / "sim"
    rc = main(["simulate", str(designed / "d.lbn"), "--steps", "40", "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps"] == 40 and m["state_violations"] == 0
    for name in ("states.png", "inputs.png", "estimates.png", "metrics.md"):
        assert (out / name).exists()


def test_simulate_stabilize_nmpc(designed, tmp_path):
    rc = main(["simulate", str(designed / "d.lbn"), "--scenario", "stabilize", "--controller",
               "nmpc", "--steps", "20", "--out", str(tmp_path / "s")])
    assert rc == 0


@pytest.mark.parametrize("mutate, match", [
    (lambda s: s["design"].update(bogus=1), r"design\.bogus: unknown key"),
    (lambda s: s["design"].update(N="seven"), r"design\.N: expected int"),
    (lambda s: s["design"].update(tube_gain="wild"), r"design\.tube_gain: 'wild' is not"),
    (lambda s: s["plant"].update(name="robot"), r"plant\.name: 'robot'"),
    (lambda s: s["simulation"].update(solver="cplex"), r"simulation\.solver"),
    (lambda s: s.update(extra={}), r"extra: unknown table"),
    (lambda s: s["design"].pop("N"), r"design\.N: missing"),
])
def test_bad_specs_name_the_key_path(mutate, match):
    import tomllib

    data = tomllib.loads(SPEC.read_text())
    mutate(data)
    with pytest.raises(SpecError, match=match):
        parse_spec(data)


def test_bad_spec_file_exit_code(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('[plant]\nname = "two_link_manipulator"\nTs = 0.01\n[design]\nN = 7\nQQ = 1\n')
    assert main(["design", str(p), "-o", str(tmp_path / "x.lbn")]) == 2
    assert "design.QQ: unknown key" in capsys.readouterr().err


def test_builtin_spec_matches_example():
    from lbnmpc.spec import default_spec_path

    assert default_spec_path().read_text() == SPEC.read_text()
    assert load_spec(default_spec_path())["design"]["N"] == 7


def test_help_runs():
    out = subprocess.run([sys.executable, "-m", "lbnmpc.cli", "simulate", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "--controller" in out and "--noise" in out


@pytest.mark.slow
def test_second_plant_through_the_cli(tmp_path, capsys):
    spec = tmp_path / "ca.toml"
    spec.write_text('[plant]\nname = "chen_allgower"\n[design]\nN = 10\nQ = 0.5\nR = 1.0\n'
                    'tau = 0.5\nverify_samples = 2000\nremainder = false\n'
                    'W_region_x = { lower = [-0.5, -0.5], upper = [0.5, 0.5] }\n'
                    'W_region_u = { lower = [-1.0], upper = [1.0] }\n'
                    '[simulation]\nstabilize_x0 = [0.2, -0.2]\n')
    # With the remainder off the paper's tube misses the error dynamics of this bilinear
    # plant: design refuses to write it (exit 4) unless told to, and verify says so
    # (exit 1) — the check that makes remainder=False visible.
    assert main(["design", str(spec), "-o", str(tmp_path / "ca.lbn"), "--quiet"]) == 4
    assert "error_dynamics_in_W_plus_R" in capsys.readouterr().err
    assert not (tmp_path / "ca.lbn").exists()
    assert main(["design", str(spec), "-o", str(tmp_path / "ca.lbn"), "--quiet",
                 "--allow-failed-checks"]) == 0
    assert main(["verify", str(tmp_path / "ca.lbn"), "--samples", "2000"]) == 1
    assert "FAIL — sampled" in capsys.readouterr().out
    assert main(["simulate", str(tmp_path / "ca.lbn"), "--scenario", "stabilize", "--steps",
                 "20", "--out", str(tmp_path / "s")]) == 0


@pytest.mark.parametrize("text, match", [
    ('theta_box = [0.3, 1.2]', r"plant\.theta_box"),
    ('Ts = -1.0', r"plant: Ts"),
])
def test_bad_plant_values(tmp_path, text, match):
    import tomllib

    from lbnmpc.spec import plant_from_spec

    data = tomllib.loads(f'[plant]\nname = "two_link_manipulator"\n{text}\n[design]\nN = 7\n')
    with pytest.raises(SpecError, match=match):
        plant_from_spec(parse_spec(data))
