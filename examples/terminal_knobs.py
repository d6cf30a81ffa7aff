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

import copy
import json
import subprocess
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"
SPECS = ("two_link", "cart_pole", "quadrotor")
N_FACTORS = (0.5, 0.75, 1.5, 2.0)
THETA_SHARES = (0.5, 0.25, 0.0)
THETA_WIDTHS = (0.5, 0.25, 0.1, 0.05, 0.03, 0.01)
#: Time budget of each ``Theta_width`` re-design's polytope search (the default is 5 s).
POLYTOPE_SECONDS = 60.0


def cases() -> list[tuple[str, dict]]:
    """(name, case): a spec dict, or ``{"chain": m, "kw": design keywords}``."""
    from lbnmpc.spec import load_spec

    out = [(f"examples/{n}.toml", {"spec": load_spec(ROOT / "examples" / f"{n}.toml")})
           for n in SPECS]
    out.append(("pendulum_chain(3)", {"chain": 3, "kw": {"Q": 10.0, "R": 1.0, "N": 10}}))
    return out


def _theta_box(lo, hi, theta0, theta_true, share: float):
    """The box ``[a − s (a − lo), b + s (hi − b)]`` with ``[a, b]`` the hull of θ0 and
    the true θ: its margins beyond them shrunk to the share s."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    a = np.minimum(theta0, theta_true)
    b = np.maximum(theta0, theta_true)
    return a - share * (a - lo), b + share * (hi - b)


def _width_box(lo, hi, theta0, f: float):
    """Θ shrunk around θ0 to the share f of its width, and its midpoint."""
    lo, hi, th0 = (np.asarray(v, float) for v in (lo, hi, theta0))
    nl, nh = th0 - f * (th0 - lo), th0 + f * (hi - th0)
    return nl, nh, (nl + nh) / 2


def redesign(case: dict, knob: str | None = None, value=None) -> dict:
    """Design ``case`` with one knob changed; the robust terminal check's verdict."""
    from lbnmpc.design import design
    from lbnmpc.design_options import TerminalOptions
    from lbnmpc.plants.chain import pendulum_chain
    from lbnmpc.sets import Box
    from lbnmpc.spec import design_from_spec

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if "spec" in case:
                spec = copy.deepcopy(case["spec"])
                spec["design"]["verify"] = False
                if knob == "N":
                    spec["design"]["N"] = int(round(spec["design"]["N"] * value))
                elif knob == "Theta":
                    pl = spec["plant"]
                    lo, hi = _theta_box(pl["theta_box"]["lower"], pl["theta_box"]["upper"],
                                        np.asarray(pl["theta_nominal"], float),
                                        np.asarray(pl["theta_true"], float), value)
                    pl["theta_box"] = {"lower": lo.tolist(), "upper": hi.tolist()}
                elif knob == "tube":
                    spec["design"]["tube"] = value
                elif knob == "Theta_width":
                    pl = spec["plant"]
                    lo, hi, mid = _width_box(pl["theta_box"]["lower"],
                                             pl["theta_box"]["upper"], pl["theta_nominal"],
                                             value)
                    pl["theta_box"] = {"lower": lo.tolist(), "upper": hi.tolist()}
                    pl["theta_true"] = mid.tolist() if mid.size > 1 else float(mid[0])
                    spec["design"]["terminal_set"] = "polytope"
                    spec["design"]["polytope_seconds"] = POLYTOPE_SECONDS
                d = design_from_spec(spec)
            else:
                plant = pendulum_chain(case["chain"])
                kw = dict(case["kw"])
                if knob == "N":
                    kw["N"] = int(round(kw["N"] * value))
                elif knob == "Theta":
                    tb = plant.theta_box
                    plant = plant.replace(theta_box=Box(*_theta_box(
                        tb.lb, tb.ub, plant.theta_nominal, plant.theta_true, value)))
                elif knob == "tube":
                    kw["tube"] = value
                elif knob == "Theta_width":
                    tb = plant.theta_box
                    lo, hi, mid = _width_box(tb.lb, tb.ub, plant.theta_nominal, value)
                    plant = plant.replace(theta_box=Box(lo, hi), theta_true=mid)
                    kw["terminal"] = TerminalOptions(set="polytope",
                                                     polytope_seconds=POLYTOPE_SECONDS)
                d = design(plant, kw.pop("Q") * np.eye(plant.nx), kw.pop("R") * np.eye(plant.nu),
                           kw.pop("N"), verify=False, **kw)
    except ValueError as exc:
        return {"knob": knob, "value": value, "designs": False,
                "seconds": time.perf_counter() - t0,
                "error": " ".join(str(exc).split())[:200]}
    rob = d.diagnostics["checks"]["robust_terminal"]
    return {"knob": knob, "value": value, "designs": True, "holds": bool(rob["holds"]),
            "margin": rob.get("margin"), "label": rob.get("label", "")[:200],
            "terminal_set": rob.get("terminal_set"), "tube": d.diagnostics["tube"]["kind"],
            "W_max_half_width": float(np.max((d.W.ub - d.W.lb) / 2)),
            "box_scale": (d.diagnostics.get("terminal_polytope") or {}).get("scale"),
            "seconds": time.perf_counter() - t0}


def row(name: str, case: dict) -> dict:
    base = redesign(case)
    tries: list[dict] = []
    found = None
    if base.get("holds"):
        return {"design": name, "default": base, "tries": tries, "first_that_holds": None}
    for knob, values in (("N", N_FACTORS), ("Theta", THETA_SHARES), ("tube", ("contraction",)),
                         ("Theta_width", THETA_WIDTHS)):
        for v in values:
            t = redesign(case, knob, v)
            tries.append(t)
            if t.get("holds"):
                found = found or t
                break  # the smallest value of this knob; the next knob
    return {"design": name, "default": base, "tries": tries,
            "first_that_holds": None if found is None else {"knob": found["knob"],
                                                             "value": found["value"]}}


def _fmt(t: dict) -> str:
    if not t["designs"]:
        return "does not design"
    m = t.get("margin")
    mtxt = "" if m is None else f", margin {m:.3g}"
    return ("holds" if t["holds"] else "fails") + mtxt


def _change(f: dict) -> str:
    return {"N": f"N × {f['value']}", "Theta": f"Θ margins {100 * f['value']:g} %",
            "tube": f"tube = {f['value']}",
            "Theta_width": f"Θ width × {f['value']} around θ0"}[f["knob"]]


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
