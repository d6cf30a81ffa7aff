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
neighbours (the minimum lies between them); where the slope's first step is refused the
other direction is tried, so a wrong slope costs an SDP, not the pick. Outside the pool
a rate is judged by ``share_∞`` (what brings the walk into the pool), inside by
``share_N``. Where a dual is not available the slope is unknown and both neighbours are
tried. A solver failure (no verdict) is stepped over in either direction, and so is a
rate without a solution above a feasible one (infeasibility is monotone in ρ: that is a
failure too, Clarabel's "insufficient progress" on the two-link arm at 0.97).

The search is local: it finds the grid's best pick where ``share_N`` is unimodal in ρ and
``share_∞`` is unimodal outside the pool (every shipped plant; ``tests/test_rate_search.py``
compares it with a scan of the whole grid on stand-ins and on two plants), with fewer
SDPs than a scan: on the chain of 12 pendula 2 instead of 7.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: The rate the search starts from (the grid's value nearest to it).
START_RHO = 0.95
#: What ``solve`` returns when the solver failed (no verdict on feasibility).
FAILED = "failed"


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
    root = float(np.sqrt(max(gamma, 0.0)))      # a solver's −1e-12 is 0
    s_n = (1 - rho ** N) / (1 - rho)
    ds_n = ((1 - rho ** N) - N * rho ** (N - 1) * (1 - rho)) / (1 - rho) ** 2
    s_i, ds_i = 1 / (1 - rho), 1 / (1 - rho) ** 2
    dg = 2 * rho * dgamma_drho2
    droot = dg / (2 * root) if root > 0 else float("nan")
    return (root * s_n, root * ds_n + s_n * droot, root * s_i, root * ds_i + s_i * droot)


def search_rate(solve: Callable[[float], tuple | None], grid: tuple[float, ...], N: int, *,
                terminal_share: float, start: float = START_RHO,
                prefetch: Callable[[float], None] | None = None
                ) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The pick of the module's rule over the rates the walk solves.

    Parameters
    ----------
    solve : callable
        ``solve(ρ)`` → ``(E, Y, γ, Λ, dγ/dρ²)``, None when infeasible, or :data:`FAILED`
        when the solver gave no verdict.
    grid : tuple of float
        Rates allowed.
    N : int
        Horizon.
    terminal_share : float
        Largest ``share_∞`` of a preferred rate.
    start : float
        Where the walk starts (the nearest grid value).
    prefetch : callable, optional
        ``prefetch(ρ)``: told the rate below the start before the start is solved, so a
        caller with a second core can solve it meanwhile (``solve`` is then asked for it
        like any other rate; the walk is the same).

    Returns
    -------
    pick : dict or None
        ``rho, share, share_inf, sol`` of the pick (None when no rate was feasible).
    tried : list of dict
        Per rate solved (highest ρ first): ``rho, feasible`` and, when feasible, ``share,
        share_inf`` (``failed: True`` where the solver gave no verdict).

    Raises
    ------
    ValueError
        An empty grid or a rate outside (0, 1).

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
    if not rates or not all(0.0 < r < 1.0 for r in rates):
        raise ValueError(f"the grid of rates must be non-empty with every rate in (0, 1), "
                         f"got {list(grid)}")
    seen: dict[int, dict[str, Any] | str | None] = {}

    def at(i: int) -> dict[str, Any] | str | None:
        if i not in seen:
            sol = solve(rates[i])
            if sol is None or isinstance(sol, str):
                seen[i] = FAILED if isinstance(sol, str) else None
            else:
                s_n, ds_n, s_i, ds_i = share_slopes(rates[i], sol[2], sol[4], N)
                seen[i] = {"rho": rates[i], "share": s_n, "share_inf": s_i,
                           "slope": ds_n, "slope_inf": ds_i, "sol": sol[:4]}
        return seen[i]

    def solved(r: Any) -> bool:
        return isinstance(r, dict)

    def pooled(r: dict[str, Any]) -> tuple[bool, float]:
        # outside the pool a rate is judged by what steers there: share_∞
        out = r["share_inf"] > terminal_share
        return (out, r["share_inf"] if out else r["share"])

    def toward_pool(r: dict[str, Any]) -> int:
        if r["share_inf"] > terminal_share:
            return _sign_down(r["slope_inf"])
        return _sign_down(r["slope"])

    def walk(i: int, key, direction) -> None:
        r = at(i)
        assert solved(r)
        first = direction(r)
        # the slope's direction first; the other one when its first step is refused
        for d in ((first, -first) if first else (-1, 1)):
            moved = False
            while 0 <= i + d < len(rates):
                j = i + d
                nxt = at(j)
                while (nxt is FAILED or (nxt is None and d > 0)) and 0 <= j + d < len(rates):
                    # The solver failed (no verdict), or no solution above a feasible
                    # rate (infeasibility is monotone: a failure too): the next rate.
                    j += d
                    nxt = at(j)
                if not solved(nxt) or key(nxt) >= key(r):
                    break
                i, r, moved = j, nxt, True
                turn = direction(r)
                if turn and turn != d:
                    break       # the minimum lies between the last two rates
            if moved:
                break

    i = int(np.argmin([abs(r - start) for r in rates]))
    if prefetch is not None and i > 0:
        prefetch(rates[i - 1])     # the walk's likeliest second rate (every chain's)
    while not solved(at(i)) and i + 1 < len(rates):
        i += 1              # infeasible here, so at every lower rate too (or failed)
    if solved(at(i)):
        walk(i, pooled, toward_pool)
        feasible = {j: r for j, r in seen.items() if solved(r)}
        if all(r["share_inf"] > terminal_share for r in feasible.values()):
            # No rate leaves a terminal set: the least share_N over the feasible ones.
            best = min(feasible, key=lambda j: feasible[j]["share"])
            walk(best, lambda r: r["share"], lambda r: _sign_down(r["slope"]))
    feasible = [r for r in seen.values() if solved(r)]
    pool = [r for r in feasible if r["share_inf"] <= terminal_share] or feasible
    pick = min(pool, key=lambda r: r["share"]) if pool else None
    tried = [{"rho": r["rho"], "feasible": True, "share": r["share"],
              "share_inf": r["share_inf"]} if solved(r) else
             {"rho": rates[j], "feasible": False, **({"failed": True} if r is FAILED else {})}
             for j, r in sorted(seen.items(), reverse=True)]
    return pick, tried


def _sign_down(slope: float) -> int:
    """The step (−1 down, +1 up) that lowers a quantity of this slope in ρ; 0 unknown."""
    if not np.isfinite(slope) or slope == 0:
        return 0
    return -1 if slope > 0 else 1
