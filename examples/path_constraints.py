"""A nonlinear path constraint that binds: the cart-pole's load kept inside its track.

The cart-pole (:func:`lbnmpc.plants.cart_pole`) with ``|p + l sin φ| <= 0.6`` m — the
load's horizontal position, a nonlinear constraint (rows ``load_right``, ``load_left``)
— and its equilibrium 0.4 m from the center, 0.2 m from the right wall; the shipped
spec's Q, R and N. Writes ``docs/results/path_constraints.json`` and ``.md``:

* the design: the certified offsets ``c_N`` of the two rows, the share of their room
  left, the terminal box scale, α, the design time;
* an adversarial closed loop (θ at the vertex of Θ pushing toward the nearest bound or
  path row, W-vertex errors, :func:`lbnmpc.simulation.adversarial_disturbance`) from a
  grid of starts moving toward the wall; starts whose first step is not guaranteed are
  skipped (outside the criteria);
* the tube's statement on the plans that bind: the largest g over the true states the
  tube admits around them (``x̄_k + e``, ``ū_k + K_tube e``, e at vertices of ``T_k``);
* the same with the tightening removed (offsets zero: the mutant).

Criteria, fixed before the run: 0 path and state violations and 0 steps without the
guarantee with the tightening; at least one run whose plan comes within 1 % of a
tightened path bound (it binds); the tube-admitted g <= 1e-9 on the binding plans; the
mutant has > 0 path violations and its binding plans admit g > 1e-3.
Run: ``python examples/path_constraints.py`` (about a minute).
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results"

Q_CP = np.diag([1.0, 10.0, 1.0, 1.0])
R_CP = 0.1
N_CP = 20
WALL = 0.6          # |p + l sin φ| <= WALL [m]
X_E = 0.4           # the cart's equilibrium position [m]
#: Starts left of, at and right of x_e, moving toward the wall.
STARTS = [[X_E + dp, 0.0, v, 0.0] for dp in (-0.05, 0.0, 0.05, 0.1)
          for v in (0.2, 0.3, 0.4, 0.5, 0.6)]
STEPS = 40


def plant():
    """The cart-pole near its right wall."""
    from lbnmpc.plants import cart_pole

    return cart_pole(load_limit=WALL).replace(x_e=[X_E, 0.0, 0.0, 0.0])


def make_design(samples: int = 20000):
    """The design (the shipped spec's Q, R, N; the toolkit's defaults otherwise)."""
    from lbnmpc import design
    from lbnmpc.design_options import VerifyOptions

    return design(plant(), Q_CP, R_CP, N_CP, verification=VerifyOptions(samples=samples))


def without_tightening(d):
    """The mutant: the path constraints' offsets set to zero."""
    pt = d.path_tightening
    return replace(d, path_tightening=replace(pt, offsets=0.0 * pt.offsets))


def tube_admitted_g(d, plans, seed: int = 1, n_vertices: int = 64) -> float:
    """Largest g over the true states the tube admits around the plans (x̄_k + e,
    ū_k + K_tube e, e at random vertices of T_k), k = 1..N − 1."""
    rng = np.random.default_rng(seed)
    g, K = d.plant.constraints.evaluate, d.K_tube
    worst = -np.inf
    for xn, un in plans:
        for k in range(1, d.N):
            T = d.tube[k]
            e = rng.choice([-1.0, 1.0], (n_vertices, T.G.shape[1])) @ T.G.T + T.c
            worst = max(worst, float(np.max(g(xn[k] + e, un[k] + e @ K.T))))
    return worst


def campaign(d, starts=STARTS, steps: int = STEPS) -> dict[str, Any]:
    """The adversarial regulation campaign of the module docstring on design ``d``."""
    from lbnmpc import LBNMPC, simulate
    from lbnmpc.simulation import adversarial_disturbance

    p = d.plant
    pol = adversarial_disturbance(d, theta=p.theta_true)
    ctrl = LBNMPC(d, soft="terminal")
    out: dict[str, Any] = dict(starts=len(starts), runs=0, steps=0, path_violations=0,
                               state_violations=0, without_guarantee=0, binding_runs=0,
                               min_path_margin=np.inf, plans=[])
    room = -d.path_tightening.g_e
    for x0 in starts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ctrl.reset()
            ctrl.step(x0, 0)
            if not ctrl.history[-1].guaranteed:
                continue  # an infeasible start: outside the criteria
            r = simulate(ctrl, x0, steps, disturbance=pol)
        m = r.metrics()
        out["runs"] += 1
        out["steps"] += steps
        out["path_violations"] += m["path_violations"]
        out["state_violations"] += m["state_violations"]
        out["without_guarantee"] += m["steps_without_guarantee"]
        if m["min_path_margin"] < out["min_path_margin"]:
            out["worst_run"] = r  # the run closest to (or furthest past) the wall
        out["min_path_margin"] = min(out["min_path_margin"], m["min_path_margin"])
        bind = -np.inf
        for h in ctrl.history[-steps:]:
            xn, un = np.asarray(h.x_nominal), np.asarray(h.u_plan)
            rows = (p.constraints.evaluate(xn[1:-1], un[1:])
                    + d.path_tightening.offsets[1:-1])
            b = float(np.max(rows / room))
            if b > -0.01:
                out["plans"].append((xn, un))
            bind = max(bind, b)
        out["binding_runs"] += int(bind > -0.01)
    return out


def summary(res: dict[str, Any], d) -> dict[str, Any]:
    """The campaign's numbers (JSON), with the tube-admitted g on its binding plans."""
    out = {k: v for k, v in res.items() if k not in ("plans", "worst_run")}
    out["binding_plans"] = len(res["plans"])
    out["tube_admitted_g"] = tube_admitted_g(d, res["plans"]) if res["plans"] else None
    return out


def render(doc: dict[str, Any]) -> str:
    """The Markdown table of ``doc`` (docs/results/path_constraints.md)."""
    dz, c, m = doc["design"], doc["campaign"], doc["mutant"]
    rows = [
        "| | with the tightening | tightening removed (mutant) |",
        "|---|---|---|",
        f"| feasible starts (of {c['starts']}) | {c['runs']} | {m['runs']} |",
        f"| closed-loop steps | {c['steps']} | {m['steps']} |",
        f"| steps with the load outside the track | {c['path_violations']} | "
        f"{m['path_violations']} |",
        f"| steps outside X | {c['state_violations']} | {m['state_violations']} |",
        f"| steps without the guarantee | {c['without_guarantee']} | "
        f"{m['without_guarantee']} |",
        f"| smallest margin of the load to the wall [m] | {c['min_path_margin']:.4g} | "
        f"{m['min_path_margin']:.4g} |",
        f"| runs whose plan came within 1 % of a tightened path bound | "
        f"{c['binding_runs']} | {m['binding_runs']} |",
        f"| largest g the tube admits around those plans [m] | "
        f"{_g(c['tube_admitted_g'])} | {_g(m['tube_admitted_g'])} |",
    ]
    head = (f"Cart-pole, load kept in the track `|p + l sin φ| <= {doc['wall']}` m, "
            f"equilibrium p = {doc['x_e']} m; N = {dz['N']}. Certified offsets at stage N: "
            + ", ".join(f"{n} {v:.4g} m ({100 * s:.1f} % of its room left)"
                        for n, v, s in zip(dz["names"], dz["c_N"], dz["left_share"],
                                           strict=True))
            + f"; terminal box scale {dz['terminal_scale']:g}, α = {dz['alpha']:.4g}; design "
            f"{dz['seconds']:.2f} s. Verdict (criteria in the file): "
            + ("**holds**" if doc["criteria_hold"] else "**fails**") + ".")
    return head + "\n\n" + "\n".join(rows) + "\n"


def _g(v) -> str:
    return "–" if v is None else f"{v:.3g}"


def criteria(doc: dict[str, Any]) -> bool:
    """The criteria of the module docstring, on the file's numbers."""
    c, m = doc["campaign"], doc["mutant"]
    return (c["path_violations"] == 0 and c["state_violations"] == 0
            and c["without_guarantee"] == 0 and c["binding_runs"] >= 1
            and c["tube_admitted_g"] is not None and c["tube_admitted_g"] <= 1e-9
            and m["path_violations"] > 0 and m["tube_admitted_g"] is not None
            and m["tube_admitted_g"] > 1e-3)


def plot(d, res: dict[str, Any], res0: dict[str, Any], path: Path) -> None:
    """The load's position in the worst run of each campaign, against the wall and the
    stage-1 tightened bound: the design stays inside, the mutant crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ln = 0.3  # the cart-pole's pole length (cart_pole's default)
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    for r, lab, st in ((res["worst_run"], "with the tightening", "-"),
                       (res0["worst_run"], "tightening removed (mutant)", "--")):
        load = r.x[:, 0] + ln * np.sin(r.x[:, 1])
        ax.plot(r.t, load, st, lw=1.6,
                label=f"{lab}: start p = {r.x[0, 0]:.2f} m, ṗ = {r.x[0, 2]:.1f} m/s")
    ax.axhline(WALL, color="tab:red", lw=1.2, label=f"the wall (p + l sin φ = {WALL} m)")
    ax.axhline(X_E, color="0.5", lw=0.8, ls=":", label=f"equilibrium (p = {X_E} m)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("load position p + l sin φ [m]")
    ax.set_title("the run of each campaign closest to the wall (adversarial model error)",
                 fontsize=10)
    ax.grid(alpha=0.3)
    fig.legend(*ax.get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8.5,
               frameon=False)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    t0 = time.perf_counter()
    d = make_design()
    t_design = time.perf_counter() - t0
    pt = d.path_tightening
    doc: dict[str, Any] = {
        "wall": WALL, "x_e": X_E, "criteria": __doc__.split("Criteria, fixed before the run: ")
        [1].split("\nRun:")[0].replace("\n", " "),
        "design": {"N": d.N, "names": list(pt.names), "c_N": pt.offsets[-1].tolist(),
                   "left_share": pt.left_share().tolist(),
                   "terminal_scale": pt.terminal_scale, "alpha": float(d.alpha),
                   "seconds": t_design, "label": pt.label,
                   "checks": {k: bool(v["holds"]) for k, v in d.diagnostics["checks"].items()
                              if k.startswith("path")}},
    }
    res = campaign(d)
    doc["campaign"] = summary(res, d)
    d0 = without_tightening(d)
    res0 = campaign(d0)
    doc["mutant"] = summary(res0, d0)
    doc["criteria_hold"] = criteria(doc)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "path_constraints.json").write_text(json.dumps(doc, indent=1) + "\n")
    (OUT / "path_constraints.md").write_text(render(doc))
    plot(d, res, res0, OUT / "path_constraints.png")
    print(render(doc))


if __name__ == "__main__":
    main()
