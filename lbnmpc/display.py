"""Rich displays for Jupyter: compact HTML tables of the key numbers, small SVG figures.

A cell that ends in a :class:`~lbnmpc.design.Design`, a set (:class:`~lbnmpc.sets.Box`,
:class:`~lbnmpc.sets.Zonotope`, :class:`~lbnmpc.sets.HPolytope`,
:class:`~lbnmpc.sets.Ellipsoid`), a :class:`~lbnmpc.simulation.SimulationResult` or a
:class:`~lbnmpc.campaign.CampaignResult` shows the table built here; their
``_repr_html_`` methods only delegate to this module, and ``repr`` is unchanged.

Every check is shown with its verdict and its label — ``exact``, ``certified`` or
``sampled (n points)`` — as :meth:`Design.summary() <lbnmpc.design.Design.summary>`
reports it. Figures are inline SVG written here (no matplotlib, no backend): a 2-D set is
drawn exactly (an inscribed 200-gon for an ellipsoid), a design in the plane of the two
states it tightens most, a closed loop as its smallest state margin over time.

The functions return HTML fragments (``str``); :func:`set_svg` and :func:`line_svg` are
usable on their own, e.g. ``IPython.display.HTML(set_svg([(X, {}), (S, {})]))``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .sets.html import block as _block
from .sets.html import escape as _e
from .sets.html import fmt, set_html, set_svg, svg_figure, table
from .sets.html import note as _note


def verdict(holds: bool | None) -> str:
    """``holds`` / ``FAILS`` (or ``—`` for None) as coloured HTML."""
    if holds is None:
        return "—"
    return ('<span class="lbn-ok">✓ holds</span>' if holds
            else '<span class="lbn-bad">✗ FAILS</span>')


def _label(name: str, unit: str = "") -> str:
    from .plotting import axis_label

    return axis_label(name, unit)


def _names(kind: str, n: int, plant: Any = None, results: Sequence[Any] = ()
           ) -> list[tuple[str, str]]:
    """``(name, unit)`` of the coordinates, as the figures name them
    (:func:`lbnmpc.plotting.coordinates`, imported here only when a display is built)."""
    from .plotting import coordinates

    return coordinates(kind, n, plant, results)


# ---------------------------------------------------------------------- SVG
def line_svg(t: np.ndarray, y: np.ndarray, xlabel: str = "", ylabel: str = "",
             label: str = "", zero: str | None = None, **kw: Any) -> str:
    """A small SVG line plot of ``y`` over ``t`` (optionally with a labelled zero line).

    Parameters
    ----------
    t, y : ndarray
        Abscissa and ordinate (equal lengths).
    xlabel, ylabel, label : str
        Axis labels and the curve's legend entry.
    zero : str, optional
        Legend entry of a dashed red line at 0.
    **kw
        Passed to :func:`svg_figure`.

    Returns
    -------
    str
    """
    p = np.column_stack([np.asarray(t, float), np.asarray(y, float)])
    p = p[np.all(np.isfinite(p), axis=1)]
    hl = [(0.0, {"label": zero})] if zero is not None else []
    return svg_figure([(p, {"label": label})], xlabel, ylabel, closed=False, hlines=hl,
                      height=kw.pop("height", 110), **kw)


# ---------------------------------------------------------------------- design
def _kind(label: str) -> str:
    low = label.lower()
    for k in ("certified", "exact", "sampled"):
        if low.startswith(k) or low.startswith("not " + k):
            return k
    return "—"


def check_rows(checks: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    """Rows ``(check, verdict HTML, kind, label, margin)`` of a design's checks.

    Parameters
    ----------
    checks : dict
        ``design.diagnostics["checks"]``: name → ``{"holds", "label", "margin", ...}``
        (``margin >= 0`` holds; files written before margins carry a ``"value"``
        instead, shown as it is).

    Returns
    -------
    list of tuple
        ``kind`` is ``exact``, ``certified``, ``sampled`` or ``—`` (a failure whose label
        is its reason).
    """
    rows = []
    for key, val in checks.items():
        if isinstance(val, dict):
            label = str(val.get("label", "?"))
            if "margin" in val:
                num = fmt(val.get("margin"))
                if val.get("meaning") and val.get("margin") is not None:
                    num += f" ({val['meaning']})"
            else:
                num = fmt(val.get("value")) + (" (value)" if val.get("value") is not None
                                               else "")
            rows.append((key, verdict(bool(val.get("holds"))), _kind(label), label, num))
        else:  # files written before checks carried labels
            rows.append((key, _e(val), "—", "unlabelled", "—"))
    return rows


def _design_plane(d: Any) -> tuple[int, int]:
    """The two states whose stage-N tightening is largest relative to X (box rows)."""
    n = d.plant.nx
    if n == 2:
        return (0, 1)
    try:
        hull = d.X_tight[0].interval_hull()
        half = 0.5 * (hull.ub - hull.lb)
        off = np.asarray(d.tightening.offsets_x)[-1]
        H = np.asarray(d.X_tight[0].H)
        rel = np.zeros(n)
        for row, o in zip(H, off, strict=True):
            i = int(np.argmax(np.abs(row)))
            if np.count_nonzero(row) == 1 and half[i] > 0:
                rel[i] = max(rel[i], o / half[i])
        i, j = np.argsort(-rel, kind="stable")[:2]
        return (int(min(i, j)), int(max(i, j)))
    except (ValueError, RuntimeError, IndexError):
        return (n - 2, n - 1)


def design_figure(d: Any, dims: tuple[int, int] | None = None) -> str:
    """SVG of X, the stage-0 and stage-N tightened state sets and Ω in a plane.

    Parameters
    ----------
    d : Design
    dims : (int, int), optional
        Default: the two states the tube tightens most (relative to X).

    Returns
    -------
    str
    """
    from .plotting import stage_set_labels
    from .sets import Ellipsoid

    dims = _design_plane(d) if dims is None else dims
    plant = d.plant
    coords = _names("state", plant.nx, plant)
    labels = stage_set_labels(d, (0, d.N))
    omega = Ellipsoid(np.asarray(d.P), d.alpha, np.asarray(plant.x_e))
    sets = [(plant.X, {"label": "X", "color": "#555", "dash": "4 2"})]
    if d.W_region is not None:
        sets.append((d.X_tight[0], {"label": labels[0], "color": "#1f77b4"}))
    sets += [(d.X_tight[d.N], {"label": labels[d.N], "color": "#ff7f0e"}),
             (omega, {"label": "Ω" if plant.nx == 2 else "Ω projection", "color": "#2ca02c",
                      "fill": "#2ca02c"})]
    return set_svg(sets, dims, _label(*coords[dims[0]]), _label(*coords[dims[1]]))


def design_html(d: Any) -> str:
    """The HTML display of a :class:`~lbnmpc.design.Design`.

    Key numbers (N, Ts, α and what binds it, τ, W, the remainder, the tightening at stage N), every
    check with its verdict and label, and a figure of X, the tightened sets and Ω.

    Parameters
    ----------
    d : Design

    Returns
    -------
    str
    """
    plant = d.plant
    sc = _names("state", plant.nx, plant)
    ic = _names("input", plant.nu, plant)
    level = d.diagnostics.get("level") or {}
    rem = d.diagnostics.get("remainder", {})
    Ts = plant.Ts
    rows: list[tuple[Any, ...]] = [
        ("horizon N", f"{d.N}" + (f" ({fmt(d.N * Ts)} s at Ts = {fmt(Ts)} s)" if Ts else "")),
        ("terminal level α (eq. 9)", fmt(d.alpha, 6)),
    ]
    if level:
        facet = level.get("binding_facet")
        rows.append(("α set by", f"{level.get('binding', '?')}"
                     + (f" ({facet})" if facet else "")))
    rows.append(("τ of eq. (8)", fmt(float(d.terminal.tau))))
    rows.append(("eigenvalues of P", fmt(np.linalg.eigvalsh(np.asarray(d.P)))))
    half = np.asarray(d.W.radius)
    rows.append(("W half-widths (model error)",
                 ", ".join(f"{_label(nm, u)}: {fmt(h)}" for (nm, u), h in
                           zip(sc, half, strict=True))))
    if d.remainder is not None:
        rows.append(("remainder half-widths (" + str(rem.get("label", "?")) + ")",
                     fmt(np.asarray(d.remainder.radius))))
        rows.append(("share of W ⊕ remainder taken by the remainder",
                     fmt(rem.get("share"), 3)))
    elif d.contraction is not None:
        m = d.contraction
        rows.append(("tube", f"contraction: |e|_P <= s_k, ρ = {fmt(m.rho)}, w̄ = "
                             f"{fmt(m.wbar)} ({m.hull.label})"))
    else:
        rows.append(("remainder", "switched off: the paper's ⊕ A_K^j W (sound only for "
                                    "a linear model)"))
    tg = d.tightening
    H = np.asarray(d.X_tight[0].H)
    offs = np.asarray(tg.offsets_x)[-1]
    rows.append((f"state tightening at stage N = {d.N}",
                 ", ".join(_row_text(r, o, sc) for r, o in zip(H, offs, strict=True)
                           if _upper_row(r))))
    Hu = np.asarray(d.U_tight[0].H)
    offu = np.asarray(tg.offsets_u)[-1]
    rows.append((f"input tightening at stage N = {d.N}",
                 ", ".join(_row_text(r, o, ic) for r, o in zip(Hu, offu, strict=True)
                           if _upper_row(r))))
    checks = check_rows(d.diagnostics.get("checks", {}))
    checks.append(("tracking terminal set (Ω at x_r(k))", "heuristic", "—",
                   "not covered by the proof; lbnmpc.terminal.reference_decrease checks "
                   "(ii) along a reference (sampled)", "—"))
    parts = [table(rows, ("quantity", "value")),
             table(checks, ("check", "verdict", "kind", "label", "margin (>= 0 holds)"),
                   raw=(1,))]
    try:
        parts.append(design_figure(d))
    except (ValueError, RuntimeError) as exc:
        parts.append(_note(f"figure unavailable: {exc}"))
    parts.append(_note("d.summary() prints the same as markdown; lbnmpc verify re-runs the "
                       "checks."))
    return _block(f"Design: {plant.name} (nx = {plant.nx}, nu = {plant.nu}, "
                  f"θ in R^{plant.ntheta})", *parts)


def _upper_row(row: np.ndarray) -> bool:
    """A box row ``+e_i`` (the lower rows repeat the offsets of symmetric sets)."""
    nz = np.flatnonzero(row)
    return nz.size != 1 or row[nz[0]] > 0


def _row_text(row: np.ndarray, off: float, names: list[tuple[str, str]]) -> str:
    nz = np.flatnonzero(row)
    if nz.size == 1:
        nm, u = names[int(nz[0])]
        return f"{_label(nm, u)}: {fmt(off)}"
    return f"row {fmt(row, 3)}: {fmt(off)}"


# ---------------------------------------------------------------------- closed loops
def simulation_html(r: Any) -> str:
    """The HTML display of a :class:`~lbnmpc.simulation.SimulationResult`.

    Cost, constraint violations of the true state and input (exact on every sample),
    the steps without the tube guarantee, the premises of the guarantee (model error in
    W, state in W's region, checked every step), solver statistics and the final
    estimation error; a figure of the smallest state margin over time.

    Parameters
    ----------
    r : SimulationResult

    Returns
    -------
    str
    """
    from .plotting import display_name

    m = r.metrics()
    meta = r.meta
    names = [display_name(n) for n, _ in _names("state", r.x.shape[1], results=[r])]
    T = r.n_steps
    dt = float(r.t[1] - r.t[0]) if r.t.size > 1 else 1.0
    rows: list[tuple[Any, ...]] = [
        ("steps", f"{T} ({fmt(T * dt)} s)"),
        ("controller", f"{meta.get('variant', '?')}, solver {meta.get('solver', '?')}"),
        ("total cost Σ ℓ(x, u)", fmt(m["total_cost"])),
        ("tracking RMSE", ", ".join(f"{n}: {fmt(v, 3)}" for n, v in
                                    zip(names, m["tracking_rmse"], strict=False))),
        ("state violations (exact, every sample against X)",
         f"{m['state_violations']} (smallest margin {fmt(m['min_state_margin'])})"),
        ("input violations (exact, every sample against U)",
         f"{m['input_violations']} (smallest margin {fmt(m['min_input_margin'])})"),
        ("steps without the tube guarantee", _guarantee_text(m)),
        ("fallbacks / recovery steps", f"{m['fallbacks']} / {m['recovery_steps']}"),
        ("largest terminal slack / hard-feasible from step",
         f"{fmt(m['max_slack'])} / {fmt(m['first_hard_feasible_step'])}"),
    ]
    if m.get("model_error_outside_W") is not None:
        rows.append(("premise: steps with model error outside W (checked every step)",
                     f"{m['model_error_outside_W']} (largest |w − c_W| / radius "
                     f"{fmt(m['w_utilization'], 3)})"))
    if m.get("steps_outside_W_region") is not None:
        rows.append(("premise: steps outside W's region (checked every step)",
                     m["steps_outside_W_region"]))
    rows.append(("solve time median / p95 / max [ms]",
                 f"{fmt(m['solve_time_median_ms'], 3)} / {fmt(m['solve_time_p95_ms'], 3)} / "
                 f"{fmt(m['solve_time_max_ms'], 3)}"))
    if m["final_estimation_error"]:
        rows.append(("final |θ̂ − θ|", fmt(m["final_estimation_error"], 3)))
    fig = line_svg(r.t, r.state_margin, "t [s]" if dt != 1.0 else "k",
                   "margin to X", "smallest state margin", zero="boundary of X")
    return _block(f"SimulationResult: {r.label}", table(rows, ("quantity", "value")), fig,
                  _note("r.metrics() has every number; lbnmpc.plotting draws the "
                        "trajectories."))


def _guarantee_text(m: dict[str, Any]) -> str:
    n = m["steps_without_guarantee"]
    if not n:
        return "0"
    return f"{n} (first at step {m['first_step_without_guarantee']})"


def campaign_html(c: Any) -> str:
    """The HTML display of a :class:`~lbnmpc.campaign.CampaignResult`.

    Parameters
    ----------
    c : CampaignResult

    Returns
    -------
    str
    """
    s = c.summary
    cfg = c.config or s.get("config", {})
    n = s.get("n_runs", 0)
    failed = s.get("n_failed", len(getattr(c, "failures", []) or []))
    title = f"CampaignResult: {n} runs of {cfg.get('variant', '?')}"
    if not n:
        return _block(title, _note(f"no successful runs ({failed} failed)"))
    tc = s.get("total_cost", {})

    def g(key: str, default: Any = None) -> Any:
        return s.get(key, default)

    rows = [
        ("runs (failed, not in the statistics)", f"{n} ({failed})"),
        ("solver / steps per run", f"{cfg.get('solver', '?')} / {cfg.get('n_steps', '?')}"),
        ("runs with a state violation (exact, every sample)",
         f"{g('runs_with_state_violation')} / {n} ({g('state_violations')} steps)"),
        ("runs with an input violation (exact, every sample)",
         f"{g('runs_with_input_violation')} / {n} ({g('input_violations')} steps)"),
        ("smallest state margin (run)", f"{fmt(g('min_state_margin'))} "
                                        f"({fmt(g('worst_state_run'))})"),
        ("smallest input margin (run)", f"{fmt(g('min_input_margin'))} "
                                        f"({fmt(g('worst_input_run'))})"),
        ("runs with premises held (model error in W, state in W's region)",
         f"{g('runs_premises_held')} / {n}"),
        ("violations in runs with premises held", g("violations_with_premises_held")),
        ("runs with a step without the tube guarantee",
         f"{g('runs_without_guarantee', 0)} / {n} ({g('steps_without_guarantee', 0)} "
         f"steps)"),
        ("fallbacks (steps / runs)", f"{g('fallbacks')} / {g('runs_with_fallback')}"),
        ("total cost mean / median / max",
         f"{fmt(tc.get('mean'))} / {fmt(tc.get('median'))} / {fmt(tc.get('max'))}"),
        ("final |θ̂ − θ| mean", fmt(g("final_estimation_error_mean"), 3)),
    ]
    margins = sorted(float(r["min_state_margin"]) for r in c.records
                     if r.get("min_state_margin") is not None)
    fig = ""
    if margins:
        pts = np.column_stack([np.arange(1, len(margins) + 1), margins])
        fig = svg_figure([(pts, {"label": "smallest state margin of each run, sorted"})],
                         "runs (sorted)", "margin to X", closed=False, height=110,
                         hlines=[(0.0, {"label": "boundary of X"})])
    notes = ["c.to_markdown() has the full table; c.save(folder) writes it with the "
             "figures."]
    if failed:
        notes.insert(0, f"{failed} failed runs: see c.failures (retried by the next call "
                        f"with the same out_dir)")
    return _block(title, table(rows, ("quantity", "value")), fig,
                  *(_note(t) for t in notes))


__all__ = ["campaign_html", "check_rows", "design_figure", "design_html", "fmt",
           "line_svg", "set_html", "set_svg", "simulation_html", "svg_figure", "table",
           "verdict"]
