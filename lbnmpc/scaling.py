"""Scale-aware default weights: Bryson's rule on the room around the equilibrium.

A default such as ``Q_tube = I, R_tube = 10 I`` means different things in different units:
with a heat input in the thousands of watts, ``R = 10`` is no weight at all relative to a
state in kelvin squared, and the LQR tube gain is effectively open loop (or violent, the
other way round). The defaults of :func:`lbnmpc.design.design` are therefore derived from
the constraint sets:

* ``ρ_x[i]``, ``ρ_u[j]``: the distance from ``x_e`` (``u_e``) to the nearer bound of the
  interval hull of X (U) in component i (j) — the room a component has;
* Bryson's rule: ``Q_B = diag(1/ρ_x²)``, ``R_B = diag(1/ρ_u²)``, so a deviation of
  the full room costs 1 in every component, whatever the units;
* the tube gain ``K_tube = dlqr(Q_B, r R_B)`` with the scalar ``r`` chosen on a
  logarithmic grid to balance the two tightenings it trades: an aggressive gain (small r)
  keeps the tube ``C_N`` small (state rows) but makes ``K_tube C_N`` large (input rows), a
  gentle one the opposite. The worst share of the room any state or input row loses at
  stage N, ``max_i offset_i / room_i``, is computed for the linear tube ``⊕_{j<N} A_K^j W``
  (exact for a box W, cheap; the sound tube of the design adds the remainder on top), and
  the gentlest r whose worst share is within :data:`SLACK` (1.5) times the least is kept:
  input room is what lets the plan reach Ω from afar and pay for a steady input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: The grid of r (R_tube = r R_B): 10^-3 .. 10^4, four points per decade.
R_GRID = tuple(float(v) for v in 10.0 ** np.linspace(-3.0, 4.0, 29))
#: How much worse than the best balance the chosen (gentlest) gain may be.
SLACK = 1.5


def _hull(S: Any):
    return S if hasattr(S, "lb") and hasattr(S, "ub") else S.interval_hull()


def room(S: Any, center: NDArray[np.float64], what: str, names: tuple[str, ...]
         ) -> NDArray[np.float64]:
    """Per component, the distance from ``center`` to the nearer bound of S's hull.

    Raises
    ------
    ValueError
        When ``center`` is on or outside a bound (no room: no design is possible), naming
        the component.
    """
    h = _hull(S)
    r = np.minimum(np.asarray(h.ub, float) - center, center - np.asarray(h.lb, float))
    bad = np.flatnonzero(~(r > 0))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{what}: the equilibrium component {names[i]} = {center[i]:.6g} "
                         f"lies on or outside its bounds [{h.lb[i]:.6g}, {h.ub[i]:.6g}]: "
                         f"there is no room for a tube; move the equilibrium or widen the set")
    return r


@dataclass(frozen=True)
class TubeWeights:
    """The default tube weights and how they were chosen.

    Attributes
    ----------
    Q_tube, R_tube : ndarray
        ``Q_B`` and ``r R_B``.
    rho_x, rho_u : ndarray
        The rooms ``ρ_x``, ``ρ_u`` of Bryson's rule.
    r : float
        The chosen input-weight factor.
    worst_share : float
        ``max_i offset_i / room_i`` of the linear tube at stage N for that r (< 1: every
        tightened set is non-empty before the remainder).
    grid : tuple of (float, float)
        ``(r, worst_share)`` for every r of the grid with a stabilizing gain.
    """

    Q_tube: NDArray[np.float64]
    R_tube: NDArray[np.float64]
    rho_x: NDArray[np.float64]
    rho_u: NDArray[np.float64]
    r: float
    worst_share: float
    grid: tuple[tuple[float, float], ...]

    def R_at(self, r: float) -> NDArray[np.float64]:
        """The input weight ``r R_B`` of factor ``r`` (the chosen one is :attr:`R_tube`)."""
        return r * np.diag(1.0 / self.rho_u ** 2)

    def stiffer(self) -> list[float]:
        """The factors to retry, decade by decade below the chosen ``r`` (stiffest last),
        when the chosen gain's tube has no remainder fixed point (see :func:`lbnmpc.design`).
        """
        below = sorted((r for r, _ in self.grid if r < self.r), reverse=True)
        per_decade = max(1, round((len(R_GRID) - 1) / np.log10(R_GRID[-1] / R_GRID[0])))
        return below[per_decade - 1::per_decade]

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary (for the design's diagnostics)."""
        return {"rule": "Bryson on the room around (x_e, u_e), r balanced on the linear tube",
                "rho_x": self.rho_x.tolist(), "rho_u": self.rho_u.tolist(), "r": self.r,
                "worst_share": self.worst_share, "grid": [list(g) for g in self.grid]}


def linear_tube_shares(A_K: NDArray[np.float64], K: NDArray[np.float64], W: Any, N: int,
                       X: Any, U: Any, x_e: NDArray[np.float64], u_e: NDArray[np.float64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Share of the room each row of X and U loses at stage N to ``⊕_{j<N} A_K^j W``.

    Exact support functions of the zonotope sum (W a box: center c, radii w): row ``H_i``
    loses ``Σ_j H_i A_K^j c + |H_i A_K^j| w``.
    """
    HX, hX = _rows(X)
    HU, hU = _rows(U)
    c, w = np.asarray(W.center, float), np.asarray(W.radius, float)
    ox, ou = np.zeros(HX.shape[0]), np.zeros(HU.shape[0])
    M = np.eye(A_K.shape[0])
    for _ in range(int(N)):
        ox += HX @ M @ c + np.abs(HX @ M) @ w
        KM = K @ M
        ou += HU @ KM @ c + np.abs(HU @ KM) @ w
        M = A_K @ M
    return ox / (hX - HX @ x_e), ou / (hU - HU @ u_e)


def _rows(S: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    P = S.to_hpolytope() if hasattr(S, "to_hpolytope") else S
    return np.asarray(P.H, float), np.asarray(P.h, float)


def default_tube_weights(A: NDArray[np.float64], B: NDArray[np.float64], W: Any, N: int,
                         X: Any, U: Any, x_e: NDArray[np.float64], u_e: NDArray[np.float64],
                         state_names: tuple[str, ...], input_names: tuple[str, ...]
                         ) -> TubeWeights:
    """Bryson's ``Q_B``, ``R_B`` and the balancing factor r (see the module docstring).

    Parameters
    ----------
    A, B : ndarray
        The linearization at the equilibrium.
    W : Box
        The model-error bound.
    N : int
        Horizon.
    X, U : Box or HPolytope
        The constraint sets the tube tightens (already intersected with W's region).
    x_e, u_e : ndarray
        The equilibrium.
    state_names, input_names : tuple of str
        For error messages.
    """
    from .terminal import doubling_gain, lqr_gain

    rho_x = room(X, x_e, "X", state_names)
    rho_u = room(U, u_e, "U", input_names)
    Qb, Rb = np.diag(1.0 / rho_x ** 2), np.diag(1.0 / rho_u ** 2)
    grid: list[tuple[float, float]] = []
    checked = False  # stabilizability (PBH) is checked once, by the first lqr_gain
    for r in R_GRID:
        K = doubling_gain(A, B, Qb, r * Rb) if checked else None
        if K is None:
            try:
                K = lqr_gain(A, B, Qb, r * Rb)
                checked = True
            except (ValueError, np.linalg.LinAlgError):
                continue
        A_K = A + B @ K
        if np.max(np.abs(np.linalg.eigvals(A_K))) >= 1:
            continue
        sx, su = linear_tube_shares(A_K, K, W, N, X, U, x_e, u_e)
        share = float(max(sx.max(), su.max()))
        grid.append((r, share))
    if not grid:
        raise ValueError("no tube gain dlqr(Q_B, r R_B) stabilizes the linearization for r "
                         f"in [{R_GRID[0]:g}, {R_GRID[-1]:g}]; pass tube_gain= or Q_tube=, "
                         "R_tube= explicitly")
    # Among the gains within SLACK of the best balance take the gentlest (largest r): the
    # input room K_tube C_N leaves is what lets the plan reach Ω from afar and pay for a
    # reference's steady input, and the state rows then lose at most SLACK × the least.
    least = min(sh for _, sh in grid)
    r, share = max((g for g in grid if g[1] <= SLACK * least), key=lambda g: g[0])
    return TubeWeights(Q_tube=Qb, R_tube=r * Rb, rho_x=rho_x, rho_u=rho_u, r=r,
                       worst_share=share, grid=tuple(grid))
