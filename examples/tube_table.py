"""The two tubes side by side: per built-in plant, the share of each bound's room left at
stage N with the remainder tube and with the contraction tube, the design time of each,
and which one ``tube="auto"`` (the default) picked.

Writes ``docs/results/tubes.json`` and ``docs/results/tubes.md``; ``tests/test_tubes_table``
re-designs one row and fails when the file differs. Run: ``python examples/tube_table.py``
(a few minutes on 2 cores).

Criteria fixed before the run (issue 24): the CSTR at ±10 K designs with the defaults; the
pendulum at |q| <= 2.5 designs without the remainder tube's retry. Each row says whether it
designs, and with what.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"
SPECS = ("two_link", "cart_pole", "quadrotor", "cstr")


def cases():
    """(name, plant, design keywords) of every row."""
    from lbnmpc.plants import cstr, pendulum
    from lbnmpc.sets import Box
    from lbnmpc.spec import load_spec

    out = []
    for name in SPECS:
        spec = load_spec(ROOT / "examples" / f"{name}.toml")
        out.append((f"`examples/{name}.toml`", spec))
    wide = pendulum().replace(X=Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0])))
    out.append(("pendulum, q in ±2.5 rad", (wide, dict(Q=np.eye(2), R=0.1, N=10))))
    for band in (5.0, 10.0):
        out.append((f"CSTR, ±{band:g} K", (cstr(temperature_band=band),
                                           dict(Q=np.diag([100.0, 10.0]),
                                                R=1 / 20000 ** 2, N=20))))
    return out


def shares(d) -> dict[str, float]:
    """Share of each bound's room (from x_e, u_e) left at stage N, by the bound's text."""
    from lbnmpc.tubes.tightening import row_text

    out = {}
    tg = d.tightening
    for S0, SN, c, names in ((tg.X[0], tg.X[-1], d.plant.x_e, d.plant.state_names),
                             (tg.U[0], tg.U[-1], d.plant.u_e, d.plant.input_names)):
        room = S0.h - S0.H @ c
        left = (SN.h - SN.H @ c) / room
        for i in range(S0.H.shape[0]):
            out[row_text(S0.H[i], S0.h[i], names)] = float(left[i])
    return out


def one(name: str, case, tube: str) -> dict:
    from lbnmpc.design import design
    from lbnmpc.spec import design_from_spec

    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if isinstance(case, dict):
                spec = json.loads(json.dumps(case))
                spec["design"]["tube"] = tube
                spec["design"]["verify"] = False
                d = design_from_spec(spec)
            else:
                plant, kw = case
                d = design(plant, tube=tube, verification=False, **kw)
    except ValueError as exc:
        return {"tube": tube, "designs": False, "seconds": time.perf_counter() - t0,
                "error": " ".join(str(exc).split())[:240]}
    sh = shares(d)
    bind = min(sh, key=sh.get)
    tw = d.diagnostics.get("tube_weights") or {}
    rep = d.diagnostics.get("tube") or {}
    return {"tube": tube, "designs": True, "seconds": time.perf_counter() - t0,
            "kind": rep.get("kind"), "reason": rep.get("reason"),
            "retried": bool(tw.get("retried_after_divergence")), "shares": sh,
            "binding": bind, "binding_share": sh[bind],
            "robust_terminal": bool(d.diagnostics["checks"]["robust_terminal"]["holds"])
            if "robust_terminal" in d.diagnostics["checks"] else None,
            "terminal": (d.diagnostics.get("checks", {}).get("robust_terminal") or {})
            .get("terminal_set"),
            "rho": None if d.contraction is None else d.contraction.rho}


def cell(r: dict) -> str:
    if not r["designs"]:
        return f"none ({r['error'][:70]}…)"
    extra = " after the retry" if r.get("retried") else ""
    return (f"{100 * r['binding_share']:.1f} % ({r['binding']}){extra}, "
            f"{r['seconds']:.2f} s")


def table(rows: list[dict]) -> str:
    lines = ["| plant | remainder tube: least share left at N (bound), time | contraction "
             "tube: least share left at N (bound), time | `tube=\"auto\"` picks | Lemma 1's "
             "terminal step with auto |", "|---|---|---|---|---|"]
    for row in rows:
        a = row["auto"]
        pick = (f"{a['kind']} ({a['seconds']:.2f} s)" if a["designs"]
                else f"none: {a['error'][:60]}…")
        rob = ("—" if not a["designs"] else
               f"holds ({a['terminal']})" if a["robust_terminal"] else "no")
        lines.append(f"| {row['name']} | {cell(row['remainder'])} | "
                     f"{cell(row['contraction'])} | {pick} | {rob} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    t0 = time.perf_counter()
    rows = []
    for name, case in cases():
        row = {"name": name}
        for tube in ("remainder", "contraction", "auto"):
            row[tube] = one(name, case, tube)
        rows.append(row)
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "tubes.json").write_text(json.dumps(
        {"command": "python examples/tube_table.py", "rows": rows,
         "seconds": time.perf_counter() - t0}, indent=2) + "\n")
    (OUT / "tubes.md").write_text(table(rows))
    print(table(rows))


if __name__ == "__main__":
    main()
