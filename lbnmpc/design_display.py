"""The HTML display of a :class:`~lbnmpc.design.Design` for Jupyter.

``Design._repr_html_`` shows what :func:`design_html` builds: the key numbers (N, Ts, α and
what binds it, τ, W, the remainder, the tightening at stage N), every check with its
verdict and its label — ``exact``, ``certified`` or ``sampled (n points)`` — as
:meth:`Design.summary() <lbnmpc.design.Design.summary>` reports it, and an inline SVG of
X, the tightened state sets and Ω in the plane of the two states the tube tightens most
(:func:`design_figure`). It sits in the design's layer, on the table and figure builders
of :mod:`lbnmpc.sets.html` and the coordinate names of :mod:`lbnmpc.plant.names`, so a
design draws itself without importing anything above it; :mod:`lbnmpc.display` gathers it
with the displays of closed loops and campaigns.

The legend names of the tightened sets (:func:`stage_set_labels`, :func:`tube_name`) are
the figures' too (:mod:`lbnmpc.plotting`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from .plant.names import axis_label, coordinates
from .sets import Ellipsoid
from .sets.html import block as _block
from .sets.html import escape as _e
from .sets.html import fmt, set_svg, table
from .sets.html import note as _note

#: Subscript digits of the tube's stage ("T₃").
_SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def verdict(holds: bool | None) -> str:
    """``holds`` / ``FAILS`` (or ``—`` for None) as coloured HTML.

    Parameters
    ----------
    holds : bool or None
        The check's outcome (None: not run).

    Returns
    -------
    str
        HTML.
    """
    if holds is None:
        return "—"
    return ('<span class="lbn-ok">✓ holds</span>' if holds
            else '<span class="lbn-bad">✗ FAILS</span>')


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
    dims = _design_plane(d) if dims is None else dims
    plant = d.plant
    coords = coordinates("state", plant.nx, plant)
    labels = stage_set_labels(d, (0, d.N))
    omega = Ellipsoid(np.asarray(d.P), d.alpha, np.asarray(plant.x_e))
    sets = [(plant.X, {"label": "X", "color": "#555", "dash": "4 2"})]
    if d.W_region is not None:
        sets.append((d.X_tight[0], {"label": labels[0], "color": "#1f77b4"}))
    sets += [(d.X_tight[d.N], {"label": labels[d.N], "color": "#ff7f0e"}),
             (omega, {"label": "Ω" if plant.nx == 2 else "Ω projection", "color": "#2ca02c",
                      "fill": "#2ca02c"})]
    return set_svg(sets, dims, axis_label(*coords[dims[0]]), axis_label(*coords[dims[1]]))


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
    sc = coordinates("state", plant.nx, plant)
    ic = coordinates("input", plant.nu, plant)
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
                 ", ".join(f"{axis_label(nm, u)}: {fmt(h)}" for (nm, u), h in
                           zip(sc, half, strict=True))))
    if d.remainder is not None:
        rows.append(("remainder half-widths (" + str(rem.get("label", "?")) + ")",
                     fmt(np.asarray(d.remainder.radius))))
        rows.append(("share of W ⊕ remainder taken by the remainder",
                     fmt(rem.get("share"), 3)))
    elif d.contraction is not None:
        m = d.contraction
        sets = ("the difference inclusion's sets over the hull's vertices" if m.ldi
                else "|e|_P <= s_k")
        rows.append(("tube", f"contraction: {sets}, ρ = {fmt(m.rho)}, w̄ = "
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
        return f"{axis_label(nm, u)}: {fmt(off)}"
    return f"row {fmt(row, 3)}: {fmt(off)}"


# ---------------------------------------------------------------------- set names
def tube_name(design, k: int | None = None) -> str:
    """The tube's symbol, T (a sound tube: the remainder's or the contraction's) or C
    (the paper's, without the remainder), with the subscript ``k`` when given ("T₃").

    Parameters
    ----------
    design : Design
    k : int, optional

    Returns
    -------
    str
    """
    sound = design.remainder is not None or getattr(design, "contraction", None) is not None
    sym = "T" if sound else "C"
    return sym if k is None else sym + str(int(k)).translate(_SUBSCRIPTS)


def stage_set_labels(design, stages: Iterable[int]) -> dict[int, str]:
    """Legend labels of the tightened state sets ``design.X_tight[k]``.

    The design tightens ``X ∩ W region`` when W was bounded over a region (the region
    joins the constraints), else ``X``; the stage-0 set is that set itself (T_0 = {0}).
    The tube is named T_k (the sound tube), or C_k (the paper's) without the remainder.

    Parameters
    ----------
    design : Design
    stages : iterable of int

    Returns
    -------
    dict
        Stage → label, e.g. ``{0: "X ∩ W region", 3: "(X ∩ W region) ⊖ T₃"}``.
    """
    base = "X ∩ W region" if design.W_region is not None else "X"
    inner = f"({base})" if "∩" in base else base
    return {int(k): base if int(k) == 0 else f"{inner} ⊖ {tube_name(design, k)}"
            for k in stages}


__all__ = ["check_rows", "design_figure", "design_html", "stage_set_labels", "tube_name",
           "verdict"]
