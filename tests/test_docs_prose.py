"""The Markdown pages themselves (issue 27), without Sphinx: no formula that Markdown splits,
no link to a page or section that does not exist, no number in prose that no results file
holds. Each check is shown catching a planted defect.

* **Split formulas.** A line inside a ``$...$``, ``$$...$$``, ``\\(...\\)`` or ``\\[...\\]``
  span that begins with ``- ``, ``* ``, ``+ ``, ``1. `` or ``#`` is read by Markdown as a
  list item or a heading: the formula is cut in two.
* **Links.** ``[text](page.md#anchor)``, ``[text](#anchor)``, ``{ref}`label``` and
  ``{doc}`page``` must name an existing page and, for an anchor, a heading of that page
  (MyST's slug of headings up to ``myst_heading_anchors`` of ``docs/conf.py``) or an
  explicit ``(label)=`` target; a ``{ref}`` needs such a target.
* **Numbers.** In ``README.md``, ``docs/*.md`` and ``docs/user-guide/*.md``, a number with
  at least three significant digits, or with a unit ``ms``/``µs``/``s``/``×``/``%``,
  outside code, math, links and the generated blocks (``<!-- name:begin`` …
  ``<!-- name:end -->``, written by the ``examples/update_*`` scripts), must be a value of
  a file under ``docs/results/`` (or ``docs/generated/``), rounded as printed (for a time
  also in another unit, for a percentage also as a fraction) — or be in
  :data:`ALLOWED_NUMBERS` with its reason. A four-digit year (1900–2099) is not a result.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: Typed numbers that are not results, each with its reason (page, number as printed).
ALLOWED_NUMBERS: dict[tuple[str, str], str] = {
    ("docs/security.md", "512"): "lbnmpc.design_file.MAX_DOCUMENT_BYTES is 512 MiB, a "
                                 "constant of the code (asserted below), not a measurement",
    ("docs/theory.md", "1189"): "the pole of the paper's printed K (a property of the paper's "
                                "numbers); examples/compare_paper_terminal.py prints it",
    ("docs/theory.md", "27.79"): "the α the level search returned before it kept the "
                                 "violating directions (no results file holds an old "
                                 "search's output); tests/test_terminal.py refutes that "
                                 "α at 27.7914 and pins the 4e-5",
}


# ----------------------------------------------------------------------------- reading
def _blank(match: re.Match) -> str:
    return re.sub(r"[^\n]", " ", match.group())


def without_code(text: str, inline: bool = True) -> str:
    """``text`` with fenced blocks (and inline code) blanked, line numbers kept."""
    out, fence = [], None
    for line in text.split("\n"):
        s = line.strip()
        if fence:
            fence = None if s.startswith(fence) else fence
            out.append("")
            continue
        if m := re.match(r"(`{3,}|~{3,})", s):
            fence = m.group(1)
            out.append("")
            continue
        out.append(line)
    out = "\n".join(out)
    return re.sub(r"`[^`\n]*`", _blank, out) if inline else out


MATH = re.compile(r"\$\$.+?\$\$|(?<![\\$])\$(?!\$)(?:(?!\n\s*\n).)+?(?<![\\$])\$(?!\$)"
                  r"|\\\(.+?\\\)|\\\[.+?\\\]", re.S)


def prose(text: str) -> str:
    """The running text: code, generated blocks, comments, math and link targets blanked."""
    lines, generated = [], False
    for line in without_code(text).split("\n"):
        s = line.strip()
        if re.match(r"<!-- [\w:-]+:(begin|start)\b", s):
            generated = True
        elif re.match(r"<!-- [\w:-]+:end\b", s):
            generated = False
            line = ""
        lines.append("" if generated else line)
    out = "\n".join(lines)
    for pattern in (r"<!--.*?-->", MATH.pattern, r"\]\([^)]*\)"):
        out = re.sub(pattern, _blank, out, flags=re.S)
    return out


# ----------------------------------------------------------------------------- formulas
LIST_OR_HEADING = re.compile(r"\s*([-*+]\s|\d+[.)]\s|#)")


def split_formulas(text: str) -> list[tuple[int, str]]:
    """``(line, text)`` of every line inside a math span that Markdown would split."""
    code_free = without_code(text)
    bad = []
    for m in MATH.finditer(code_free):
        first = code_free.count("\n", 0, m.start()) + 1
        for j, line in enumerate(m.group().split("\n")[1:], 1):
            if LIST_OR_HEADING.match(line):
                bad.append((first + j, line.strip()))
    return bad


# ----------------------------------------------------------------------------- links
def heading_levels() -> int:
    conf = (DOCS / "conf.py").read_text()
    return int(re.search(r"^myst_heading_anchors\s*=\s*(\d+)", conf, re.M).group(1))


def _title(heading: str) -> str:
    """The text MyST slugs: inline code kept, link text kept, emphasis marks dropped."""
    t = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    t = t.replace("`", "").replace("*", "")
    return re.sub(r"(?<!\w)_+|_+(?!\w)", "", t)


def slugify(title: str) -> str:
    """mdit_py_plugins' slug (MyST's default): lower case, spaces to '-', the rest of the
    punctuation dropped."""
    return re.sub(r"[^\w\u4e00-\u9fff\- ]", "", title.lower().replace(" ", "-"))


def targets(text: str, levels: int) -> set[str]:
    """Heading slugs (with MyST's ``-1``, ``-2`` for repeats) and ``(label)=`` targets."""
    found: set[str] = set(re.findall(r"^\(([\w.:-]+)\)=\s*$", text, re.M))
    slugs: set[str] = set()
    for m in re.finditer(r"^(#{1,6})\s+(.*?)\s*#*\s*$", without_code(text, False), re.M):
        if len(m.group(1)) > levels:
            continue
        slug = base = slugify(_title(m.group(2)))
        i = 1
        while slug in slugs:
            slug, i = f"{base}-{i}", i + 1
        slugs.add(slug)
    return found | slugs


def notebook_markdown(path: Path) -> str:
    cells = json.loads(path.read_text())["cells"]
    return "\n\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")


def page_text(path: Path) -> str:
    return notebook_markdown(path) if path.suffix == ".ipynb" else path.read_text()


def resolve(page: Path, target: str) -> Path:
    """A link target of ``page`` as a file; docs/examples/notebooks is the docs build's
    link to notebooks/ (made by ``lbnmpc_docs.link_notebooks``)."""
    path = (DOCS / target.lstrip("/")) if target.startswith("/") else page.parent / target
    parts = path.resolve().parts
    link = (DOCS / "examples" / "notebooks").parts
    if parts[:len(link)] == link and not (DOCS / "examples" / "notebooks").exists():
        path = ROOT / "notebooks" / Path(*parts[len(link):])
    return path


def broken_links(pages: dict[Path, str], levels: int) -> list[str]:
    """Every link of ``pages`` (path -> text) to a missing page, section or label."""
    labels = set().union(*(targets(t, 0) for t in pages.values()))
    bad = []

    def page_of(page: Path, target: str) -> Path | None:
        path = resolve(page, target)
        for cand in (path, path.with_suffix(".md"), path.with_suffix(".ipynb")):
            if cand.is_file() or cand in pages:
                return cand
        return None

    for page, text in pages.items():
        body = without_code(text)
        for m in re.finditer(r"\{(ref|doc)\}`([^`]+)`", without_code(text, inline=False)):
            target = re.search(r"<([^>]+)>\s*$", m.group(2))
            target = target.group(1) if target else m.group(2)
            if m.group(1) == "ref" and target not in labels:
                bad.append(f"{page.name}: {{ref}} {target!r} names no (label)= target")
            if m.group(1) == "doc" and page_of(page, target) is None:
                bad.append(f"{page.name}: {{doc}} {target!r} is no page")
        for m in re.finditer(r"\[[^\]]*\]\(([^)\s]+)\)", body):
            link = m.group(1)
            if re.match(r"[a-z]+:", link):
                continue  # http(s), mailto: not checked here
            path, _, anchor = link.partition("#")
            target = page if not path else page_of(page, path)
            if target is None:
                bad.append(f"{page.name}: link to missing {path!r}")
                continue
            if anchor:
                text_of = pages.get(target)
                if text_of is None and target.suffix in (".md", ".ipynb"):
                    text_of = page_text(target)
                if text_of is None or anchor not in targets(text_of, levels) | labels:
                    bad.append(f"{page.name}: no section {anchor!r} in {target.name}")
    return bad


def doc_pages() -> dict[Path, str]:
    pages = [ROOT / "README.md", *DOCS.rglob("*.md"), *(ROOT / "notebooks").glob("*.ipynb")]
    return {p: page_text(p) for p in pages
            if not {"_build", "generated", "jupyter_execute"} & set(p.parts)}


# ----------------------------------------------------------------------------- numbers
NUMBER = re.compile(r"(?<![\w.\-/])(\d+(?:,\d{3})*(?:\.\d+)?)"
                    r"(\s?(?:ms|µs|us|s|x)\b|\s?[×%])?")
VALUE = re.compile(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def significant(number: str) -> int:
    digits = number.replace(",", "")
    if "." in digits:
        return len(digits.replace(".", "").lstrip("0"))
    return len(digits.lstrip("0").rstrip("0"))


def quoted_numbers(text: str) -> list[tuple[int, str, str]]:
    """``(line, number, unit)`` of the numbers of the prose the rule covers."""
    out = []
    for i, line in enumerate(prose(text).split("\n"), 1):
        for m in NUMBER.finditer(line):
            number, unit = m.group(1), (m.group(2) or "").strip()
            if re.fullmatch(r"(19|20)\d\d", number) and not unit:
                continue  # a year (citations)
            if significant(number) >= 3 or unit:
                out.append((i, number, unit))
    return out


def result_values() -> set[float]:
    values: set[float] = set()
    for folder in (DOCS / "results", DOCS / "generated"):
        for f in folder.rglob("*") if folder.exists() else ():
            if f.is_file() and f.suffix in (".json", ".jsonl", ".md", ".txt", ".csv"):
                values.update(abs(float(v)) for v in VALUE.findall(f.read_text("utf-8")))
    return values


def held(number: str, unit: str, values: set[float]) -> bool:
    x = float(number.replace(",", ""))
    places = len(number.split(".")[1]) if "." in number else 0
    scales = [1.0] + ([1e3, 1e-3, 1e6, 1e-6] if unit in ("ms", "µs", "us", "s") else []) \
        + ([100.0] if unit == "%" else [])
    return any(round(v * s, places) == x for s in scales for v in values)


def unbacked_numbers(name: str, text: str, values: set[float]) -> list[str]:
    return [f"{name}:{line}: {number}{unit}" for line, number, unit in quoted_numbers(text)
            if (name, number) not in ALLOWED_NUMBERS and not held(number, unit, values)]


def prose_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted(DOCS.glob("*.md")),
            *sorted((DOCS / "user-guide").glob("*.md"))]


# ----------------------------------------------------------------------------- tests
def test_no_formula_is_split_by_markdown():
    bad = [f"{p.relative_to(ROOT)}:{line}: {text}" for p in doc_pages() if p.suffix == ".md"
           for line, text in split_formulas(p.read_text())]
    assert not bad, "a formula line Markdown reads as a list item or heading:\n" + "\n".join(bad)


def test_the_formula_check_catches_a_split_formula():
    """Dropping the list-marker pattern (or the multi-line span) makes this fail."""
    text = ("Fine: $a +\n  b$ and $$ x\n= y $$.\n\nSplit: $a\n- b$, and\n"
            "$$ c\n+ d $$ and \\(e\n# f\\).\n\n```\n$x\n- y$\n```\n")
    assert split_formulas(text) == [(6, "- b$"), (8, "+ d $$"), (9, "# f\\)")]


def test_every_link_names_an_existing_page_and_section():
    pages = doc_pages()
    assert len(pages) > 10  # the walk found the pages (a broken walk passes vacuously)
    assert sum(len(re.findall(r"\{doc\}`|\]\((?!https?:)", t)) for t in pages.values()) > 30
    bad = broken_links(pages, heading_levels())
    assert not bad, "\n".join(bad)


def test_the_link_check_catches_a_missing_section_page_and_label(tmp_path):
    """Removing the anchor lookup, the page lookup or the label lookup makes this fail."""
    a, b = tmp_path / "a.md", tmp_path / "b.md"
    pages = {
        a: "# Page A\n\n(my-label)=\n## The `x_e` choice, *why*?\n\n### Deep heading\n",
        b: ("# B\n\nOK: [a](a.md#the-x_e-choice-why), [a](a.md#my-label), [a](#b),\n"
            "{ref}`text <my-label>`, {doc}`a`, [web](https://example.org/#x).\n"
            "Bad: [a](a.md#the-x_e-choice), [c](c.md), {ref}`nope`, {doc}`c`,\n"
            "[a](a.md#deep-heading), [here](#missing).\n\n```\n[code](#ignored)\n```\n"),
    }
    assert broken_links(pages, levels=2) == [
        "b.md: {ref} 'nope' names no (label)= target",
        "b.md: {doc} 'c' is no page",
        "b.md: no section 'the-x_e-choice' in a.md",
        "b.md: link to missing 'c.md'",
        "b.md: no section 'deep-heading' in a.md",
        "b.md: no section 'missing' in b.md",
    ]


def test_myst_slugs_repeat_with_a_suffix():
    assert targets("# Notes\n## Notes\n## Notes\n", 3) == {"notes", "notes-1", "notes-2"}


def test_every_number_in_prose_is_a_result_or_allowed_with_a_reason():
    values = result_values()
    assert len(values) > 1000  # the results were read
    bad = [b for p in prose_pages()
           for b in unbacked_numbers(str(p.relative_to(ROOT)), p.read_text(), values)]
    assert not bad, ("numbers quoted in prose that no file of docs/results holds (generate "
                     "them, or add to ALLOWED_NUMBERS with a reason):\n" + "\n".join(bad))


def test_the_number_check_catches_a_typed_number():
    """Dropping the rounding match or the generated-block exclusion makes this fail."""
    text = ("The step takes 0.123 ms (measured), about 12 % of the budget, in 2013.\n"
            "Code `0.999 ms` and math $4.56 s$ and [link](x_1.234.md) are skipped.\n"
            "<!-- table:begin (generated: do not edit) -->\n| 7.77 ms |\n"
            "<!-- table:end -->\n")
    assert quoted_numbers(text) == [(1, "0.123", "ms"), (1, "12", "%")]
    assert unbacked_numbers("p.md", text, {0.2, 0.5}) == ["p.md:1: 0.123ms", "p.md:1: 12%"]
    assert unbacked_numbers("p.md", text, {0.0001231, 0.12}) == []  # 0.123 ms in s; 12 %


def test_the_allowed_numbers_are_few_quoted_and_the_constant_still_true():
    from lbnmpc.design_file import MAX_DOCUMENT_BYTES

    assert len(ALLOWED_NUMBERS) <= 10 and all(r.strip() for r in ALLOWED_NUMBERS.values())
    for (page, number), _reason in ALLOWED_NUMBERS.items():
        assert number in (ROOT / page).read_text(), (page, number)  # a stale entry
    assert MAX_DOCUMENT_BYTES == 512 * 2**20
