"""One error path for the command line: every user error is one line ``error: ...`` on
stderr with exit code 2, nothing is left half-written, and checks come before work.

The tests are numbered as the items of the issue they close (1-4, 8-11); the campaign's
exceptions (items 5-7 are the library's) are mapped at the end. Small specs keep the
whole file well under a minute.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lbnmpc import cli
from lbnmpc.cli import EXIT_CHECKS_FAILED, EXIT_INTERRUPTED, main

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "two_link.toml"


def _with(text: str, key: str, value: str) -> str:
    """``text`` (a spec) with ``key = value`` in its [design] table."""
    new, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
    return new if n else text.replace("[design]\n", f"[design]\n{key} = {value}\n", 1)


#: The example spec with small sample counts (a design in a few seconds).
SMALL = _with(_with(SPEC.read_text(), "verify_samples", "200"), "W_samples", "200")


def _spec(tmp_path: Path, name: str = "s.toml", **design: str) -> Path:
    text = SMALL
    for key, value in design.items():
        text = _with(text, key, value)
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


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """A small design made by the CLI (exit 0 although robust_terminal fails: it is a
    reported property, not a check)."""
    out = tmp_path_factory.mktemp("cli_errors")
    spec = _spec(out)
    assert main(["design", str(spec), "-o", str(out / "d.lbn"), "--quiet"]) == 0
    from lbnmpc.design import Design

    d = Design.load(out / "d.lbn")
    assert d.diagnostics["checks"]["robust_terminal"]["holds"] is False
    return out / "d.lbn"


@pytest.fixture
def readonly_dir(tmp_path):
    """A folder nobody can write in (root ignores permission bits: then /sys, a
    read-only kernel file system, stands in)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    probe = ro / "probe"
    try:
        probe.touch()
    except OSError:
        yield ro
        ro.chmod(0o755)
        return
    probe.unlink()
    ro.chmod(0o755)
    sysfs = Path("/sys")
    try:
        (sysfs / "lbnmpc-probe").touch()
    except OSError:
        yield sysfs
        return
    pytest.skip("no read-only folder available to this user")


# --------------------------------------------------------------------------- 1
@pytest.mark.parametrize("command", ["verify", "simulate", "campaign"])
def test_1_truncated_design_file(designed, tmp_path, capsys, command):
    data = designed.read_bytes()
    cut = tmp_path / "t.lbn"
    cut.write_bytes(data[: len(data) // 3])
    out = tmp_path / "out"
    argv = [command, str(cut)] + ([] if command == "verify" else ["--out", str(out)])
    _one_error(capsys, main(argv), f"{cut} is not a readable lbnmpc design file",
               "truncated")
    assert not out.exists()


def test_1_bit_flip_and_other_files(designed, tmp_path, capsys):
    data = bytearray(designed.read_bytes())
    data[len(data) // 2] ^= 0x10
    flipped = tmp_path / "f.lbn"
    flipped.write_bytes(bytes(data))
    _one_error(capsys, main(["verify", str(flipped)]), "not a readable lbnmpc design file")
    _one_error(capsys, main(["verify", str(tmp_path)]), "is a folder, not a design file")
    _one_error(capsys, main(["verify", str(tmp_path / "missing.lbn")]),
               "missing.lbn: design file does not exist")


def test_1_real_entry_point_prints_one_line(designed, tmp_path):
    cut = tmp_path / "t.lbn"
    cut.write_bytes(designed.read_bytes()[:2909])
    p = subprocess.run([sys.executable, "-m", "lbnmpc.cli", "verify", str(cut)],
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.splitlines() == [f"error: {cut} is not a readable lbnmpc design file: "
                                     f"truncated (the compressed stream ends early)"]


# --------------------------------------------------------------------------- 2
def test_2_readonly_output_folder(designed, tmp_path, readonly_dir, capsys, monkeypatch):
    import lbnmpc.reproduce
    import lbnmpc.spec

    # The checks come first: none of these may start its computation.
    monkeypatch.setattr(lbnmpc.spec, "design_from_spec", _never)
    monkeypatch.setattr(lbnmpc.spec, "simulate_from_spec", _never)
    monkeypatch.setattr(lbnmpc.reproduce, "design_from_spec", _never)
    spec = _spec(tmp_path)
    for argv, option in (
            (["design", str(spec), "-o", str(readonly_dir / "d.lbn")], "-o/--output"),
            (["simulate", str(designed), "--out", str(readonly_dir / "sim")], "--out"),
            (["reproduce", "--out", str(readonly_dir / "res"), "--steps", "5"], "--out"),
            (["campaign", str(designed), "--out", str(readonly_dir / "c")], "--out")):
        _one_error(capsys, main(argv), f"error: {option} {readonly_dir}/", "cannot write in")
    assert not any((readonly_dir / name).exists() for name in ("d.lbn", "sim", "res", "c"))


def test_2_design_output_is_a_folder(tmp_path, capsys, monkeypatch):
    import lbnmpc.spec

    monkeypatch.setattr(lbnmpc.spec, "design_from_spec", _never)
    folder = tmp_path / "existing"
    folder.mkdir()
    _one_error(capsys, main(["design", str(_spec(tmp_path)), "-o", str(folder)]),
               f"-o/--output {folder}: is an existing folder; give a file name")
    assert list(folder.iterdir()) == []
    assert not (tmp_path / "existing_report").exists()


def test_2_simulate_out_is_a_file(designed, tmp_path, capsys, monkeypatch):
    import lbnmpc.spec

    monkeypatch.setattr(lbnmpc.spec, "simulate_from_spec", _never)
    target = tmp_path / "taken"
    target.write_text("keep me")
    _one_error(capsys, main(["simulate", str(designed), "--out", str(target)]),
               f"--out {target}: exists and is not a folder")
    assert target.read_text() == "keep me"


def test_2_writes_are_atomic(designed, tmp_path, monkeypatch):
    from lbnmpc import _atomic
    from lbnmpc.design import Design

    d = Design.load(designed)
    path = tmp_path / "d.lbn"
    d.save(path)
    before = path.read_bytes()

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(_atomic.os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space left"):
        d.save(path)
    # The old file is intact and no temporary file is left next to it.
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.lbn"]
    monkeypatch.undo()
    assert Design.load(path).to_dict() == d.to_dict()


# --------------------------------------------------------------------------- 3
@pytest.mark.parametrize("n", ["0", "-10"])
def test_3_verify_refuses_non_positive_samples(designed, capsys, n):
    line = _one_error(capsys, main(["verify", str(designed), "--samples", n]),
                      f"argument --samples: must be an integer >= 1, got {n}")
    assert "negative dimensions" not in line


# --------------------------------------------------------------------------- 4
@pytest.mark.slow
def test_4_design_with_failed_checks_exits_4_and_writes_nothing(tmp_path, capsys):
    spec = _spec(tmp_path, "weak.toml", W_method='"sample"', W_samples="3", W_margin="0.0")
    out = tmp_path / "weak.lbn"
    rc = main(["design", str(spec), "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == EXIT_CHECKS_FAILED == 4, err
    line = next(ln for ln in err.splitlines() if ln.startswith("error:"))
    assert "the design failed" in line and "W_covers_samples" in line
    assert "robust_terminal" not in line  # a reported property, not a check
    assert "--allow-failed-checks" in line
    assert not out.exists() and not (tmp_path / "weak_report").exists()
    # With the flag it is written, exit 0, and the failures are still listed.
    rc = main(["design", str(spec), "-o", str(out), "--quiet", "--allow-failed-checks"])
    err = capsys.readouterr().err
    assert rc == 0 and out.exists() and (tmp_path / "weak_report" / "design.md").exists()
    assert "W_covers_samples" in err and "warning: written although" in err


# --------------------------------------------------------------------------- 8
def test_8_reproduce_steps_0_writes_nothing(tmp_path, capsys, monkeypatch):
    import lbnmpc.reproduce
    from lbnmpc.reproduce import reproduce

    out = tmp_path / "res"
    _one_error(capsys, main(["reproduce", "--steps", "0", "--out", str(out)]),
               "argument --steps: must be an integer >= 1, got 0")
    assert not out.exists()
    # The library checks before any work as well.
    monkeypatch.setattr(lbnmpc.reproduce, "design_from_spec", _never)
    for steps in (0, -3, True, 2.5):
        with pytest.raises(ValueError, match="steps must be an integer >= 1"):
            reproduce(out, steps=steps, progress=False)
    taken = tmp_path / "file"
    taken.write_text("")
    with pytest.raises(OSError, match="exists and is not a folder"):
        reproduce(taken, steps=5, progress=False)
    assert not out.exists()


# --------------------------------------------------------------------------- 9
def test_9_large_horizon_is_refused_at_once(tmp_path, capsys):
    import time

    out = tmp_path / "big.lbn"
    t0 = time.perf_counter()
    rc = main(["design", str(_spec(tmp_path, N="100000")), "-o", str(out), "--quiet"])
    assert time.perf_counter() - t0 < 10
    _one_error(capsys, rc, "design.N: must be between 1 and 1000", "got 100000")
    assert not out.exists()
    _one_error(capsys, main(["design", str(_spec(tmp_path, N="true")), "-o", str(out)]),
               "design.N: expected int, got True")


def test_9_design_refuses_bool_and_huge_N(arm):
    from lbnmpc.design import MAX_HORIZON, design

    for N in (True, False, 1.0, MAX_HORIZON + 1, 0):
        with pytest.raises(ValueError, match="N must be"):
            design(arm, np.eye(4), np.eye(2), N, verify=False)


# --------------------------------------------------------------------------- 10
def test_10_region_lower_above_upper_names_the_key(tmp_path, capsys):
    region = "{ lower = [1.0, -1.5, -0.5, -0.5], upper = [0.0, 1.5, 0.5, 0.5] }"
    _one_error(capsys, main(["design", str(_spec(tmp_path, W_region_x=region)), "-o",
                             str(tmp_path / "d.lbn")]),
               "design.W_region_x: lower > upper in component 0 (q1)")
    assert not (tmp_path / "d.lbn").exists()


def test_10_zero_Q_names_the_spec_key(tmp_path, capsys):
    line = _one_error(capsys, main(["design", str(_spec(tmp_path, Q="0.0")), "-o",
                                    str(tmp_path / "d.lbn"), "--quiet"]),
                      "design.Q = 0 weights no state", "make design.Q positive definite")
    assert "choose another K" not in line
    assert not (tmp_path / "d.lbn").exists()


def test_10_infinite_Q_is_refused_without_a_warning(tmp_path, capsys, recwarn):
    line = _one_error(capsys, main(["design", str(_spec(tmp_path, Q="inf")), "-o",
                                    str(tmp_path / "d.lbn")]), "design.Q: must be finite")
    assert "RuntimeWarning" not in line
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


@pytest.mark.parametrize("argv, needle", [
    (["--noise", "-1e-3"], "argument --noise: must be finite and >= 0, got -1e-3"),
    (["--noise=-1e-3"], "argument --noise: must be finite and >= 0, got -1e-3"),
    (["--noise", "nan"], "argument --noise: must be finite and >= 0"),
    (["--seed", "-1"], "argument --seed: must be an integer >= 0, got -1"),
    (["--steps", "0"], "argument --steps: must be an integer >= 1, got 0"),
])
def test_10_simulate_options_name_the_flag(designed, tmp_path, capsys, argv, needle):
    out = tmp_path / "sim"
    _one_error(capsys, main(["simulate", str(designed), "--out", str(out), *argv]), needle)
    assert not out.exists()


# --------------------------------------------------------------------------- 11
def test_11_help_shows_defaults_and_the_exit_codes():
    parser = cli.build_parser()
    top = parser.format_help()
    assert "exit codes" in top and 'error: <what and where>' in top
    for code in ("0 ", "1 ", "2 ", "3 ", "4 ", "130 "):
        assert f"\n  {code}" in top
    subs = parser._subparsers._group_actions[0].choices
    assert "(default: 20000)" in subs["verify"].format_help()
    assert "(default: 300)" in subs["campaign"].format_help()
    assert "(default: tracking)" in subs["simulate"].format_help()
    design_help = " ".join(subs["design"].format_help().split())
    assert "-o design.lbn writes design_report/" in design_help
    assert "<output>_report" not in design_help


def test_11_simulate_says_where_it_wrote_and_accepts_the_old_name(designed, tmp_path,
                                                                    capsys):
    out = tmp_path / "sim"
    rc = main(["simulate", str(designed), "--scenario", "regulation", "--steps", "5",
               "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert f"to {out}/" in captured.out.splitlines()[-1]
    assert "deprecated" in captured.err and "--scenario stabilize" in captured.err
    assert json.loads((out / "metrics.json").read_text())["steps"] == 5
    # A log (stderr is no terminal here) gets plain progress lines, no carriage returns.
    assert "\r" not in captured.err
    assert [ln for ln in captured.err.splitlines() if ln.startswith("[simulate]")] == [
        "[simulate] lbnmpc 5/5"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries


def test_11_plain_progress_keeps_what_a_terminal_shows():
    import io

    buf = io.StringIO()
    stream = cli._PlainProgress(buf)
    for k in range(1, 4):
        stream.write(f"\r[run] {k}/3")
    stream.write("\n")
    stream.write("warning: one line\r\n")
    stream.close_line()
    assert buf.getvalue() == "[run] 3/3\nwarning: one line\n"


def test_11_margins_print_with_ge_0_holds(designed, capsys):
    assert main(["verify", str(designed), "--samples", "200"]) == 0
    out = capsys.readouterr().out
    m = re.search(r"smallest margin 1 − V_f\(x\+\)/α = (\S+) \(>= 0 holds\)", out)
    assert m and float(m.group(1)) >= 0
    assert "<= 0 holds" not in out


def test_11_campaign_accepts_stabilize(designed, tmp_path, capsys, monkeypatch):
    import lbnmpc.campaign as cm

    seen = {}

    def fake(design, n_runs, **kw):
        seen.update(kw)
        raise KeyboardInterrupt  # stop here; the mapping is what is tested

    monkeypatch.setattr(cm, "campaign", fake)
    out = tmp_path / "c"
    rc = main(["campaign", str(designed), "--scenario", "stabilize", "--runs", "2",
               "--out", str(out)])
    assert rc == EXIT_INTERRUPTED
    assert seen["scenario"] in cm.SCENARIOS and seen["scenario"] != "tracking"
    assert "deprecated" not in capsys.readouterr().err


# --------------------------------------------------------------------------- campaign
def test_campaign_ctrl_c_says_what_was_saved(designed, tmp_path, capsys, monkeypatch):
    import lbnmpc.campaign as cm

    out = tmp_path / "c"

    def interrupted(design, n_runs, **kw):
        Path(kw["out_dir"]).mkdir(parents=True, exist_ok=True)
        lines = [json.dumps({"index": 0}), json.dumps({"index": 3}),
                 json.dumps({"index": 1, "failed": True}), '{"index": 4, "cut']
        (Path(kw["out_dir"]) / "runs.jsonl").write_text("\n".join(lines))
        raise KeyboardInterrupt

    monkeypatch.setattr(cm, "campaign", interrupted)
    rc = main(["campaign", str(designed), "--runs", "5", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == EXIT_INTERRUPTED == 130
    assert err.splitlines() == [f"interrupted: 2 of 5 runs saved in {out}; rerun the same "
                                f"command to resume"]
    # The library's own CampaignInterrupted carries the count.
    def library_interrupt(design, n_runs, **kw):
        raise cm.CampaignInterrupted(7, Path(kw["out_dir"]), n_runs)

    monkeypatch.setattr(cm, "campaign", library_interrupt)
    assert main(["campaign", str(designed), "--runs", "9", "--out", str(out)]) == 130
    assert capsys.readouterr().err.startswith(f"interrupted: 7 of 9 runs saved in {out}")


def test_campaign_option_and_lock_errors_are_user_errors(designed, tmp_path, capsys,
                                                          monkeypatch):
    import lbnmpc.campaign as cm

    out = tmp_path / "c"

    def bad_option(design, n_runs, **kw):
        raise ValueError("x0_spread must have 1 or 4 entries, got 3")

    monkeypatch.setattr(cm, "campaign", bad_option)
    _one_error(capsys, main(["campaign", str(designed), "--out", str(out)]),
               "campaign: --x0-spread must have 1 or 4 entries")
    def locked(design, n_runs, **kw):
        o = Path(kw["out_dir"])
        raise cm.CampaignLockedError(o, o / ".lock", {"pid": 4242, "host": "h"})

    monkeypatch.setattr(cm, "campaign", locked)
    _one_error(capsys, main(["campaign", str(designed), "--out", str(out)]),
               f"{out} is in use by another campaign")
    _one_error(capsys, main(["campaign", str(designed), "--runs", "0", "--out", str(out)]),
               "argument --runs: must be an integer >= 1, got 0")
    _one_error(capsys, main(["campaign", str(designed), "--x0-spread", "-0.1", "--out",
                             str(out)]), "argument --x0-spread: must be finite and >= 0")


# --------------------------------------------------------------------------- internal
def test_internal_errors_keep_their_traceback(designed, tmp_path, monkeypatch):
    import lbnmpc.spec

    def bug(*args, **kwargs):
        return np.zeros(-1)  # numpy's ValueError: a missing check, i.e. a bug

    monkeypatch.setattr(lbnmpc.spec, "simulate_from_spec", bug)
    with pytest.raises(ValueError, match="negative dimensions"):
        main(["simulate", str(designed), "--out", str(tmp_path / "s")])
    assert not (tmp_path / "s").exists()


def test_traceback_on_request(designed, tmp_path, monkeypatch):
    monkeypatch.setenv(cli.TRACEBACK_ENV, "1")
    with pytest.raises(OSError):
        main(["verify", str(tmp_path / "missing.lbn")])
    assert os.environ[cli.TRACEBACK_ENV] == "1"
