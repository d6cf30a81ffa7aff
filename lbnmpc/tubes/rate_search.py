"""The choice of a contraction tube's rate ρ on a grid: a local search that the SDP's own
slope steers.

Each ρ costs one SDP (:func:`lbnmpc.tubes.contraction_lmi.contraction_lmi`; 2–2.5 s at
nx = 24). Of the feasible rates the pick is the least share of a facet's room at stage N,
``share_N = sqrt(γ) (1 − ρ^N) / (1 − ρ)``, among those whose infinite tube takes at most
``terminal_share`` of the room (``share_∞ = sqrt(γ) / (1 − ρ)``; they leave a robust
terminal set of the metric's own shape), else the least ``share_N``.

The search starts at the grid value nearest :data:`START_RHO` and walks to neighbours.
The direction comes from the derivative of each share: ``γ(ρ)`` is the SDP's optimal value
and ``dγ/d(ρ²) = −Σ ⟨Z_i, E⟩`` with ``Z_i`` the dual of the ``ρ² E`` block of each
contraction LMI (the envelope theorem). The walk stops when a neighbour is no better (or
infeasible: feasibility is monotone in ρ), or when the slope changes sign between two
neighbours (the minimum lies between them). Where a dual is not available the slope is
unknown and both neighbours are tried. A rate above a feasible one without a solution is
the solver's failure (Clarabel's "insufficient progress" on the two-link arm at 0.97), not
infeasibility: the walk goes on to the next rate up.

The search is local; it finds the grid's best pick where ``share_N`` is unimodal in ρ, as
on every shipped plant. Results are the same as the top-down scan of earlier releases,
with fewer SDPs: on the chain of 12 pendula 2 solves instead of 7.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: The rate the search starts from (the grid's value nearest to it).
START_RHO = 0.95


def share_slopes(rho: float, gamma: float, dgamma_drho2: float, N: int
                 ) -> tuple[float, float, float, float]:
    """``share_N``, ``share_∞`` and their derivatives in ρ, from ``γ`` and its slope.

    Parameters
    ----------
    rho : float
    gamma : float
        The SDP's optimal value (the squared largest share of one step of the tube).
    dgamma_drho2 : float
        ``dγ / d(ρ²)`` (nan when unknown).
    N : int
        Horizon.

    Returns
    -------
    tuple of float
        ``share_N, d share_N / dρ, share_∞, d share_∞ / dρ`` (the derivatives nan when
        the slope is unknown).

    Examples
    --------
    >>> s, ds, si, dsi = share_slopes(0.5, 4.0, 0.0, 1)
    >>> s, ds, si, dsi
    (2.0, 0.0, 4.0, 8.0)
    """
    root = float(np.sqrt(gamma))
    s_n = (1 - rho ** N) / (1 - rho)
    ds_n = ((1 - rho ** N) - N * rho ** (N - 1) * (1 - rho)) / (1 - rho) ** 2
    s_i, ds_i = 1 / (1 - rho), 1 / (1 - rho) ** 2
    dg = 2 * rho * dgamma_drho2
    droot = dg / (2 * root) if root > 0 else float("nan")
    return (root * s_n, root * ds_n + s_n * droot, root * s_i, root * ds_i + s_i * droot)


def search_rate(solve: Callable[[float], tuple | None], grid: tuple[float, ...], N: int, *,
                terminal_share: float, start: float = START_RHO
                ) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The pick of the module's rule over the rates the walk solves.

    Parameters
    ----------
    solve : callable
        ``solve(ρ)`` → ``(E, Y, γ, Λ, dγ/dρ²)`` or None when infeasible.
    grid : tuple of float
        Rates allowed.
    N : int
        Horizon.
    terminal_share : float
        Largest ``share_∞`` of a preferred rate.
    start : float
        Where the walk starts (the nearest grid value).

    Returns
    -------
    pick : dict or None
        ``rho, share, share_inf, sol`` of the pick (None when no rate was feasible).
    tried : list of dict
        Per rate solved (highest ρ first): ``rho, feasible`` and, when feasible, ``share,
        share_inf``.

    Examples
    --------
    A stand-in for the SDP, ``γ = c / (ρ − 0.6)`` (infeasible below 0.6): the walk from
    0.95 goes down to the least share at stage 10 and stops at the first worse rate.

    >>> c = 5e-4
    >>> def solve(rho):
    ...     if rho <= 0.6:
    ...         return None
    ...     return None, None, c / (rho - 0.6), None, -c / (rho - 0.6) ** 2 / (2 * rho)
    >>> grid = (0.5, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)
    >>> pick, tried = search_rate(solve, grid, 10, terminal_share=0.9)
    >>> pick["rho"], [t["rho"] for t in tried]
    (0.8, [0.95, 0.93, 0.9, 0.85, 0.8, 0.7])
    >>> min(grid[1:], key=lambda r: share_slopes(r, c / (r - 0.6), 0.0, 10)[0])
    0.8
    """
    rates = sorted(set(float(r) for r in grid))
    seen: dict[int, dict[str, Any] | None] = {}

    def at(i: int) -> dict[str, Any] | None:
        if i not in seen:
            sol = solve(rates[i])
            if sol is None:
                seen[i] = None
            else:
                s_n, ds_n, s_i, ds_i = share_slopes(rates[i], sol[2], sol[4], N)
                seen[i] = {"rho": rates[i], "share": s_n, "share_inf": s_i,
                           "slope": ds_n, "slope_inf": ds_i, "sol": sol[:4]}
        return seen[i]

    def pooled(r: dict[str, Any]) -> tuple[bool, float]:
        return (r["share_inf"] > terminal_share, r["share"])

    def toward_pool(r: dict[str, Any]) -> int:
        if r["share_inf"] > terminal_share:
            return _sign_down(r["slope_inf"])
        return _sign_down(r["slope"])

    def walk(i: int, key, direction) -> None:
        r = at(i)
        assert r is not None
        first = direction(r)
        for d in ((first,) if first else (-1, 1)):
            moved = False
            while 0 <= i + d < len(rates):
                j = i + d
                nxt = at(j)
                while nxt is None and d > 0 and j + 1 < len(rates):
                    # No solution above a feasible rate is the solver's failure, not
                    # infeasibility (which is monotone): the rate above is tried.
                    j += 1
                    nxt = at(j)
                if nxt is None or key(nxt) >= key(r):
                    break
                i, r, moved = j, nxt, True
                turn = direction(r)
                if turn and turn != d:
                    break       # the minimum lies between the last two rates
            if moved:
                break

    i = int(np.argmin([abs(r - start) for r in rates]))
    while at(i) is None and i + 1 < len(rates):
        i += 1              # infeasible here, so at every lower rate too
    if at(i) is not None:
        walk(i, pooled, toward_pool)
        feasible = {j: r for j, r in seen.items() if r is not None}
        if all(r["share_inf"] > terminal_share for r in feasible.values()):
            # No rate leaves a terminal set: the least share_N over the feasible ones.
            best = min(feasible, key=lambda j: feasible[j]["share"])
            walk(best, lambda r: r["share"], lambda r: _sign_down(r["slope"]))
    feasible = [r for r in seen.values() if r is not None]
    pool = [r for r in feasible if r["share_inf"] <= terminal_share] or feasible
    pick = min(pool, key=lambda r: r["share"]) if pool else None
    tried = [{"rho": rates[j], "feasible": False} if r is None else
             {"rho": r["rho"], "feasible": True, "share": r["share"],
              "share_inf": r["share_inf"]}
             for j, r in sorted(seen.items(), reverse=True)]
    return pick, tried


def _sign_down(slope: float) -> int:
    """The step (−1 down, +1 up) that lowers a quantity of this slope in ρ; 0 unknown."""
    if not np.isfinite(slope) or slope == 0:
        return 0
    return -1 if slope > 0 else 1
