"""The HTML display of a :class:`~lbnmpc.campaign.CampaignResult` for Jupyter.

``CampaignResult._repr_html_`` shows what :func:`campaign_html` builds: the summary's key
numbers (violations, margins, premises, fallbacks, costs) and an inline SVG of each run's
smallest state margin, sorted. Built on :mod:`lbnmpc.sets.html`; :mod:`lbnmpc.display`
gathers it with the other displays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..sets.html import block as _block
from ..sets.html import fmt, svg_figure, table
from ..sets.html import note as _note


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


__all__ = ["campaign_html"]
