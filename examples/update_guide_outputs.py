"""Regenerate the command output quoted in the user guide, and refill its blocks.

The page "A new plant in one try" (``docs/user-guide/your-plant.md``) quotes what
``lbnmpc design`` prints for the cart-pole and the CSTR specs, and the refusal of the CSTR
in a ±10 K window. Each quote sits between ``<!-- guide-output:NAME:start -->`` and
``<!-- guide-output:NAME:end -->``; this script designs the specs in-process (the same
``design_from_spec`` the CLI calls), writes each output to
``docs/results/guide/NAME.txt`` and copies it into the page. ``tests/test_guide_outputs.py``
fails when the page differs from the files, or the files from what today's code prints.

Usage::

    python examples/update_guide_outputs.py [--check]
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
import warnings
from collections.abc import Callable
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lbnmpc.spec import design_from_spec, load_spec  # noqa: E402

PAGE = ROOT / "docs" / "user-guide" / "your-plant.md"
OUT = ROOT / "docs" / "results" / "guide"

#: The summary lines the page quotes for the cart-pole (by their start).
CART_POLE_KEYS = ("* terminal:", "* terminal gain", "* tube gain", "* W (model error)",
                  "* remainder half-widths", "* check tightened_nonempty",
                  "* check robust_terminal")
#: The CSTR window the page shows refused (plant options of ``examples/cstr.toml``).
CSTR_WIDE = {"temperature_band": 10.0, "concentration_band": 0.2}


@cache
def _design(name: str, wide: bool = False):
    spec = load_spec(ROOT / "examples" / f"{name}.toml")
    if wide:
        spec["plant"].update(CSTR_WIDE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design_from_spec(spec, progress=False)


def cart_pole_summary() -> str:
    """The key lines of the cart-pole design's summary."""
    lines = _design("cart_pole").summary().splitlines()
    return "\n".join(ln for ln in lines if ln.startswith(CART_POLE_KEYS))


def cart_pole_feasibility() -> str:
    """The cart-pole's feasibility report."""
    return _design("cart_pole").feasibility.to_text()


def cstr_feasibility() -> str:
    """The default CSTR's feasibility report."""
    return _design("cstr").feasibility.to_text()


def cstr_refusal() -> str:
    """The error the CSTR design raises in the ±10 K, ±0.2 mol/L window (wrapped)."""
    try:
        _design("cstr", wide=True)
    except Exception as exc:  # the spec layer wraps the design's error: show the cause
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        return textwrap.fill(f"{type(cause).__name__}: {cause}", width=92)
    raise RuntimeError("the wide CSTR window designed: the guide's refusal is out of date")


BLOCKS: dict[str, Callable[[], str]] = {
    "cart-pole-summary": cart_pole_summary,
    "cart-pole-feasibility": cart_pole_feasibility,
    "cstr-refusal": cstr_refusal,
    "cstr-feasibility": cstr_feasibility,
}


def block_pattern(name: str) -> re.Pattern[str]:
    """The page's block ``name``: markers, a ``text`` fence and the quoted output."""
    return re.compile(rf"(<!-- guide-output:{name}:start -->\n```text\n)(.*?)(\n```\n"
                      rf"<!-- guide-output:{name}:end -->)", re.S)


def page_blocks(text: str) -> dict[str, str]:
    """The quoted output of every block of the page (KeyError for a missing one)."""
    out = {}
    for name in BLOCKS:
        m = block_pattern(name).search(text)
        if m is None:
            raise KeyError(f"{PAGE.name} has no block guide-output:{name}")
        out[name] = m.group(2)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="only compare (exit 1 when the page or a file is out of date)")
    a = ap.parse_args(argv)
    fresh = {name: fn() for name, fn in BLOCKS.items()}
    text = PAGE.read_text()
    stale = [n for n, v in page_blocks(text).items() if v != fresh[n]]
    stale += [f"{n}.txt" for n, v in fresh.items()
              if not (OUT / f"{n}.txt").exists() or (OUT / f"{n}.txt").read_text() != v + "\n"]
    if a.check:
        print("up to date" if not stale else f"out of date: {', '.join(stale)}")
        return 1 if stale else 0
    OUT.mkdir(parents=True, exist_ok=True)
    for name, value in fresh.items():
        (OUT / f"{name}.txt").write_text(value + "\n")
        text = block_pattern(name).sub(lambda m, v=value: m.group(1) + v + m.group(3), text)
    PAGE.write_text(text)
    print(f"wrote {len(fresh)} outputs to {OUT.relative_to(ROOT)} and refilled "
          f"{PAGE.relative_to(ROOT)}" + (f" (changed: {', '.join(stale)})" if stale else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
