"""The contraction tube's rate judged by its difference-inclusion sets.

Where the walk of :mod:`lbnmpc.tubes.rate_search` (steered by the ellipsoids' slope) ends
outside the pool, :func:`ldi_scan` solves the grid's rates from the top and judges each by
the largest share of a facet's room the sets of :mod:`lbnmpc.tubes.ldi` take at stage N
(:func:`ldi_share`). Used by :func:`lbnmpc.tubes.contraction.contraction_tube`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .ldi import closed_loop_vertices, ldi_gaps, ldi_offsets
from .rate_search import FAILED, share_slopes


def plant_metric(E: NDArray[np.float64], Y: NDArray[np.float64], Sx: NDArray[np.float64],
                 Su: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``P_δ`` and ``K_δ`` in plant coordinates from the LMIs' scaled ``E`` and ``Y``.

    Parameters
    ----------
    E, Y : ndarray
        The LMIs' ``E = P⁻¹`` and ``Y = K E`` in scaled coordinates.
    Sx, Su : ndarray
        The diagonal scalings (``x = Sx x̃``, ``u = Su ũ``).

    Returns
    -------
    (ndarray, ndarray)
        ``P_δ`` (symmetrized) and ``K_δ``.

    Examples
    --------
    >>> import numpy as np
    >>> P, K = plant_metric(np.eye(1), -0.5 * np.eye(1), 2 * np.eye(1), np.eye(1))
    >>> float(P[0, 0]), float(K[0, 0])
    (0.25, -0.25)
    """
    P = np.linalg.inv(Sx @ E @ Sx)
    return 0.5 * (P + P.T), Su @ Y @ np.linalg.inv(E) @ np.diag(1 / np.diag(Sx))


def ldi_share(sol: tuple, N: int, hull: Any, Sx: NDArray[np.float64],
              Su: NDArray[np.float64], Wv: NDArray[np.float64], dirs: tuple) -> float:
    """The difference inclusion's largest share of a facet's room at stage N for the
    LMIs' solution.

    Parameters
    ----------
    sol : tuple
        ``(E, Y, ...)`` in scaled coordinates.
    N : int
        Horizon.
    hull : JacobianHull
        Its vertices ``A_i``, ``B_i``.
    Sx, Su : ndarray
        The scalings of :func:`plant_metric`.
    Wv : ndarray
        The model error's vertices.
    dirs : tuple
        ``(H_x, H_u, room)``: the state and input facet rows and their rooms at the
        equilibrium (states first).

    Returns
    -------
    float
        ``max_j h_{T_N}(row_j) / room_j``.
    """
    Hx, Hu, room = dirs
    _, K = plant_metric(sol[0], sol[1], Sx, Su)
    gaps = ldi_gaps(closed_loop_vertices(hull.A, hull.B, K), Wv, int(N))
    return float(np.max(ldi_offsets(gaps, np.vstack([Hx, Hu @ K]))[-1] / room))


def ldi_scan(solve: Callable[[float], Any], grid: tuple[float, ...], N: int, hull: Any,
             Sx: NDArray[np.float64], Su: NDArray[np.float64], Wv: NDArray[np.float64],
             dirs: tuple, terminal_share: float
             ) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The rates of the grid from the top down, judged by the difference inclusion's share
    at stage N (the pool rule of :mod:`lbnmpc.tubes.rate_search`, ``share_∞`` the
    ellipsoids': what the metric's own terminal set needs); the scan stops at the first
    infeasible rate (infeasibility is monotone in ρ) or after two rates in a row worse
    than the best (the share is unimodal in ρ on every plant tried; a miss costs
    optimality, not soundness).

    Parameters
    ----------
    solve : callable
        ``solve(ρ)`` as for :func:`~lbnmpc.tubes.rate_search.search_rate`.
    grid : tuple of float
        Rates allowed.
    N, hull, Sx, Su, Wv, dirs
        As for :func:`ldi_share`.
    terminal_share : float
        Largest ellipsoid ``share_∞`` of a preferred rate.

    Returns
    -------
    pick : dict or None
        ``rho, share, share_inf, share_ellipsoid, sol`` of the pick.
    tried : list of dict
        Per rate solved (highest first).
    """
    tried: list[dict[str, Any]] = []
    worse = 0
    for rho in sorted({float(r) for r in grid}, reverse=True):
        if worse >= 2:
            break                        # two rates in a row past the best: it lies above
        sol = solve(rho)
        if sol is None or sol == FAILED:
            tried.append({"rho": rho, "feasible": False, **({"failed": True} if sol else {})})
            if sol is None:
                break                    # infeasibility is monotone in ρ
            continue
        ell, _, share_inf, _ = share_slopes(rho, sol[2], sol[4], int(N))
        share = ldi_share(sol, N, hull, Sx, Su, Wv, dirs)
        best = min((t["share"] for t in tried if t["feasible"]), default=np.inf)
        worse = worse + 1 if share > best else 0
        tried.append({"rho": rho, "feasible": True, "share": share,
                      "share_inf": share_inf, "share_ellipsoid": ell, "sol": sol[:4]})
    ok = [t for t in tried if t["feasible"]]
    pool = [t for t in ok if t["share_inf"] <= terminal_share] or ok
    pick = min(pool, key=lambda t: t["share"]) if pool else None
    return pick, [{k: v for k, v in t.items() if k != "sol"} for t in tried]
