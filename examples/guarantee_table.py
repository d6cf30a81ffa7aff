"""What the shipped designs establish: every check of every shipped spec, by label.

Designs each spec of ``examples/*.toml`` and the README's pendulum with the defaults and
writes ``docs/results/guarantee.json`` and ``docs/results/guarantee.md``: per design, which
checks hold and how each is established (exact, certified, sampled), and whether Lemma 1's
terminal step (the robust terminal conditions: recursive feasibility) holds, with its
binding number; where it fails, the re-designs with Θ shrunk around θ0 that
``python examples/terminal_knobs.py`` measured (run it first) say which smallest change of
that knob makes it hold. The README's guarantee sentence and
table are filled from this file by ``python examples/update_readme_results.py``;
``tests/test_readme.py`` fails when they differ. Run: ``python examples/guarantee_table.py``
(about three minutes on 2 cores).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"
SPECS = ("two_link", "cart_pole", "quadrotor", "cstr")


def readme_pendulum(**options):
    """The README's 20-line example, designed as there (``options`` go to ``design``:
    ``tube="remainder"`` gives the remainder tube and its terminal polytope)."""
    from lbnmpc import Plant
    from lbnmpc.design import design
    from lbnmpc.design_options import WOptions

    plant = Plant.from_continuous(
        lambda x, u, th: [x[1], -np.sin(x[0]) - th[0] * x[1] + u[0]], nx=2, nu=1, Ts=0.05,
        ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]), theta_true=[0.4],
        X=([-1, -2], [1, 2]), U=([-2], [2]), name="README pendulum")
    return design(plant, Q=np.eye(2), R=0.1, N=10, W=WOptions(region_x=([-1, -1], [1, 1])),
                  **options)


def kind(label: str) -> str:
    """``exact``, ``certified`` or ``sampled`` from a check's label."""
    low = label.lower()
    for k in ("exact", "certified", "sampled"):
        if low.startswith(k) or f"({k}" in low:
            return k
    return "sampled" if "sampled" in low else ("certified" if "certified" in low else
                                                "exact" if "exact" in low else "other")


def row(name: str, d) -> dict:
    checks = d.diagnostics["checks"]
    rob = checks["robust_terminal"]
    premises = {k: v for k, v in checks.items() if k != "robust_terminal"}
    by_kind: dict[str, list[str]] = {}
    for k, v in premises.items():
        by_kind.setdefault(kind(v["label"]), []).append(k)
    return {"design": name, "plant": d.plant.name, "N": d.N,
            "checks_hold": sum(bool(v["holds"]) for v in premises.values()),
            "checks": len(premises), "failed": [k for k, v in premises.items()
                                                if not v["holds"]],
            "by_kind": by_kind, "robust_terminal": bool(rob["holds"]),
            "robust_label": rob["label"], "alpha": rob.get("alpha"),
            "alpha_needed": rob.get("alpha_needed"),
            "terminal_set": rob.get("terminal_set", "ellipsoid"),
            "polytope": d.diagnostics.get("terminal_polytope"),
            "rpi": d.diagnostics.get("tube", {}).get("candidates", {}).get("rpi")}


def _ellipsoid_why(r: dict) -> str:
    """Why the ellipsoid was not the terminal set: α short of the contraction bound, or
    (α enough) the reason the robust check's label gives."""
    if not r["alpha"] >= r["alpha_needed"]:
        return f"the ellipsoid's α = {r['alpha']:.4g} vs {r['alpha_needed']:.4g} needed"
    label = r["robust_label"]
    # "... (the ellipsoid fails: <why>); the terminal set of ..." (<why> has parentheses)
    why = label.split("the ellipsoid fails: ", 1)[-1].split("); ", 1)[0].rstrip(")")
    while why.count("(") > why.count(")"):
        why += ")"
    return (f"the ellipsoid's α = {r['alpha']:.4g} meets the {r['alpha_needed']:.4g} "
            f"needed, but {why}")


def table(rows: list[dict]) -> str:
    lines = ["| design | premise checks hold | exact | certified | sampled | Lemma 1's "
             "terminal step (recursive feasibility) |", "|---|---|---|---|---|---|"]
    for r in rows:
        k = r["by_kind"]
        poly = r.get("polytope") or {}
        if r["robust_terminal"] and r["terminal_set"] == "polytope":
            rob = (f"holds, certified: robust invariant polytope ({poly['n_rows']} rows, "
                   f"index {poly['index']}); {_ellipsoid_why(r)}")
        elif r["robust_terminal"] and r["terminal_set"] == "contraction":
            rob = ("holds, certified: the contraction tube's own terminal set (its metric's "
                   "ellipsoid, robust and (ii) by the Jacobian hull)")
        elif r["robust_terminal"]:
            rob = "holds (ellipsoid)"
        else:
            att = poly.get("attempts") or []
            outcomes = ", ".join(sorted({a["outcome"] for a in att}))
            tried = (f"; no robust polytope ({outcomes} at box scales {att[0]['scale']:g}–"
                     f"{att[-1]['scale']:g})" if att else "")
            rpi = r.get("rpi") or {}
            if rpi and not rpi.get("exists", True):
                why = rpi["error"].removeprefix("design: ").removeprefix("tube='rpi': ")
                tried += (f"; tube-MPC initial constraint (tube='rpi'): "
                          f"{why.split(' (half-widths')[0][:110]}")
            elif rpi and rpi.get("robust_terminal"):
                tried += (f"; holds with the tube-MPC initial constraint (tube='rpi', "
                          f"re-designed: {100 * rpi['left_share']:.1f} % of the room left)")
            elif rpi:
                tried += "; tube-MPC initial constraint (tube='rpi'): its terminal step fails"
            rob = (f"**no**: α = {r['alpha']:.4g}, the contraction bound needs "
                   f"{r['alpha_needed']:.4g}{tried}")
            kn = r.get("knobs") or []
            ok = [k for k in kn if k["holds"]]
            if ok:
                no = [f"{k['theta_factor']:g}" for k in kn if not k["holds"]]
                rob += (f"; holds (certified polytope, box scale {ok[0]['box_scale']:g}) with "
                        f"Θ shrunk to {ok[0]['theta_factor']:g}× its width around θ0 "
                        f"(re-designed" + (f"; not at {', '.join(no)}" if no else "") + ")")
            elif kn:
                factors = ", ".join(f"{k['theta_factor']:g}" for k in kn)
                rob += (f"; not with Θ shrunk to {factors}× its width "
                        f"(re-designed; at {kn[-1]['theta_factor']:g}: "
                        f"{kn[-1]['label'][:90]})")
        lines.append(f"| {r['design']} (N = {r['N']}) | {r['checks_hold']} of {r['checks']} "
                     f"| {len(k.get('exact', []))} | {len(k.get('certified', []))} | "
                     f"{len(k.get('sampled', []))} | {rob} |")
    return "\n".join(lines) + "\n"


def sentence(rows: list[dict]) -> str:
    n_rob = sum(r["robust_terminal"] for r in rows)
    n_poly = sum(r["robust_terminal"] and r["terminal_set"] == "polytope" for r in rows)
    n_ct = sum(r["robust_terminal"] and r["terminal_set"] == "contraction" for r in rows)
    sampled = sorted({c for r in rows for c in r["by_kind"].get("sampled", [])})
    fixed = [(r["design"], k["theta_factor"]) for r in rows if not r["robust_terminal"]
             for k in (r.get("knobs") or [])[-1:] if k["holds"]]
    knobs = ("" if not fixed else "; where it fails it holds, by a certified polytope, with "
             "Θ shrunk around θ0 (re-designed): " + ", ".join(
                 f"{name} to {f:g}× its width" for name, f in fixed))
    return (f"On the {len(rows)} shipped designs every premise check holds in "
            f"{sum(r['checks_hold'] == r['checks'] for r in rows)} of {len(rows)}; the "
            f"checks {', '.join(f'`{c}`' for c in sampled)} are sampled, not certified, "
            f"with the defaults; Lemma 1's terminal step (recursive feasibility) holds on "
            f"{n_rob} of {len(rows)} ({n_poly} by a certified robust invariant terminal "
            f"polytope, `terminal_set = \"auto\"`; {n_ct} by the contraction tube's own "
            f"terminal set, `tube = \"auto\"`){knobs}. Where it does not, the constraints "
            "are met while the online problem stays feasible, and a step without a feasible "
            "tightened plan is reported, never silent.")


def knobs_of(design: str) -> list[dict]:
    """The re-designs with Θ shrunk around θ0 that ``python examples/terminal_knobs.py``
    measured for ``design`` (its ``Theta_width`` knob; run it first): one entry per
    factor, smallest change first, up to the first that holds."""
    doc = json.loads((OUT / "terminal_knobs.json").read_text())
    row = next((r for r in doc["rows"] if f"`{r['design']}`" == design), None)
    if row is None:
        return []
    return [{"theta_factor": t["value"], "holds": bool(t.get("holds")),
             "box_scale": t.get("box_scale"), "seconds": t["seconds"],
             "label": t.get("label") or t.get("error", "")}
            for t in row["tries"] if t["knob"] == "Theta_width"]


def main() -> None:
    from lbnmpc.spec import design_from_spec, load_spec

    t0 = time.perf_counter()
    rows = []
    for name in SPECS:
        spec = load_spec(ROOT / "examples" / f"{name}.toml")
        d = design_from_spec(spec)
        rows.append(row(f"`examples/{name}.toml`", d))
        if not rows[-1]["robust_terminal"]:
            rows[-1]["knobs"] = knobs_of(rows[-1]["design"])
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    rows.append(row("the README's pendulum", readme_pendulum()))
    text = sentence(rows)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "guarantee.json").write_text(json.dumps(
        {"command": "python examples/guarantee_table.py", "rows": rows, "sentence": text,
         "seconds": time.perf_counter() - t0}, indent=2) + "\n")
    (OUT / "guarantee.md").write_text(table(rows) + "\n" + text + "\n")
    print(table(rows) + "\n" + text)


if __name__ == "__main__":
    main()
