"""Stage-wise constraint tightening ``X ⊖ C_k`` and ``U ⊖ K C_k`` (Chisci et al. 2001).

Each tightened set keeps the rows of the original constraint and only lowers the
offsets by support values, so ``X_k = {x : H x <= h - h_{C_k}(H)}`` is exact and the
OCP sees the same number of constraints at every stage. An empty stage is a design
error reported with the constraint, the stage and the shortfall, never an infeasible
OCP discovered online.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix
from ..sets import Box, HPolytope, as_set

KNOBS = ("bound W over a smaller region (the X/U boxes given to bound_disturbance)",
         "a gentler tube gain K_tube (smaller K·C_k for the inputs, slower decay for states)",
         "a smaller Θ box (theta_box)",
         "a shorter horizon N or a smaller Ts")


class EmptyTighteningError(ValueError):
    """A tightened constraint set ``X ⊖ C_k`` or ``U ⊖ K C_k`` is empty.

    Attributes
    ----------
    kind : str
        "state" or "input".
    stage : int
        The first stage ``k`` that is empty.
    shortfall : float
        By how much it fails: for a box, the largest ``lower - upper`` of a coordinate;
        otherwise the Euclidean slack (negative Chebyshev radius) that is missing.
    constraints : tuple of str
        The offending coordinates/rows, by name where known.
    """

    def __init__(self, message: str, kind: str, stage: int, shortfall: float,
                 constraints: tuple[str, ...]):
        super().__init__(message)
        self.kind = kind
        self.stage = stage
        self.shortfall = shortfall
        self.constraints = constraints


@dataclass(frozen=True, eq=False)
class Tightening:
    """Result of :func:`tighten`: the tightened sets of every stage ``k = 0..N``.

    Attributes
    ----------
    X : tuple of HPolytope
        ``X ⊖ C_k`` (rows of ``X``'s halfspace form, offsets lowered). Exact.
    U : tuple of HPolytope
        ``U ⊖ K C_k``. Exact.
    offsets_x : ndarray, shape (N+1, rows of X)
        ``h_{C_k}(H_i)``, the amounts subtracted from the state offsets.
    offsets_u : ndarray, shape (N+1, rows of U)
        ``h_{C_k}(K' H^u_j)``, the amounts subtracted from the input offsets.
    margins : ndarray, shape (N+1, 2)
        Room left per stage, columns (state, input): the radius of the largest
        Euclidean ball inside ``X_k`` / ``U_k`` (for a box: its smallest half-width).
    K : ndarray
        The tube gain used.
    """

    X: tuple[HPolytope, ...]
    U: tuple[HPolytope, ...]
    offsets_x: NDArray[np.float64]
    offsets_u: NDArray[np.float64]
    margins: NDArray[np.float64]
    K: NDArray[np.float64]

    @property
    def N(self) -> int:
        """Horizon (number of stages minus one)."""
        return len(self.X) - 1


def _box_rows(S: Box | HPolytope) -> tuple[HPolytope, bool]:
    if isinstance(S, Box):
        return S.to_hpolytope(), True
    return S, False


def _row_names(names: Sequence[str] | None, n: int, prefix: str) -> list[str]:
    if names is None or len(names) != n:
        return [f"{prefix}{i + 1}" for i in range(n)]
    return list(names)


def _box_stage_check(h: NDArray[np.float64], n: int, names: list[str], kind: str,
                     k: int, set_name: str, offsets: NDArray[np.float64],
                     orig: NDArray[np.float64]) -> float:
    """Exact per-coordinate emptiness for a box (rows [I; -I]); returns the margin."""
    ub, lb = h[:n], -h[n:]
    width = ub - lb
    bad = np.flatnonzero(width < 0)
    if bad.size:
        parts = []
        for i in bad:
            parts.append(
                f"{kind} {names[i]} (coordinate {i}): original [{-orig[n + i]:.6g}, "
                f"{orig[i]:.6g}], the tube takes {offsets[i]:.6g} off the upper and "
                f"{offsets[n + i]:.6g} off the lower bound, leaving [{lb[i]:.6g}, "
                f"{ub[i]:.6g}] — short by {-width[i]:.6g}")
        worst = float(-width[bad].min())
        msg = (f"{set_name} is empty at stage k={k}: " + "; ".join(parts) + ". "
               "Knobs that shrink the tube: " + "; ".join(KNOBS) + ".")
        raise EmptyTighteningError(msg, kind, k, worst, tuple(names[i] for i in bad))
    return float(0.5 * width.min()) if n else float("inf")


def _poly_stage_check(P: HPolytope, kind: str, k: int, set_name: str,
                      offsets: NDArray[np.float64], orig_h: NDArray[np.float64]) -> float:
    res = P._chebyshev_lp()
    if res.status == 3:
        return float("inf")
    if res.status != 0:
        raise RuntimeError(f"Chebyshev-center LP failed for {set_name}: {res.message}")
    r = float(res.x[-1])
    if r >= 0:
        return r
    # Rows with non-zero duals form the infeasibility certificate: the conflicting ones.
    duals = np.abs(res.ineqlin.marginals)
    active = np.flatnonzero(duals > 1e-9 * max(1.0, float(duals.max())))
    parts = [f"row {i} (offset {orig_h[i]:.6g}, tightened by {offsets[i]:.6g})"
             for i in active]
    msg = (f"{set_name} is empty at stage k={k}: the {kind} constraints "
           + ", ".join(parts) + f" conflict; the set would need a uniform relaxation of "
           f"{-r:.6g} (Euclidean) to be non-empty. Knobs that shrink the tube: "
           + "; ".join(KNOBS) + ".")
    raise EmptyTighteningError(msg, kind, k, -r, tuple(f"row {i}" for i in active))


def tighten(X, U, K: ArrayLike, tube: Sequence, *, state_names: Sequence[str] | None = None,
            input_names: Sequence[str] | None = None) -> Tightening:
    """Tightened constraints ``X ⊖ C_k`` and ``U ⊖ K C_k`` for ``k = 0..N``.

    Parameters
    ----------
    X, U : Box, HPolytope or (lower, upper)
        State and input constraint sets.
    K : array_like, shape (nu, nx)
        Tube (ancillary) gain, ``u = ũ + K (x - x̄)``.
    tube : sequence of sets
        ``[C_0, ..., C_N]`` (e.g. :func:`reachable_tube`); any sets with a support
        function.
    state_names, input_names : sequence of str, optional
        Names used in error messages (e.g. ``plant.state_names``).

    Returns
    -------
    Tightening
        Exact tightened sets, offsets and margins.

    Raises
    ------
    EmptyTighteningError
        At the first stage whose tightened state or input set is empty; exact per
        coordinate for boxes, by an LP (``HPolytope.chebyshev_center``) otherwise.
    """
    tube = list(tube)
    if not tube:
        raise ValueError("tube must contain at least C_0")
    nx = tube[0].dim
    for k, C in enumerate(tube):
        if C.dim != nx:
            raise ValueError(f"dimension mismatch in tighten: C_0 has dimension {nx}, "
                             f"C_{k} has dimension {C.dim}")
    K = as_matrix(K, "K")
    if K.shape[1] != nx:
        raise ValueError(f"dimension mismatch in tighten: K is {K.shape[0]}x{K.shape[1]}, "
                         f"the tube has dimension {nx}")
    nu = K.shape[0]
    Xs = as_set(X, "X", nx)
    Us = as_set(U, "U", nu)
    Hx, x_is_box = _box_rows(Xs)
    Hu, u_is_box = _box_rows(Us)
    sx = _row_names(state_names, nx, "x")
    su = _row_names(input_names, nu, "u")
    # Supports of K C_k in the input rows are supports of C_k in the directions K' H_u.
    dirs = np.vstack([Hx.H, Hu.H @ K])
    offs = np.array([np.atleast_1d(C.support(dirs)) for C in tube])
    if not np.all(np.isfinite(offs)):
        k = int(np.flatnonzero(~np.all(np.isfinite(offs), axis=1))[0])
        raise ValueError(f"tube set C_{k} must be bounded and non-empty: its support is "
                         f"infinite in some constraint direction")
    off_x, off_u = offs[:, : Hx.n_facets], offs[:, Hx.n_facets:]
    Xk: list[HPolytope] = []
    Uk: list[HPolytope] = []
    margins = np.empty((len(tube), 2))
    for k in range(len(tube)):
        # Offsets are finite support values of compact sets, rows come from validated sets.
        Px = HPolytope._trusted(Hx.H, Hx.h - off_x[k])
        Pu = HPolytope._trusted(Hu.H, Hu.h - off_u[k])
        if x_is_box:
            margins[k, 0] = _box_stage_check(Px.h, nx, sx, "state", k, f"X ⊖ C_{k}",
                                             off_x[k], Hx.h)
        else:
            margins[k, 0] = _poly_stage_check(Px, "state", k, f"X ⊖ C_{k}", off_x[k], Hx.h)
        if u_is_box:
            margins[k, 1] = _box_stage_check(Pu.h, nu, su, "input", k, f"U ⊖ K C_{k}",
                                             off_u[k], Hu.h)
        else:
            margins[k, 1] = _poly_stage_check(Pu, "input", k, f"U ⊖ K C_{k}", off_u[k], Hu.h)
        Xk.append(Px)
        Uk.append(Pu)
    for a in (off_x, off_u, margins):
        a.setflags(write=False)
    return Tightening(X=tuple(Xk), U=tuple(Uk), offsets_x=off_x, offsets_u=off_u,
                      margins=margins, K=K)
