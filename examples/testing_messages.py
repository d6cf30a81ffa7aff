"""Write what the assertions of :mod:`lbnmpc.testing` report on the README's pendulum.

The page "Testing your design" (``docs/user-guide/testing.md``) includes these files
rather than quoting numbers typed by hand:

* ``docs/results/guide/testing-outcomes.txt`` — every check of the five assertions on the
  README's pendulum (the contraction tube) and on its remainder-tube variant: name, label,
  margin;
* ``docs/results/guide/testing-W-failure.txt`` — the message of ``assert_error_in_W`` on
  the pendulum redesigned with W shrunk 10 %;
* ``docs/results/guide/testing-tube-failure.txt`` — the message of
  ``assert_tube_contains`` on the pendulum with every tube section scaled by 0.9.

``tests/test_testing.py`` fails when the files differ from what today's code prints.

Usage::

    python examples/testing_messages.py [--check]
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

from guarantee_table import readme_pendulum  # noqa: E402 - the README's design, one copy

import lbnmpc.testing as lt  # noqa: E402
from lbnmpc.design import design  # noqa: E402
from lbnmpc.design_options import WOptions  # noqa: E402
from lbnmpc.sets import Box  # noqa: E402

OUT = ROOT / "docs" / "results" / "guide"
SEED = 1


def shrunk_W(d, factor: float = 0.9):
    """``d`` redesigned with W shrunk by ``factor`` (its tube and tightening follow)."""
    rx, ru = d.W_region
    return design(d.plant, d.Q, d.R, d.N, verification=False,
                  W=WOptions(bound=Box(factor * d.W.lb, factor * d.W.ub), region_x=rx,
                             region_u=ru))


def message(fn, d, **kw) -> str:
    """The AssertionError message of ``fn(d)`` (it must fail)."""
    try:
        fn(d, seed=SEED, **kw)
    except AssertionError as exc:
        return str(exc)
    raise RuntimeError(f"{fn.__name__} did not fail")


def outputs() -> dict[str, str]:
    """File name → content."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = readme_pendulum(verification=False)
        dr = readme_pendulum(tube="remainder", verification=False)
        small = shrunk_W(d)
    lines = []
    for title, dd in (("the README's pendulum (tube='auto': the contraction tube)", d),
                      ("the README's pendulum, tube='remainder'", dr)):
        lines.append(f"{title}:")
        checks = [lt.assert_terminal_invariant, lt.assert_error_in_W, lt.assert_tube_contains]
        if dd.remainder is not None:
            checks.append(lt.assert_remainder_in_R)
        outs = [o for fn in checks for o in fn(dd, seed=SEED)]
        outs += lt.assert_tightening_recomputed(dd)
        lines += [f"  {o.name} — {o.label}; margin {o.margin:.3g}" for o in outs]
    thin = replace(d, tube=tuple(0.9 * T for T in d.tube))
    return {"testing-outcomes.txt": "\n".join(lines) + "\n",
            "testing-W-failure.txt": message(lt.assert_error_in_W, small) + "\n",
            "testing-tube-failure.txt": message(lt.assert_tube_contains, thin) + "\n"}


def main(argv: list[str] | None = None) -> int:
    """Write the files (or, with ``--check``, report those that differ: exit 1)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare, do not write")
    args = ap.parse_args(argv)
    stale = []
    for name, text in outputs().items():
        path = OUT / name
        if args.check:
            if not path.exists() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.relative_to(ROOT)}")
    if stale:
        print("differ from today's output: " + ", ".join(stale))
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
