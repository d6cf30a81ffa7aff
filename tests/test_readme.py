"""The README's commands and example are the real ones."""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
RESULTS_PAGE = (ROOT / "docs" / "measured-results.md").read_text()
THEORY = (ROOT / "docs" / "theory.md").read_text()


def test_ci_runs_the_readme_test_command_verbatim():
    blocks = re.findall(r"```\n(.*?)\n```", README, flags=re.S)
    test_cmd = next(b for b in blocks if "pytest" in b).strip()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in ci


def test_readme_quick_start_has_two_commands():
    quick = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    cmds = re.findall(r"```\n(.*?)\n```", quick, flags=re.S)
    assert len(cmds) == 2 and "lbnmpc reproduce" in cmds[0] and "pytest" in cmds[1]


def test_readme_example_runs(tmp_path, monkeypatch):
    code = re.search(r"```python\n(.*?)\n```", README, flags=re.S).group(1)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(code, "README example", "exec"), ns)
    m = ns["result"].metrics()
    assert m["state_violations"] == 0 and m["fallbacks"] == 0
    assert (tmp_path / "pendulum.lbn").exists()


def test_binding_campaign_page_matches_its_results_file():
    import json

    res = json.loads((ROOT / "docs" / "results" / "campaign_binding.json").read_text())
    sec = RESULTS_PAGE.split("## A campaign in which the constraints bind", 1)[1].split(
        "\n## ")[0]
    viol = res["runs_with_state_violation"] + res["runs_with_input_violation"]
    assert f"| **{viol} / {res['runs']}** |" in sec
    assert f"| {100 * res['share_margin_below_0.01']:.0f} % |" in sec
    assert f"| {res['min_state_margin']:.1e} (the solver back-off) |" in sec
    assert f"| {res['runs_model_error_outside_W']} / {res['steps_without_guarantee']} |" in sec
    mut = res["mutated_W_shrunk_10pct"]
    assert (f"{mut['runs_with_state_violation']} / {mut['runs']} runs leave X (margin "
            f"{mut['min_state_margin']:.2g})".replace("-", "−") in sec)
    assert res["guarantee_held"] and res["binding"] and res["mutation_caught"]


def _generator():
    from conftest import load_example

    return load_example("update_readme_results")


def test_generated_blocks_match_their_files():
    mod = _generator()
    seen = set()
    for page in mod.PAGES:
        text = page.read_text()
        for name, path in mod.BLOCKS.items():
            begin, end = mod.block(name)
            if begin not in text:
                continue
            seen.add(name)
            inside = text.split(begin, 1)[1].split(end, 1)[0].strip()
            assert inside == mod.first_table(path.read_text()).strip(), (
                f"{page.name}: block {name} differs from {path.name}: run "
                f"python examples/update_readme_results.py")
        assert mod.render(text) == text
    assert seen == set(mod.BLOCKS), f"blocks on no page: {set(mod.BLOCKS) - seen}"


def test_generated_table_files_are_what_the_results_give():
    # the derived tables (speed table, front-page numbers) are up to date with the files
    mod = _generator()
    assert (mod.RESULTS / "performance_table.md").read_text() == mod.performance_table()
    assert (mod.RESULTS / "at_a_glance.md").read_text() == mod.at_a_glance()


def test_speed_table_holds_every_published_benchmark_row():
    import json

    mod = _generator()
    table = mod.performance_table()
    published = sorted((ROOT / "docs" / "results").glob("bench_*.json"))
    for path in published:
        data = json.loads(path.read_text())
        assert data["command"].startswith(f"python benchmarks/{path.stem}.py"), path.name
        for r in data["summary"]:
            assert f"| {mod._cell(r['what'])} | {mod._cell(r['measured'])} |" in table


def test_theory_design_numbers_match_the_reproduce_summary():
    import json

    d = json.loads((ROOT / "docs" / "results" / "reproduce" / "summary.json").read_text())
    alpha = d["design"]["alpha"]
    assert f"α = {alpha:.4g}" in THEORY


def test_theory_W_halfwidth_matches_the_reproduce_summary():
    import json

    d = json.loads((ROOT / "docs" / "results" / "reproduce" / "summary.json").read_text())
    w = d["design"]["W_halfwidths"][3]
    assert f"W's half-width on q̇2, {w:.2g} rad/s" in THEORY


def test_guarantee_table_matches_a_fresh_design():
    """The README's guarantee table is what the code establishes today: the README's
    pendulum (the cheapest row) designed afresh gives the stored row."""
    from conftest import load_example

    mod = load_example("guarantee_table")
    stored = json.loads((ROOT / "docs" / "results" / "guarantee.json").read_text())
    old = next(r for r in stored["rows"] if r["design"] == "the README's pendulum")
    new = json.loads(json.dumps(mod.row("the README's pendulum", mod.readme_pendulum())))
    for key in ("checks_hold", "checks", "failed", "by_kind", "robust_terminal", "N"):
        assert new[key] == old[key], (key, new[key], old[key])
    assert new["alpha"] == pytest.approx(old["alpha"], rel=1e-6)
    assert (ROOT / "docs" / "results" / "guarantee.md").read_text().startswith(
        mod.table(stored["rows"]))
