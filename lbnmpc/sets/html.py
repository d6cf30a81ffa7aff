"""HTML and SVG displays of sets for Jupyter, with no plotting backend.

``ConvexSet._repr_html_`` builds its display here, so the geometry package draws itself
without importing anything above it; the displays of designs, closed loops and
campaigns (:mod:`lbnmpc.design_display`, :mod:`lbnmpc.simulation_display`,
:mod:`lbnmpc.campaign.display`, gathered in :mod:`lbnmpc.display`) reuse the same table
and figure builders (:func:`table`, :func:`svg_figure`, :func:`fmt`). A 2-D set is drawn
exactly (an inscribed 200-gon for an ellipsoid).
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

#: Colours of the layers of a figure (matplotlib's first tab10 colours, then grey).
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#7f7f7f")
STYLE = ("<style>.lbn-table td, .lbn-table th {padding: 1px 8px; text-align: left;} "
          ".lbn-table {border-collapse: collapse; font-size: 0.9em; margin: 4px 0;} "
          ".lbn-ok {color: #1a7f37; font-weight: bold;} "
          ".lbn-bad {color: #cf222e; font-weight: bold;} "
          ".lbn-note {color: #57606a; font-size: 0.85em;}</style>")


# ---------------------------------------------------------------------- formatting
def fmt(value: Any, digits: int = 4) -> str:
    """A number (or a list of them) as short text: ``digits`` significant digits.

    Parameters
    ----------
    value : any
        int, float, bool, None, a sequence or an array of numbers, or anything else
        (converted with ``str``).
    digits : int
        Significant digits of floats.

    Returns
    -------
    str
        ``"—"`` for None, ``"[a, b, ...]"`` for sequences; not HTML-escaped.
    """
    if value is None:
        return "—"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        return f"{v + 0.0:.{digits}g}"  # + 0.0: no "-0"
    if isinstance(value, np.ndarray | list | tuple):
        return "[" + ", ".join(fmt(v, digits) for v in np.asarray(value).ravel().tolist()) + "]"
    return str(value)


def escape(text: Any) -> str:
    """``text`` as HTML-escaped ``str`` (quotes too).

    Parameters
    ----------
    text : object
        Anything; ``str(text)`` is escaped.

    Returns
    -------
    str
        The escaped text.
    """
    return html.escape(str(text), quote=True)


def table(rows: Iterable[Sequence[Any]], header: Sequence[str] | None = None,
          raw: Iterable[int] = ()) -> str:
    """An HTML table; cells are escaped except the columns listed in ``raw``.

    Parameters
    ----------
    rows : iterable of sequences
        The cells of each row (converted with :func:`fmt`).
    header : sequence of str, optional
        Column titles.
    raw : iterable of int
        Column indices whose cells are already HTML (e.g. :func:`verdict`).

    Returns
    -------
    str
    """
    raw = set(raw)
    out = ['<table class="lbn-table">']
    if header:
        out.append("<tr>" + "".join(f"<th>{escape(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = []
        for j, c in enumerate(row):
            text = c if j in raw else escape(c if isinstance(c, str) else fmt(c))
            cells.append(f"<td>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "".join(out)


def block(title: str, *parts: str) -> str:
    """One display: the shared style, a bold ``title``, then ``parts`` (HTML).

    Parameters
    ----------
    title : str
        The title (escaped).
    *parts : str
        HTML fragments, in order.

    Returns
    -------
    str
        The HTML.
    """
    return (f'<div class="lbn-display">{STYLE}<strong>{escape(title)}</strong>'
            + "".join(parts) + "</div>")


def note(text: str) -> str:
    """A grey note line (``text`` escaped).

    Parameters
    ----------
    text : str
        The note.

    Returns
    -------
    str
        The HTML line.
    """
    return f'<div class="lbn-note">{escape(text)}</div>'


# ---------------------------------------------------------------------- SVG
def tick_labels(lo: float, hi: float) -> tuple[str, str]:
    """The axis-range labels of a figure: ``lo`` and ``hi`` to 3 significant digits.

    Parameters
    ----------
    lo, hi : float
        The axis range.

    Returns
    -------
    tuple of str
        The two labels.
    """
    return f"{lo:.3g}", f"{hi:.3g}"


def svg_figure(layers: Sequence[tuple[np.ndarray, dict[str, Any]]], xlabel: str = "",
               ylabel: str = "", width: int = 240, height: int = 200,
               closed: bool = True, hlines: Sequence[tuple[float, dict[str, Any]]] = (),
               equal: bool = False) -> str:
    """A small SVG plot of polygons or polylines, with axis ranges, labels and a legend.

    Parameters
    ----------
    layers : sequence of (points, style)
        ``points`` of shape ``(k, 2)``; ``style`` keys: ``label``, ``color``, ``dash``
        (e.g. ``"4 2"``), ``fill`` (a colour or ``"none"``), ``width`` (stroke width).
        Empty layers are skipped.
    xlabel, ylabel : str
        Axis labels (plain text, escaped here).
    width, height : int
        Size in pixels of the plotting area (the labels and legend add to it).
    closed : bool
        Draw polygons (True) or polylines (False).
    hlines : sequence of (y, style)
        Horizontal lines across the plot (e.g. a zero line), included in the y range.
    equal : bool
        Equal scales on both axes (the range of one axis is widened), unless the ranges
        differ by more than a factor 4 from the plot's aspect (then each axis is filled).

    Returns
    -------
    str
        ``<svg ...>...</svg>``.
    """
    pts = [np.asarray(p, float).reshape(-1, 2) for p, _ in layers]
    keep = [i for i, p in enumerate(pts) if p.size and np.all(np.isfinite(p))]
    if not keep:
        return ""
    allp = np.vstack([pts[i] for i in keep])
    ys = [float(y) for y, _ in hlines]
    xlo, xhi = float(allp[:, 0].min()), float(allp[:, 0].max())
    ylo, yhi = min([float(allp[:, 1].min()), *ys]), max([float(allp[:, 1].max()), *ys])
    if xhi - xlo <= 0:
        xlo, xhi = xlo - 0.5 * max(abs(xlo), 1.0), xhi + 0.5 * max(abs(xhi), 1.0)
    if yhi - ylo <= 0:
        ylo, yhi = ylo - 0.5 * max(abs(ylo), 1.0), yhi + 0.5 * max(abs(yhi), 1.0)
    px, py = 0.06 * (xhi - xlo), 0.06 * (yhi - ylo)
    xlo, xhi, ylo, yhi = xlo - px, xhi + px, ylo - py, yhi + py
    ticks = (xlo + px, xhi - px), (ylo + py, yhi - py)
    if equal:
        sx, sy = width / (xhi - xlo), height / (yhi - ylo)
        if 0.25 <= sx / sy <= 4.0:
            s = min(sx, sy)
            cx, cy, hx, hy = 0.5 * (xlo + xhi), 0.5 * (ylo + yhi), 0.5 * width / s, \
                0.5 * height / s
            xlo, xhi, ylo, yhi = cx - hx, cx + hx, cy - hy, cy + hy
    left, top = 52, 8
    # Each drawn item's colour and dash, reused by its legend entry.
    hcolors = [st.get("color", "#d62728") for _, st in hlines]
    colors = [layers[i][1].get("color", COLORS[n % len(COLORS)]) for n, i in enumerate(keep)]
    entries = [(layers[i][1]["label"], c, layers[i][1].get("dash"))
               for i, c in zip(keep, colors, strict=True) if layers[i][1].get("label")]
    entries += [(st["label"], c, st.get("dash", "3 2"))
                for (_, st), c in zip(hlines, hcolors, strict=True) if st.get("label")]
    W, H = left + width + 10, top + height + 34 + 14 * len(entries)

    def X(x):
        return left + (np.asarray(x) - xlo) / (xhi - xlo) * width

    def Y(y):
        return top + (yhi - np.asarray(y)) / (yhi - ylo) * height

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" '
           f'viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="10">',
           f'<rect x="{left}" y="{top}" width="{width}" height="{height}" fill="white" '
           f'stroke="#999" stroke-width="0.8"/>']
    for (y, st), color in zip(hlines, hcolors, strict=True):
        yy = float(Y(y))
        out.append(f'<line x1="{left}" y1="{yy:.1f}" x2="{left + width}" y2="{yy:.1f}" '
                   f'stroke="{color}" stroke-width="0.8" '
                   f'stroke-dasharray="{st.get("dash", "3 2")}"/>')
    for i, color in zip(keep, colors, strict=True):
        p, st = pts[i], layers[i][1]
        coords = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(X(p[:, 0]), Y(p[:, 1]),
                                                             strict=True))
        dash = f' stroke-dasharray="{st["dash"]}"' if st.get("dash") else ""
        sw = st.get("width", 1.3)
        if p.shape[0] == 1:
            out.append(f'<circle cx="{float(X(p[0, 0])):.1f}" cy="{float(Y(p[0, 1])):.1f}" '
                       f'r="2.5" fill="{color}"/>')
        elif closed and p.shape[0] >= 3:
            fill = st.get("fill", "none")
            op = ' fill-opacity="0.25"' if fill != "none" else ""
            out.append(f'<polygon points="{coords}" fill="{fill}"{op} stroke="{color}" '
                       f'stroke-width="{sw}"{dash}/>')
        else:
            out.append(f'<polyline points="{coords}" fill="none" stroke="{color}" '
                       f'stroke-width="{sw}"{dash}/>')
    # The data ranges as ticks on the frame, labels below and left.
    xt, yt = tick_labels(*ticks[0]), tick_labels(*ticks[1])
    yb = top + height
    (x0, x1), (y0, y1) = (float(v) for v in X(ticks[0])), (float(v) for v in Y(ticks[1]))
    for xx in (x0, x1):
        out.append(f'<line x1="{xx:.1f}" y1="{yb}" x2="{xx:.1f}" y2="{yb + 3}" '
                   f'stroke="#999"/>')
    for yy in (y0, y1):
        out.append(f'<line x1="{left - 3}" y1="{yy:.1f}" x2="{left}" y2="{yy:.1f}" '
                   f'stroke="#999"/>')
    out += [f'<text x="{x0:.1f}" y="{yb + 12}" text-anchor="middle">{escape(xt[0])}</text>',
            f'<text x="{x1:.1f}" y="{yb + 12}" text-anchor="middle">{escape(xt[1])}</text>',
            f'<text x="{left - 4}" y="{y0 + 3:.1f}" text-anchor="end">{escape(yt[0])}</text>',
            f'<text x="{left - 4}" y="{y1 + 3:.1f}" text-anchor="end">{escape(yt[1])}</text>',
            f'<text x="{left + width / 2:.0f}" y="{yb + 24}" '
            f'text-anchor="middle">{escape(xlabel)}</text>',
            f'<text x="12" y="{top + height / 2:.0f}" text-anchor="middle" '
            f'transform="rotate(-90 12 {top + height / 2:.0f})">{escape(ylabel)}</text>']
    y = yb + 38
    for label, color, dash in entries:
        dash = f' stroke-dasharray="{dash}"' if dash else ""
        out.append(f'<line x1="{left}" y1="{y - 3}" x2="{left + 18}" y2="{y - 3}" '
                   f'stroke="{color}" stroke-width="1.5"{dash}/>'
                   f'<text x="{left + 23}" y="{y}">{escape(label)}</text>')
        y += 14
    out.append("</svg>")
    return "".join(out)


def set_svg(sets: Sequence[tuple[Any, dict[str, Any]]], dims: tuple[int, int] = (0, 1),
            xlabel: str = "", ylabel: str = "", **kw: Any) -> str:
    """Sets drawn in the plane of ``dims`` (their exact 2-D projections).

    Parameters
    ----------
    sets : sequence of (set, style)
        Anything with ``vertices(dims)`` (Box, Zonotope, HPolytope, Ellipsoid); see
        :func:`svg_figure` for the style keys.
    dims : (int, int)
        The two coordinates.
    xlabel, ylabel : str
        Default ``x{i+1}``, ``x{j+1}``.
    **kw
        Passed to :func:`svg_figure`.

    Returns
    -------
    str
    """
    layers = [(S.vertices(dims), st) for S, st in sets]
    kw.setdefault("equal", True)
    return svg_figure(layers, xlabel or f"x{dims[0] + 1}", ylabel or f"x{dims[1] + 1}", **kw)


# ---------------------------------------------------------------------- sets
def set_html(S: Any) -> str:
    """The HTML display of a set: its kind and size, interval hull, and (2-D) a figure.

    Parameters
    ----------
    S : Box, Zonotope, HPolytope or Ellipsoid

    Returns
    -------
    str
    """
    name = type(S).__name__
    n = int(S.dim)
    rows: list[tuple[Any, ...]] = []
    notes: list[str] = []
    title = f"{name} in R^{n}"
    empty = False
    if name == "Zonotope":
        title += f", {S.n_generators} generators (order {S.order:.3g})"
        rows.append(("center", fmt(S.c)))
    elif name == "HPolytope":
        title += f", {S.n_facets} facets"
        try:
            c, r = S.chebyshev_center()
            empty = r < 0
            rows.append(("Chebyshev radius (exact, one LP)",
                         "empty" if empty else fmt(r)))
            if not empty and np.all(np.isfinite(c)):
                rows.append(("Chebyshev center", fmt(c)))
        except (RuntimeError, ValueError) as exc:
            notes.append(f"Chebyshev center unavailable: {exc}")
    elif name == "Ellipsoid":
        title += f", α = {fmt(S.alpha)}"
        rows.append(("center", fmt(S.c)))
        semi = np.sqrt(np.maximum(np.linalg.eigvalsh(S.shape_matrix), 0.0))
        rows.append(("semi-axes sqrt(eig(α P⁻¹)) (exact)", fmt(semi)))
    hull = None
    if not empty:
        try:
            hull = S.interval_hull()
        except ValueError as exc:
            notes.append(f"interval hull unavailable: {exc}")
    if hull is not None:
        exact = "exact" + (" (2 n LPs)" if name == "HPolytope" else "")
        rows.append((f"interval hull, lower ({exact})", fmt(hull.lb)))
        rows.append((f"interval hull, upper ({exact})", fmt(hull.ub)))
        rows.append(("half-widths", fmt(0.5 * (hull.ub - hull.lb))))
    fig = ""
    if n == 2 and not empty and hull is not None:
        try:
            how = "inscribed 200-gon" if name == "Ellipsoid" else "exact"
            fig = set_svg([(S, {"label": f"{name} ({how})", "fill": "#1f77b4"})])
        except (RuntimeError, ValueError) as exc:
            notes.append(f"figure unavailable: {exc}")
    elif n != 2:
        notes.append(f"dimension {n}: no figure (draw a projection with "
                     f"S.plot(ax, dims=(i, j)))")
    return block(title, table(rows, ("quantity", "value")), fig,
                  *(note(t) for t in notes))


__all__ = ["COLORS", "STYLE", "block", "escape", "fmt", "note", "set_html", "set_svg",
           "svg_figure", "table", "tick_labels"]
