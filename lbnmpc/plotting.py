"""Matplotlib figures of designs and closed loops (the paper's Figs. 2–10).

Every axis is labelled "name [unit]" from the plant's ``state_names`` / ``state_units``
(``input_*``, ``theta_*`` likewise; a coordinate without a unit gets no bracket), time
axes "t [s]". Pass ``plant=`` to the closed-loop plots for the units: a
:class:`~lbnmpc.simulation.SimulationResult` carries only the state names. Names are
shown with :func:`display_name` (``q1_dot`` as q̇1, ``tau1`` as τ1); it, :func:`axis_label`
and :func:`coordinates` live in :mod:`lbnmpc.plant.names` (the HTML displays use them too)
and :func:`stage_set_labels` in :mod:`lbnmpc.design_display`, all importable from here.

The module also holds the markdown helpers of the reports (:func:`md_escape`,
:func:`markdown_table`), which escape ``|`` in cell text.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .design_display import stage_set_labels, tube_name
from .markdown import markdown_table, md_escape
from .plant.names import axis_label, coordinates, display_name
from .simulation import SimulationResult

#: Line styles cycled over the closed loops of one figure.
_STYLES = ("-", "--", "-.", ":")


# ---------------------------------------------------------------------- names and units
def _time_label(plant: Any = None) -> str:
    """"t [s]" (or "k [samples]" for a plant without a sampling period)."""
    return "k [samples]" if plant is not None and plant.Ts is None else "t [s]"


# ---------------------------------------------------------------------- figure helpers
def _figure(nrows: int = 1, ncols: int = 1, figsize=(8, 4), **kw):
    """A constrained-layout figure outside pyplot's global manager (no backend switch)."""
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False, **kw))


def _figure_legend(fig: Figure, ax, title: str = "") -> None:
    """One legend below the axes with every curve of ``ax`` (the curves shared by all),
    and the curves named on the other axes only (a bound drawn on some panels)."""
    handles, labels = ax.get_legend_handles_labels()
    for other in fig.axes:
        for h, lab in zip(*other.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 3),
                   fontsize=8, frameon=False)
    if title:
        fig.suptitle(title)


def _roughness(y: np.ndarray) -> float:
    """Mean absolute step of a curve (noise makes it large)."""
    d = np.diff(y[np.isfinite(y)])
    return float(np.mean(np.abs(d))) if d.size else 0.0


def _plane_labels(ax, plant: Any, dims: tuple[int, int]) -> list[tuple[str, str]]:
    """Label ``ax`` with the two states ``dims``; returns their ``(name, unit)``."""
    coords = coordinates("state", plant.nx, plant)
    pair = [coords[dims[0]], coords[dims[1]]]
    ax.set_xlabel(axis_label(*pair[0]))
    ax.set_ylabel(axis_label(*pair[1]))
    return pair


def _constant_reference(r: SimulationResult) -> bool:
    return bool(np.allclose(r.x_ref, r.x_ref[:1], atol=1e-12, rtol=0.0))


# ---------------------------------------------------------------------- closed loops
def plot_tracking(results: Sequence[SimulationResult], title: str = "", errors: bool = False,
                  *, plant: Any = None, baseline: SimulationResult | None = None,
                  zoom_after: float | None = None,
                  cost_after: float | None = None) -> Figure:
    """States (or tracking errors ``x − x_r``) of several closed loops, with the reference.

    Parameters
    ----------
    results : sequence of SimulationResult
        The closed loops (each curve is labelled with ``result.label``).
    title : str
        Figure title (say which scenario: tracking, stabilization, ...).
    errors : bool
        Plot ``x − x_r`` instead of ``x`` and the reference.
    plant : Plant, optional
        Supplies the state names and units of the axis labels, and X: its bounds are
        drawn (for errors, the bounds of ``X − x_r(t)``) where they are near the curves,
        else named above the panel.
    baseline : SimulationResult, optional
        A reference run (e.g. noise-free) drawn in black on top of the others, labelled
        "<label> (baseline)".
    zoom_after : float, optional
        Add a right column with the same curves from this time on, the y axis scaled to
        them (a start-up transient squashes small differences on the full axis).
    cost_after : float, optional
        Add a bottom panel with the cumulative realized stage cost Σ ℓ of each run from
        this time on (differences too small to see in the states show there).

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        If ``results`` is empty.

    Notes
    -----
    With several curves, smoother ones are drawn above rougher ones and every curve is
    slightly transparent with its own line style, so a noisy run cannot hide a clean one.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import LBNMPC, design, simulate
    >>> from lbnmpc.plants import pendulum
    >>> d = design(pendulum(), np.eye(2), 0.1, 8, verify=False)
    >>> r = simulate(LBNMPC(d, jit=False), [0.2, 0.0], 20)
    >>> fig = plot_tracking([r], "decay", plant=d.plant, zoom_after=0.1, cost_after=0.1)
    >>> len(fig.axes)  # two states in two columns, and the cost panel
    5
    """
    results = list(results)
    if not results and baseline is None:
        raise ValueError("plot_tracking needs at least one result")
    first = results[0] if results else baseline
    nx = first.x.shape[1]
    coords = coordinates("state", nx, plant, [first])
    left, right, cost_ax = _tracking_axes(nx, zoom_after is not None, cost_after is not None)
    fig = left[0].figure
    many = len(results) + (baseline is not None) > 1
    drawn: list[bool] = []
    for i, ax in enumerate(left):
        ys = [(r.x[:, i] - r.x_ref[:, i]) if errors else r.x[:, i] for r in results]
        # Smoother curves on top (higher zorder) of rougher ones.
        order = np.argsort([-_roughness(y) for y in ys], kind="stable")
        z = {int(j): 2.0 + 0.5 * rank / max(len(ys), 1) for rank, j in enumerate(order)}
        # With a baseline the others are wide translucent bands under its thin black line,
        # so neither hides the other.
        lw, alpha = (2.2, 0.55) if baseline is not None else (1.1, 0.8 if many else 1.0)
        yb = None
        if baseline is not None:
            yb = baseline.x[:, i] - baseline.x_ref[:, i] if errors else baseline.x[:, i]
        for col, a in enumerate([ax] + ([right[i]] if right else [])):
            # The zoom column repeats the curves unlabelled: the legend names them once.
            tag = "_" if col else ""
            for j, (r, y) in enumerate(zip(results, ys, strict=True)):
                a.plot(r.t, y, color=f"C{j % 10}", ls=_STYLES[j % len(_STYLES)], lw=lw,
                       alpha=alpha, zorder=z[j], label=tag + r.label)
            if yb is not None:
                a.plot(baseline.t, yb, color="k", lw=0.9, zorder=3.0,
                       label=f"{tag}{baseline.label} (baseline)")
            if errors:
                a.axhline(0.0, color="0.6", lw=0.6, zorder=1.0)
            else:
                ref_label = "set point x_e" if _constant_reference(first) else "reference x_r"
                a.plot(first.t, first.x_ref[:, i], color="0.25", ls=(0, (4, 2)), lw=0.9,
                       zorder=3.1, label=tag + ref_label)
            a.grid(alpha=0.3)
        # the reference belongs to the drawn range: the axis holds it anyway
        _state_bounds(ax, plant, i, ys + ([] if yb is None else [yb])
                      + ([] if errors else [first.x_ref[:, i]]), drawn,
                      first.x_ref[:, i] if errors else None, first.t)
        name, unit = coords[i]
        dn = display_name(name)
        ylabel = (f"{dn} − {dn},r [{unit}]" if errors and unit else
                  f"{dn} − {dn},r" if errors else axis_label(name, unit))
        ax.set_ylabel(ylabel)
        if right:
            _zoom(right[i], ys + ([] if yb is None else [yb]), first.t, float(zoom_after))
            right[i].set_ylabel(ylabel)
    if right:
        right[0].set_title(f"zoom: t ≥ {zoom_after:g} s", fontsize=9)
        right[-1].set_xlabel(_time_label(plant))
    if cost_ax is not None:
        _cumulative_cost(cost_ax, results + ([baseline] if baseline is not None else []),
                         float(cost_after))
        cost_ax.set_xlabel(_time_label(plant))
    else:
        left[-1].set_xlabel(_time_label(plant))
    _figure_legend(fig, left[0], title)
    return fig


def _tracking_axes(nx: int, zoom: bool, cost: bool):
    """The axes of :func:`plot_tracking`: a column of ``nx`` panels sharing the time axis,
    a zoom column beside it, and a cost panel below both."""
    rows = nx + cost
    fig = Figure(figsize=(13 if zoom else 8, 1.7 * rows + 0.9), layout="constrained")
    gs = fig.add_gridspec(rows, 1 + zoom, width_ratios=[1.6, 1] if zoom else None)
    left = [fig.add_subplot(gs[0, 0])]
    left += [fig.add_subplot(gs[i, 0], sharex=left[0]) for i in range(1, nx)]
    right = []
    if zoom:
        right = [fig.add_subplot(gs[0, 1])]
        right += [fig.add_subplot(gs[i, 1], sharex=right[0]) for i in range(1, nx)]
    for a in left[:-1] + right[:-1]:
        a.tick_params(labelbottom=False)
    cost_ax = fig.add_subplot(gs[nx, :], sharex=left[0]) if cost else None
    if cost:
        left[-1].tick_params(labelbottom=False)
    return left, right, cost_ax


def _zoom(ax: Any, ys: list, t: np.ndarray, t0: float) -> None:
    """Limit ``ax`` to ``t ≥ t0`` and the range the curves take there."""
    k = t >= t0
    if not k.any():
        raise ValueError(f"zoom_after = {t0:g} s is after the end of the run "
                         f"(t ≤ {t[-1]:g} s); pass a time inside the run")
    lo = min(float(np.nanmin(y[k[:len(y)]])) for y in ys)
    hi = max(float(np.nanmax(y[k[:len(y)]])) for y in ys)
    pad = 0.08 * max(hi - lo, 1e-12)
    ax.set_xlim(t0, float(t[-1]))
    ax.set_ylim(lo - pad, hi + pad)


def _cumulative_cost(ax: Any, runs: list, t0: float) -> None:
    """Σ ℓ of each run from ``t0`` on: the realized cost a claim "x % lower" compares."""
    for j, r in enumerate(runs):
        k = r.t[:-1] >= t0
        if not k.any():
            raise ValueError(f"cost_after = {t0:g} s is after the end of the run; pass a "
                             "time inside the run")
        c = np.cumsum(r.stage_cost[k])
        ax.plot(r.t[:-1][k], c, color=f"C{j % 10}", ls=_STYLES[j % len(_STYLES)], lw=1.4,
                label="_" + r.label)
        ax.annotate(f"{c[-1]:.4g}", (r.t[:-1][k][-1], c[-1]), xytext=(3, 0),
                    textcoords="offset points", fontsize=8, color=f"C{j % 10}",
                    va="center")
    ax.set_ylabel(f"Σ ℓ from t = {t0:g} s [–]")
    ax.set_title(f"cumulative realized stage cost after t = {t0:g} s (end values at the right)",
                 fontsize=9)
    ax.grid(alpha=0.3)


def _state_bounds(ax: Any, plant: Any, i: int, ys: list, drawn: list[bool],
                  shift: np.ndarray | None = None, t: np.ndarray | None = None) -> None:
    """The bounds of X on coordinate ``i`` (its interval hull), minus ``shift(t)`` (the
    reference, for errors): drawn when they come within 3 times the curves' range, else
    named above the panel — a bound far off would squash the curves read against it."""
    if plant is None or getattr(plant, "X", None) is None or not ys:
        return
    hull = plant.X.interval_hull()
    y0 = min(float(np.nanmin(y)) for y in ys)
    y1 = max(float(np.nanmax(y)) for y in ys)
    span = max(y1 - y0, 1e-12)
    far = []
    what = "X − x_r" if shift is not None else "X"
    for b in (float(hull.lb[i]), float(hull.ub[i])):
        if not np.isfinite(b):
            continue
        line = b - shift if shift is not None else np.array([b])
        near = float(np.min(line)) <= y1 + 3 * span and float(np.max(line)) >= y0 - 3 * span
        if near:
            label = None if drawn else f"bound of {what}"
            if shift is None:
                ax.axhline(b, color="r", ls=":", lw=1.1, zorder=1.5, label=label)
            else:
                ax.plot(t, line, color="r", ls=":", lw=1.1, zorder=1.5, label=label)
            drawn.append(True)
        else:
            far.append(f"{b:.3g}")
    if far:
        off = f"{what} off scale (X: {' / '.join(far)})" if shift is not None else \
            f"X: {' / '.join(far)} (off scale)"
        ax.text(1.0, 1.01, "bounds of " + off, fontsize=8,
                color="0.3", ha="right", va="bottom", transform=ax.transAxes)


def plot_inputs(results: Sequence[SimulationResult], u_max: float | None = None,
                title: str = "", *, plant: Any = None) -> Figure:
    """Inputs (held over each sample) with the input bounds.

    Parameters
    ----------
    results : sequence of SimulationResult
    u_max : float, optional
        Draw the bounds ``±u_max`` on every input; by default the bounds of ``plant.U``
        (its interval hull) when a plant is given.
    title : str
    plant : Plant, optional
        Supplies the input names, units and bounds.

    Returns
    -------
    matplotlib.figure.Figure
    """
    results = list(results)
    nu = results[0].u.shape[1]
    coords = coordinates("input", nu, plant, results)
    if u_max is not None:
        lb, ub = -float(u_max) * np.ones(nu), float(u_max) * np.ones(nu)
    elif plant is not None and plant.U is not None:
        hull = plant.U.interval_hull()
        lb, ub = np.asarray(hull.lb, float), np.asarray(hull.ub, float)
    else:
        lb, ub = np.full(nu, -np.inf), np.full(nu, np.inf)
    fig, axes = _figure(nu, 1, figsize=(8, 1.9 * nu + 0.9), sharex=True)
    axes = axes[:, 0]
    many = len(results) > 1
    for i, ax in enumerate(axes):
        for j, r in enumerate(results):
            ax.step(r.t[:-1], r.u[:, i], where="post", color=f"C{j % 10}",
                    ls=_STYLES[j % len(_STYLES)], lw=1.1, alpha=0.8 if many else 1.0,
                    label=r.label)
        first = True
        for b in (lb[i], ub[i]):
            if np.isfinite(b):
                ax.axhline(b, color="r", ls="--", lw=0.8,
                           label="input bounds" if first else "_bound")
                first = False
        ax.set_ylabel(axis_label(*coords[i]))
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(_time_label(plant))
    _figure_legend(fig, axes[0], title)
    return fig


def plot_estimates(results: Sequence[SimulationResult], names: Sequence[str] = (),
                   title: str = "", *, plant: Any = None) -> Figure:
    """θ̂ against the true θ (left) and the estimation errors (right), one row per θ_j.

    Parameters
    ----------
    results : sequence of SimulationResult
    names : sequence of str, optional
        Parameter names (default: the plant's ``theta_names``).
    title : str
    plant : Plant, optional
        Supplies the parameter names and units.

    Returns
    -------
    matplotlib.figure.Figure
        The legends name every estimate and the true values ("p5 true = 1.1").

    Raises
    ------
    ValueError
        If the plant has no parameters.
    """
    results = list(results)
    p = results[0].theta_hat.shape[1]
    if p == 0:
        raise ValueError("plot_estimates needs a plant with parameters (ntheta >= 1)")
    coords = coordinates("theta", p, plant, results, names)
    fig, axes = _figure(p, 2, figsize=(10, 2.3 * p + 0.8), sharex=True)
    many = len(results) > 1
    for j in range(p):
        name, unit = coords[j]
        dn = display_name(name)
        left, right = axes[j]
        trues: list[float] = []
        for k, r in enumerate(results):
            suffix = f" ({r.label})" if many else ""
            style = dict(color=f"C{k % 10}", ls=_STYLES[k % len(_STYLES)], lw=1.2)
            left.plot(r.t[:-1], r.theta_hat[:, j], label=f"{dn} estimate{suffix}", **style)
            right.plot(r.t[:-1], r.theta_hat[:, j] - r.theta_true[j],
                       label=f"{dn} error{suffix}", **style)
            v = float(r.theta_true[j])
            if not any(np.isclose(v, w) for w in trues):
                trues.append(v)
                # A line over the run (not axhline): the autoscaled limits include it.
                left.plot(r.t[[0, -2]], [v, v], color="k", ls=(0, (4, 2)), lw=0.9,
                          label=f"{dn} true = {v:g}")
        right.axhline(0.0, color="0.6", lw=0.6)
        left.set_ylabel(axis_label(name, unit))
        right.set_ylabel(f"{dn} estimate − true [{unit}]" if unit else
                         f"{dn} estimate − true")
        for ax in (left, right):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel(_time_label(plant))
    if title:
        fig.suptitle(title)
    return fig


def plot_cost(results: Sequence[SimulationResult], title: str = "", optimal: bool = True,
              *, plant: Any = None) -> Figure:
    """Optimal cost V_N per step (or the realized stage cost ℓ), log scale.

    Parameters
    ----------
    results : sequence of SimulationResult
    title : str
    optimal : bool
        The optimal cost of the MPC problem (True) or the stage cost of the true loop.
    plant : Plant, optional
        Only for the time axis.

    Returns
    -------
    matplotlib.figure.Figure
        The cost is dimensionless (the weights Q, R absorb the units): "[–]".
    """
    results = list(results)
    fig, axes = _figure(1, 1, figsize=(8, 3.5))
    ax = axes[0, 0]
    for j, r in enumerate(results):
        y = r.optimal_cost if optimal else r.stage_cost
        ax.semilogy(r.t[:-1], np.maximum(y, 1e-12), color=f"C{j % 10}",
                    ls=_STYLES[j % len(_STYLES)], lw=1.2, label=r.label)
    ax.set_xlabel(_time_label(plant))
    ax.set_ylabel("optimal cost $V_N$ [–]" if optimal else "stage cost ℓ(x, u) [–]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig


# ---------------------------------------------------------------------- design
def plot_terminal_region(design, result: SimulationResult | None = None,
                         dims: tuple[int, int] = (0, 1), title: str = "") -> Figure:
    """The terminal set Ω in a plane of two states, with a closed-loop trajectory.

    Ω = {x : (x − x_e)ᵀ P (x − x_e) ≤ α} is drawn as its section through x_e (the other
    states at x_e) and, for more than two states, its projection onto the plane (where
    the projected trajectory must be while the state is in Ω).

    Parameters
    ----------
    design : Design
    result : SimulationResult, optional
        A closed loop. For a run to the equilibrium the state itself is drawn ("closed-loop
        state"); for a moving reference the error shifted to x_e, ``x − x_r + x_e``.
    dims : (int, int)
        The two states of the plane.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .sets import Ellipsoid

    plant = design.plant
    dims = (int(dims[0]), int(dims[1]))
    fig, axes = _figure(1, 1, figsize=(6, 6))
    ax = axes[0, 0]
    omega = design.terminal
    P, alpha, x_e = omega.P, omega.alpha, omega.x_e
    plane = list(dims)

    def closed(v):
        return np.vstack([v, v[:1]]).T

    # Section: the ellipse of the 2x2 block of P; projection: Ω's own (Ellipsoid.vertices).
    sec = Ellipsoid(P[np.ix_(plane, plane)], alpha, x_e[plane]).vertices()
    ax.plot(*closed(sec), "g", lw=1.4, label="Ω section through x_e" if plant.nx > 2 else "Ω")
    if plant.nx > 2:
        ax.plot(*closed(Ellipsoid(P, alpha, x_e).vertices(dims)), "g--", lw=1.0,
                label="Ω projection")
    ax.plot(*x_e[plane], "k+", ms=10, label="equilibrium x_e")
    if result is not None:
        if _constant_reference(result) and np.allclose(result.x_ref[0], x_e, atol=1e-12):
            pts, what = result.x, "closed-loop state"
        else:
            pts, what = result.x - result.x_ref + x_e, "closed-loop x − x_r + x_e"
        ax.plot(pts[:, dims[0]], pts[:, dims[1]], "b.-", ms=2, lw=0.8, label=what)
        inside = np.flatnonzero(omega.contains(pts))
        start_in = bool(inside.size and inside[0] == 0)
        ax.plot(pts[0, dims[0]], pts[0, dims[1]], "ro",
                label="start (in Ω)" if start_in else "start")
        if inside.size and not start_in:
            k = int(inside[0])
            ax.plot(pts[k, dims[0]], pts[k, dims[1]], "*", color="darkorange", ms=11,
                    label=f"enters Ω, t = {result.t[k]:.3g} s")
    _plane_labels(ax, plant, dims)
    ax.grid(alpha=0.3)
    _figure_legend(fig, ax)
    if title:
        ax.set_title(title)
    return fig


def plot_tightened(design, dims: tuple[int, int] = (2, 3), stages: Sequence[int] | None = None,
                   title: str = "") -> Figure:
    """The tightened state sets (left) and the tube sections (right) in a 2-D plane.

    Left: X, W's region (when W was bounded over one) and the tightened sets
    ``(X ∩ W region) ⊖ T_k`` of the chosen stages, stage 0 being ``X ∩ W region``.
    Right: the tube sections T_k (deviations of the true state from the nominal plan).
    All are projections onto ``dims``.

    Parameters
    ----------
    design : Design
    dims : (int, int)
        The two states of the plane (default the manipulator's velocities).
    stages : sequence of int, optional
        Default: about five stages from 0 to N, N included.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    plant = design.plant
    dims = (int(dims[0]), int(dims[1]))
    N = design.N
    if stages is None:
        stages = sorted(set(range(0, N + 1, max(1, N // 4))) | {N})
    stages = [int(k) for k in stages]
    labels = stage_set_labels(design, stages)
    fig, axes = _figure(1, 2, figsize=(13, 4.8))
    left, right = axes[0]
    plant.X.plot(left, dims=dims, fill=False, edgecolor="k", ls="--", lw=1.0, label="X")
    region = design.W_region
    if region is not None:
        # Wide and light, beneath the others: visible where X ∩ region coincides with it.
        # a wide grey band under the sets: visible where X ∩ W region's own edge covers it
        region[0].plot(left, dims=dims, fill=False, edgecolor="0.6", lw=6.0, zorder=0.5,
                       alpha=0.6, label="W region")
    for i, k in enumerate(stages):
        color = f"C{i % 10}"
        design.X_tight[k].plot(left, dims=dims, fill=False, edgecolor=color, alpha=1.0,
                               lw=1.2, label=labels[k])
        if k > 0:
            design.tube[k].plot(right, dims=dims, fill=False, edgecolor=color, alpha=1.0,
                                lw=1.2, label=tube_name(design, k))
    left.set_title("tightened state sets")
    right.set_title(f"tube sections ${tube_name(design)}_k$ (deviation from the nominal plan)")
    dev = [f"Δ{display_name(n)}" + (f" [{u}]" if u else "") for n, u in
           _plane_labels(left, plant, dims)]
    right.set_xlabel(dev[0])
    right.set_ylabel(dev[1])
    for ax in (left, right):
        # Outside, right of each panel: the sets fill the plane.
        ax.legend(fontsize=8.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def save(fig, path: str | Path) -> Path:
    """Save a figure as PNG (110 dpi); the parent folder is created.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        The PNG file.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


__all__ = ["axis_label", "coordinates", "display_name", "markdown_table", "md_escape",
           "plot_cost", "plot_estimates", "plot_inputs", "plot_terminal_region",
           "plot_tightened", "plot_tracking", "save", "stage_set_labels"]
