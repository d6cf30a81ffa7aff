"""Copy the generated result tables into README.md (between their markers).

Run after ``lbnmpc reproduce --out docs/results/reproduce``:
``python examples/update_readme_results.py``. ``tests/test_readme.py`` fails whenever a
block in the README differs from the file it comes from, so the README cannot go stale.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: marker name -> the file whose first markdown table fills the block
BLOCKS = {"reproduce-claims": ROOT / "docs" / "results" / "reproduce" / "claims.md"}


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
    path = ROOT / "README.md"
    new = render(path.read_text())
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(new)
    tmp.replace(path)


if __name__ == "__main__":
    main()
