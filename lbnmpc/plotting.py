"""Matplotlib figures of designs and closed loops (the paper's Figs. 2–10)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .simulation import SimulationResult


def _subplots(nrows: int = 1, ncols: int = 1, figsize=(8, 4), **kw):
    """A figure outside pyplot's global figure manager (no backend switch, no leaks)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def _names(r: SimulationResult, n: int) -> list[str]:
    return list(r.meta.get("state_names", [f"x{i + 1}" for i in range(n)]))


def plot_tracking(results: Sequence[SimulationResult], title: str = "", errors: bool = False):
    """States (or tracking errors) of several closed loops, with the reference."""
    nx = results[0].x.shape[1]
    fig, axes = _subplots(nx, 1, figsize=(8, 1.9 * nx), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        for r in results:
            y = r.x[:, i] - r.x_ref[:, i] if errors else r.x[:, i]
            ax.plot(r.t, y, label=r.label)
        if not errors:
            ax.plot(results[0].t, results[0].x_ref[:, i], "k", lw=0.8, label="reference")
        ax.set_ylabel(("e_" if errors else "") + _names(results[0], nx)[i])
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_inputs(results: Sequence[SimulationResult], u_max: float | None = None,
                title: str = ""):
    """Inputs with the input bounds."""
    nu = results[0].u.shape[1]
    fig, axes = _subplots(nu, 1, figsize=(8, 2.2 * nu), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        for r in results:
            ax.plot(r.t[:-1], r.u[:, i], label=r.label)
        if u_max is not None:
            ax.axhline(u_max, color="r", ls="--", lw=0.8)
            ax.axhline(-u_max, color="r", ls="--", lw=0.8)
        ax.set_ylabel(f"u{i + 1}")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_estimates(results: Sequence[SimulationResult], names: Sequence[str] = (),
                   title: str = ""):
    """θ̂ against the true θ, and the estimation errors."""
    p = results[0].theta_hat.shape[1]
    fig, axes = _subplots(2, 1, figsize=(8, 5), sharex=True)
    for r in results:
        for j in range(p):
            nm = names[j] if j < len(names) else f"theta{j + 1}"
            axes[0].plot(r.t[:-1], r.theta_hat[:, j], "--", label=f"{nm} estimate ({r.label})")
            axes[0].axhline(r.theta_true[j], color="k", lw=0.8)
            axes[1].plot(r.t[:-1], r.theta_hat[:, j] - r.theta_true[j], label=f"{nm} error")
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=8)
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_cost(results: Sequence[SimulationResult], title: str = "", optimal: bool = True):
    """Optimal cost V_N per step (or the realized stage cost), log scale."""
    fig, ax = _subplots(1, 1, figsize=(8, 3.5))
    for r in results:
        y = r.optimal_cost if optimal else r.stage_cost
        ax.semilogy(r.t[:-1], np.maximum(y, 1e-12), label=r.label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("optimal cost $V_N$" if optimal else "stage cost")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_terminal_region(design, result: SimulationResult | None = None,
                         dims: tuple[int, int] = (0, 1), title: str = ""):
    """The 2-D section of Ω (through x_e) with a trajectory."""
    fig, ax = _subplots(1, 1, figsize=(5, 5))
    P = np.asarray(design.P)[np.ix_(dims, dims)]
    # Section of the ellipsoid with the other coordinates at x_e.
    L = np.linalg.cholesky(np.linalg.inv(P / design.alpha))
    th = np.linspace(0, 2 * np.pi, 200)
    pts = (L @ np.vstack([np.cos(th), np.sin(th)])).T + design.plant.x_e[list(dims)]
    ax.plot(pts[:, 0], pts[:, 1], "g", label="Ω section")
    if result is not None:
        e = result.x - result.x_ref
        ax.plot(e[:, dims[0]], e[:, dims[1]], "b.-", ms=2, lw=0.8, label="tracking error")
        ax.plot(e[0, dims[0]], e[0, dims[1]], "ro", label="start")
    names = design.plant.state_names
    ax.set_xlabel(names[dims[0]])
    ax.set_ylabel(names[dims[1]])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_tightened(design, dims: tuple[int, int] = (2, 3), stages: Sequence[int] | None = None):
    """X, X ⊖ C_k and C_k in a 2-D plane."""
    fig, axes = _subplots(1, 2, figsize=(10, 4.5))
    N = design.N
    stages = list(range(0, N + 1, max(1, N // 4))) if stages is None else list(stages)
    for i, k in enumerate(stages):
        color = f"C{i % 10}"
        design.X_tight[k].plot(axes[0], dims=dims, fill=False, edgecolor=color, alpha=1.0, lw=1.2,
                               label=f"X ⊖ C_{k}")
        if k > 0:
            design.tube[k].plot(axes[1], dims=dims, fill=False, edgecolor=color, alpha=1.0, lw=1.2,
                                label=f"C_{k}")
    for ax, t in zip(axes, ("tightened state sets", "tube cross-sections C_k"), strict=True):
        ax.set_title(t)
        ax.set_xlabel(design.plant.state_names[dims[0]])
        ax.set_ylabel(design.plant.state_names[dims[1]])
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def save(fig, path: str | Path) -> Path:
    """Save and close a figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
