"""Where Lemma 1's terminal step fails on a shipped design: the smallest change of one knob
that makes it hold, measured by a re-design (issue 23).

For each shipped design whose robust terminal check fails with the defaults (the two-link
arm, the cart-pole and the quadrotor of ``examples/*.toml``, and a chain of three
pendula), one knob at a time is changed in increasing steps and the design redone:

* ``N``: the horizon × 0.5, 0.75, 1.5, 2 (a longer one shrinks the tube's last gap
  ``E_{N−1}`` and grows the tube, a shorter one the reverse);
* ``Theta``: the parameter box's margins beyond θ0 and the true θ shrunk to 50 %, 25 %,
  0 % (at 0 the smallest box the simulation allows: W shrinks with it);
* ``tube``: the contraction tube with its own terminal set (``tube="contraction"``);
* ``Theta_width``: the whole parameter box shrunk around θ0 to 0.5 … 0.01 of its width
  (the true θ its midpoint), with the robust terminal polytope (``terminal_set =
  "polytope"``, a 60 s budget for its search): the model error W shrinks with it.

Criterion fixed before the run: a row says "holds at <knob value>" only when the
re-design's ``robust_terminal`` check holds (its label says how it is established); the
first value in the order above is reported, with the binding margin of the default
design and of every try. Where no try holds, the row says so ("no" with the best margin).

Writes ``docs/results/terminal_knobs.json`` and ``.md``; ``tests/test_terminal_knobs.py``
re-designs one row and compares. Run: ``python examples/terminal_knobs.py`` (≈ 2 min).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"
SPECS = ("two_link", "cart_pole", "quadrotor")


def cases() -> list[tuple[str, dict]]:
    """(name, case): a spec dict, or ``{"chain": m, "kw": design keywords}`` (no spec
    plant: only its default is designed)."""
    from lbnmpc.spec import load_spec

    out = [(f"examples/{n}.toml", {"spec": load_spec(ROOT / "examples" / f"{n}.toml")})
           for n in SPECS]
    out.append(("pendulum_chain(3)", {"chain": 3, "kw": {"Q": 10.0, "R": 1.0, "N": 10}}))
    return out


def redesign(case: dict, knob: str | None = None, value=None) -> dict:
    """Design ``case`` with one knob changed (:func:`lbnmpc.knobs.redesign`); the robust
    terminal check's verdict."""
    from lbnmpc.knobs import KnobTry
    from lbnmpc.knobs import redesign as knob_redesign

    if "spec" in case:
        return asdict(knob_redesign(case["spec"], knob, value))
    if knob is not None:
        raise ValueError("the chain has no spec: only its default is designed")
    from lbnmpc.design import design
    from lbnmpc.plants.chain import pendulum_chain

    t0 = time.perf_counter()
    plant = pendulum_chain(case["chain"])
    kw = dict(case["kw"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(plant, kw.pop("Q") * np.eye(plant.nx), kw.pop("R") * np.eye(plant.nu),
                   kw.pop("N"), verification=False)
    rob = d.diagnostics["checks"]["robust_terminal"]
    return asdict(KnobTry(None, None, True, bool(rob["holds"]), rob.get("margin"),
                          rob.get("label", "")[:200], time.perf_counter() - t0,
                          float(np.max((d.W.ub - d.W.lb) / 2))))


def row(name: str, case: dict) -> dict:
    """Every try of :func:`lbnmpc.knobs.knob_search` for a spec case."""
    from lbnmpc.knobs import knob_search

    if "spec" not in case:
        base = redesign(case)
        return {"design": name, "default": base, "tries": [], "first_that_holds": None}
    r = knob_search(case["spec"], on_try=lambda t: print(
        f"  {name}: {t.change()}: {t.verdict()} ({t.seconds:.1f} s)", file=sys.stderr))
    return {"design": name, **r.to_dict()}


def _fmt(t: dict) -> str:
    if not t["designs"]:
        return "does not design"
    m = t.get("margin")
    mtxt = "" if m is None else f", margin {m:.3g}"
    return ("holds" if t["holds"] else "fails") + mtxt


def _change(f: dict) -> str:
    from lbnmpc.knobs import KnobTry

    return KnobTry(f["knob"], f["value"], True, True, None, "", 0.0).change()


def table(rows: list[dict]) -> str:
    lines = ["| design | default | N × 0.5 / 0.75 / 1.5 / 2 | Θ margins 50 / 25 / 0 % | "
             "contraction tube | Θ width × 0.5 … 0.01 around θ0 (polytope) | smallest "
             "change that holds |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        by = {k: [t for t in r["tries"] if t["knob"] == k]
              for k in ("N", "Theta", "tube", "Theta_width")}
        cells = ["; ".join(f"{t['value']}: {_fmt(t)}" for t in by[k]) or "—" for k in by]
        f = r["first_that_holds"]
        if r["default"].get("holds"):
            first = "— (holds with the defaults)"
        else:
            first = "none of these" if f is None else _change(f)
        lines.append(f"| {r['design']} | {_fmt(r['default'])} | " + " | ".join(cells)
                     + f" | {first} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    t0 = time.perf_counter()
    rows = [row(n, c) for n, c in cases()]
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    doc = {"command": "python examples/terminal_knobs.py", "commit": commit,
           "criterion": __doc__.split("Criterion fixed before the run: ")[1].split("\n\n")[0],
           "rows": rows, "seconds": time.perf_counter() - t0}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "terminal_knobs.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    (OUT / "terminal_knobs.md").write_text(table(rows))
    print(table(rows))


if __name__ == "__main__":
    main()
