"""Refill the generated tables of README.md and the docs pages from the result files.

Run after the commands that write ``docs/results/`` (``lbnmpc reproduce --out
docs/results/reproduce``, the manipulator campaigns, ``python
examples/campaign_binding.py``, ``python examples/guarantee_table.py``, ``python
benchmarks/run_all.py``):
``python examples/update_readme_results.py``. Every table between a pair of markers
``<!-- name:begin (generated: do not edit) -->`` … ``<!-- name:end -->`` is rewritten from
its file; ``tests/test_readme.py`` fails whenever a page differs from what this script
would write, so no published number can go stale.
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RESULTS = ROOT / "docs" / "results"

#: marker name -> the file whose first markdown table fills the block
BLOCKS = {"reproduce-claims": RESULTS / "reproduce" / "claims.md",
          "campaign-manipulator": RESULTS / "campaign_manipulator" / "table.md",
          "performance": RESULTS / "performance_table.md",
          "at-a-glance": RESULTS / "at_a_glance.md",
          "guarantee": RESULTS / "guarantee.md",
          "tubes": RESULTS / "tubes.md",
          "terminal-knobs": RESULTS / "terminal_knobs.md",
          "rpi-tube": RESULTS / "rpi_tube.md",
          "solver-table": RESULTS / "solver_table.md"}

#: the pages that hold generated blocks (each block may appear in several)
PAGES = (ROOT / "README.md", ROOT / "docs" / "measured-results.md",
         ROOT / "docs" / "performance.md")

#: the benchmarks in the order of the speed table
BENCHMARKS = ("bench_design", "bench_terminal", "bench_certify", "bench_tubes",
              "bench_estimator", "bench_mpc", "bench_loop", "bench_scale", "bench_campaign")


def campaign_table() -> str:
    """The LBNMPC-vs-AMPC table from the two campaigns' ``summary.json``."""
    folder = RESULTS / "campaign_manipulator"
    s = {v: json.loads((folder / v / "summary.json").read_text())["summary"]
         for v in ("lbnmpc", "ampc")}

    def runs(d, key):
        return f"{d[key]} / {d['n_runs']}"

    rows = [
        ("runs with a state violation", *(f"{runs(s[v], 'runs_with_state_violation')} "
                                          f"({s[v]['state_violations']} steps)" for v in s)),
        ("runs with an input violation", *(runs(s[v], "runs_with_input_violation") for v in s)),
        ("smallest state margin", *(f"{s[v]['min_state_margin']:+.3g}" for v in s)),
        ("runs whose model error left W / whose state left W's region",
         *(f"{s[v]['runs_model_error_outside_W']} / {s[v]['runs_outside_W_region']}"
           for v in s)),
        ("runs with a step without the tube guarantee",
         *(runs(s[v], "runs_without_guarantee") for v in s)),
        ("fallbacks (steps)", *(str(s[v]["fallbacks"]) for v in s)),
        ("mean total cost", *(f"{s[v]['total_cost']['mean']:.3g}" for v in s)),
    ]
    lines = ["| | LBNMPC | AMPC |", "|---|---|---|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _bench(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    return data if isinstance(data.get("summary"), list) else None


def _verdict(holds: bool | None) -> str:
    return "—" if holds is None else ("yes" if holds else "**no**")


def performance_table() -> str:
    """The speed table: every summary row of every ``docs/results/bench_*.json``."""
    lines = ["| what | measured | target | met | command (measured on) |",
             "|---|---|---|---|---|"]
    for name in BENCHMARKS:
        data = _bench(name)
        if data is None:
            continue
        m = data.get("machine", {})
        when = (f"{m.get('date_utc', '?')[:10]}, {m.get('cpus', '?')} cores, load "
                f"{(m.get('loadavg') or [float('nan')])[0]:.1f}")
        for r in data["summary"]:
            lines.append("| " + " | ".join(_cell(c) for c in (
                r["what"], r["measured"], r["target"], _verdict(r["holds"]),
                f"`{data['command']}` ({when})")) + " |")
    return "\n".join(lines) + "\n"


def at_a_glance() -> str:
    """The front page's few numbers, each with the file it is read from."""
    lines = ["| what | measured | from |", "|---|---|---|"]
    rep = RESULTS / "reproduce" / "summary.json"
    if rep.exists():
        claims = json.loads(rep.read_text())["claims"]
        judged = [c for c in claims if c.get("holds") is not None]
        yes = sum(bool(c["holds"]) for c in judged)
        lines.append(f"| the paper's Section 4, re-run (`lbnmpc reproduce`) | {yes} of "
                     f"{len(judged)} claims hold by criteria fixed before the run; the "
                     f"{len(judged) - yes} \"no\" are kept and explained | "
                     "`docs/results/reproduce/summary.json` |")
    camp = RESULTS / "campaign_manipulator"
    if (camp / "ampc" / "summary.json").exists():
        s = {v: json.loads((camp / v / "summary.json").read_text())["summary"]
             for v in ("lbnmpc", "ampc")}
        lines.append(
            f"| 1000 randomized closed loops of the manipulator | LBNMPC: "
            f"{s['lbnmpc']['runs_with_state_violation']} / {s['lbnmpc']['n_runs']} runs "
            f"leave X; AMPC (constraints on the learned model): "
            f"{s['ampc']['runs_with_state_violation']} / {s['ampc']['n_runs']} | "
            "`docs/results/campaign_manipulator/` |")
    bind = RESULTS / "campaign_binding.json"
    if bind.exists():
        b = json.loads(bind.read_text())
        mut = b["mutated_W_shrunk_10pct"]
        lines.append(
            f"| a campaign in which the constraints bind (worst-case model error every step) "
            f"| {b['runs_with_state_violation'] + b['runs_with_input_violation']} / "
            f"{b['runs']} runs violate X or U, {100 * b['share_margin_below_0.01']:.0f} % "
            f"come within 0.01 of X; with W 10 % too small {mut['runs_with_state_violation']}"
            f" / {mut['runs']} leave X | `docs/results/campaign_binding.json` |")
    gua = RESULTS / "guarantee.json"
    if gua.exists():
        g = json.loads(gua.read_text())
        rows = g["rows"]
        n_rob = sum(r["robust_terminal"] for r in rows)
        lines.append(
            f"| what the shipped designs establish (`python examples/guarantee_table.py`) "
            f"| premises hold on {sum(r['checks_hold'] == r['checks'] for r in rows)} of "
            f"{len(rows)} designs (sampled with the defaults: "
            f"{len({c for r in rows for c in r['by_kind'].get('sampled', [])})} kinds of "
            f"check); Lemma 1's terminal step (recursive feasibility) holds on {n_rob} of "
            f"{len(rows)} | `docs/results/guarantee.json` |")
    # the front page's speed numbers: the manipulator's design, the largest design, the
    # default online step on the manipulator and on the largest chain
    picks = (("bench_design", "manipulator"), ("bench_design", "nx = 24"),
             ("bench_mpc", 'solver="auto"'), ("bench_scale", "median, chain nx = 24"))
    for name, key in picks:
        data = _bench(name)
        for r in (data or {}).get("summary", []):
            if key in r["what"]:
                met = "" if r["holds"] is None else f" (target {r['target']}: " \
                    f"{_verdict(r['holds'])})"
                lines.append(f"| {_cell(r['what'])} | {_cell(r['measured'])}{_cell(met)} | "
                             f"`docs/results/{name}.json` |")
                break
    return "\n".join(lines) + "\n"


def first_table(text: str) -> str:
    """The first markdown table (consecutive lines starting with ``|``)."""
    out: list[str] = []
    for line in text.splitlines():
        if line.startswith("|"):
            out.append(line)
        elif out:
            break
    return "\n".join(out)


def block(name: str) -> tuple[str, str]:
    """The begin and end markers of a generated block."""
    return f"<!-- {name}:begin (generated: do not edit) -->", f"<!-- {name}:end -->"


def render(page: str) -> str:
    """``page`` with every generated block it holds refilled from its file."""
    for name, path in BLOCKS.items():
        begin, end = block(name)
        while begin in page:
            head, rest = page.split(begin, 1)
            _, tail = rest.split(end, 1)
            page = f"{head}\0{name}\0\n{first_table(path.read_text())}\n{end}{tail}"
        page = page.replace(f"\0{name}\0", begin)
    return page


def write_sources() -> None:
    """Regenerate the table files that are made from other result files."""
    if (RESULTS / "campaign_manipulator" / "ampc" / "summary.json").exists():
        (RESULTS / "campaign_manipulator" / "table.md").write_text(campaign_table())
    (RESULTS / "performance_table.md").write_text(performance_table())
    (RESULTS / "at_a_glance.md").write_text(at_a_glance())


def main() -> None:
    write_sources()
    for path in PAGES:
        new = render(path.read_text())
        tmp = path.with_suffix(".md.tmp")
        tmp.write_text(new)
        tmp.replace(path)


if __name__ == "__main__":
    main()
