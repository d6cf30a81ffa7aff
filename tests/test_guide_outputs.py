"""The command output quoted in the user guide is what today's code prints.

``examples/update_guide_outputs.py`` designs the guide's specs and writes their output to
``docs/results/guide/``; the page quotes those files. Two checks: the page equals the files
(cheap), and the files equal a fresh run (the four designs, a few seconds).
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def guide():
    from conftest import load_example

    return load_example("update_guide_outputs")


def test_the_page_quotes_the_files(guide):
    blocks = guide.page_blocks(guide.PAGE.read_text())
    assert set(blocks) == set(guide.BLOCKS)
    for name, quoted in blocks.items():
        assert quoted + "\n" == (guide.OUT / f"{name}.txt").read_text(), (
            f"{name}: the page differs from docs/results/guide/{name}.txt; run "
            f"python examples/update_guide_outputs.py")


@pytest.mark.parametrize("name", ["cart-pole-summary", "cart-pole-feasibility",
                                  "cstr-refusal", "cstr-feasibility"])
def test_the_files_are_what_the_code_prints_today(guide, name):
    fresh = guide.BLOCKS[name]()
    assert fresh + "\n" == (guide.OUT / f"{name}.txt").read_text(), (
        f"{name}: the design's output changed; run python examples/update_guide_outputs.py "
        f"and reread the page's prose around it")


def test_a_changed_output_is_caught(guide, tmp_path, monkeypatch):
    # The check itself can fail: a page whose quote differs from the file is reported.
    page = tmp_path / "page.md"
    text = guide.PAGE.read_text().replace("binding: p_dot", "binding: p-dot", 1)
    assert text != guide.PAGE.read_text()
    page.write_text(text)
    monkeypatch.setattr(guide, "PAGE", page)
    assert guide.main(["--check"]) == 1
