"""Copy the generated result tables into README.md (between their markers).

Run after ``lbnmpc reproduce --out docs/results/reproduce`` and the manipulator campaigns
(their ``summary.json`` copied to ``docs/results/campaign_manipulator/{lbnmpc,ampc}/``):
``python examples/update_readme_results.py``. ``tests/test_readme.py`` fails whenever a
block in the README differs from the file it comes from, so the README cannot go stale.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RESULTS = ROOT / "docs" / "results"

#: marker name -> the file whose first markdown table fills the block
BLOCKS = {"reproduce-claims": RESULTS / "reproduce" / "claims.md",
          "campaign-manipulator": RESULTS / "campaign_manipulator" / "table.md"}


def campaign_table() -> str:
    """The LBNMPC-vs-AMPC table from the two campaigns' ``summary.json``."""
    import json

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


def render(readme: str) -> str:
    """``readme`` with every generated block refilled from its file."""
    for name, path in BLOCKS.items():
        begin, end = block(name)
        head, rest = readme.split(begin, 1)
        _, tail = rest.split(end, 1)
        readme = f"{head}{begin}\n{first_table(path.read_text())}\n{end}{tail}"
    return readme


def main() -> None:
    table = RESULTS / "campaign_manipulator" / "table.md"
    if (RESULTS / "campaign_manipulator" / "ampc" / "summary.json").exists():
        table.write_text(campaign_table())
    path = ROOT / "README.md"
    new = render(path.read_text())
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(new)
    tmp.replace(path)


if __name__ == "__main__":
    main()
