"""The tube-MPC initial constraint on every shipped design: does Lemma 1's terminal step hold?

Designs each spec of ``examples/*.toml`` and the README's pendulum with
``tube="rpi"`` (:mod:`lbnmpc.tube_rpi`: the first nominal state free with
``x − x̄(0) ∈ E``, E robust invariant) and writes ``docs/results/rpi_tube.json`` and
``docs/results/rpi_tube.md``: per design, whether it designs, the robust terminal check
(holds / label), the share of the binding bound E takes, the generators of E and the
design time. The specs' own tube weights are dropped (they tune the remainder tube);
the RPI tube's default gain is used. Criterion fixed before the run: a row counts as
"holds" only when ``checks["robust_terminal"]["holds"]`` and every other premise check
hold.
Run: ``python examples/rpi_table.py``.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"
sys.path.insert(0, str(ROOT / "examples"))


def run_one(name: str, make) -> dict:
    t0 = time.perf_counter()
    try:
        d = make()
    except Exception as exc:  # a refusal is a result: keep its message
        return {"design": name, "designs": False, "seconds": time.perf_counter() - t0,
                "error": " ".join(str(exc).split())[:240]}
    checks = d.diagnostics["checks"]
    rob = checks["robust_terminal"]
    rpi = d.diagnostics["tube"]["candidates"]["rpi"]
    info = d.diagnostics["rpi"]
    others = {k: bool(v["holds"]) for k, v in checks.items() if k != "robust_terminal"}
    return {"design": name, "designs": True, "seconds": time.perf_counter() - t0,
            "robust_terminal": bool(rob["holds"]), "label": rob["label"],
            "premises_hold": all(others.values()), "failed": [k for k, v in others.items()
                                                              if not v],
            "left_share": rpi["left_share"], "generators": info["n_generators"],
            "steps": info["steps"], "alpha": float(d.terminal.alpha), "q": info.get("q")}


def main() -> None:
    from guarantee_table import SPECS, readme_pendulum

    from lbnmpc.design_options import TubeOptions
    from lbnmpc.spec import design_from_spec, load_spec

    rows = []
    for s in SPECS:
        spec = load_spec(ROOT / "examples" / f"{s}.toml")

        def make(spec=spec):
            sp = copy.deepcopy(spec)
            ds = sp.setdefault("design", {})
            ds["tube"] = "rpi"
            # the spec's tube weights are its remainder tube's (gentle over N steps);
            # the RPI tube picks its own stiff default (lbnmpc.tube_rpi)
            for key in ("Q_tube", "R_tube", "tube_gain"):
                ds.pop(key, None)
            return design_from_spec(sp)

        rows.append(run_one(f"examples/{s}.toml", make))
        print(rows[-1], flush=True)
    rows.append(run_one("the README's pendulum",
                        lambda: readme_pendulum(tube=TubeOptions(kind="rpi"))))
    print(rows[-1], flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "rpi_tube.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["| design | designs | Lemma 1's terminal step | premise checks | room of the "
             "binding bound left | generators of E (k) | α | seconds |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if not r["designs"]:
            lines.append(f"| {r['design']} | **no**: {r['error'][:160]} | — | — | — | — | — "
                         f"| {r['seconds']:.1f} |")
            continue
        ok = r["robust_terminal"] and r["premises_hold"]
        lines.append(f"| {r['design']} | yes | {'**holds**' if ok else '**no**'} "
                     f"| {'all hold' if r['premises_hold'] else ', '.join(r['failed'])} "
                     f"| {100 * r['left_share']:.1f} % | {r['generators']} ({r['steps']}) "
                     f"| {r['alpha']:.4g} | {r['seconds']:.1f} |")
    n = sum(r.get("robust_terminal", False) and r.get("premises_hold", False) for r in rows)
    lines.append("")
    lines.append(f"With `tube = \"rpi\"` Lemma 1's terminal step holds on {n} of {len(rows)} "
                 f"shipped designs (criterion: the robust terminal check and every premise "
                 f"check hold).")
    (OUT / "rpi_tube.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
