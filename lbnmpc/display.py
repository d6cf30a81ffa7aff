"""Rich displays for Jupyter: compact HTML tables of the key numbers, small SVG figures.

A cell that ends in a :class:`~lbnmpc.design.Design`, a set (:class:`~lbnmpc.sets.Box`,
:class:`~lbnmpc.sets.Zonotope`, :class:`~lbnmpc.sets.HPolytope`,
:class:`~lbnmpc.sets.Ellipsoid`), a :class:`~lbnmpc.simulation.SimulationResult` or a
:class:`~lbnmpc.campaign.CampaignResult` shows the table gathered here; their
``_repr_html_`` methods build it in their own layer, and ``repr`` is unchanged.

Every check is shown with its verdict and its label — ``exact``, ``certified`` or
``sampled (n points)`` — as :meth:`Design.summary() <lbnmpc.design.Design.summary>`
reports it. Figures are inline SVG (no matplotlib, no backend): a 2-D set is
drawn exactly (an inscribed 200-gon for an ellipsoid), a design in the plane of the two
states it tightens most, a closed loop as its smallest state margin over time.

The functions return HTML fragments (``str``); :func:`set_svg` and :func:`line_svg` are
usable on their own, e.g. ``IPython.display.HTML(set_svg([(X, {}), (S, {})]))``.

Each display lives with what it shows, so no class imports a layer above its own:
:mod:`lbnmpc.sets.html` (sets, and the table and figure builders),
:mod:`lbnmpc.design_display`, :mod:`lbnmpc.simulation_display` and
:mod:`lbnmpc.campaign.display`. This module gathers them in one place to import from.
"""

from .campaign.display import campaign_html
from .design_display import check_rows, design_figure, design_html, verdict
from .sets.html import fmt, set_html, set_svg, svg_figure, table
from .simulation_display import line_svg, simulation_html

__all__ = ["campaign_html", "check_rows", "design_figure", "design_html", "fmt",
           "line_svg", "set_html", "set_svg", "simulation_html", "svg_figure", "table",
           "verdict"]
