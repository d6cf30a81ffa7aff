"""The HTML display of a :class:`~lbnmpc.simulation.SimulationResult` for Jupyter.

``SimulationResult._repr_html_`` shows what :func:`simulation_html` builds: cost,
constraint violations of the true state and input (exact on every sample), the steps
without the tube guarantee and its premises, solver statistics, and a small inline SVG of
the smallest state margin over time (:func:`line_svg`, usable on its own). It sits in the
simulation's layer, on :mod:`lbnmpc.sets.html` and :mod:`lbnmpc.plant.names`;
:mod:`lbnmpc.display` gathers it with the other displays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .plant.names import coordinates, display_name
from .sets.html import block as _block
from .sets.html import fmt, svg_figure, table
from .sets.html import note as _note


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
    m = r.metrics()
    meta = r.meta
    names = [display_name(n) for n, _ in coordinates("state", r.x.shape[1], results=[r])]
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


__all__ = ["line_svg", "simulation_html"]
