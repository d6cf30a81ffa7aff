"""Stage-wise constraint tightening ``X ⊖ C_k`` and ``U ⊖ K_tube C_k`` (Chisci et al. 2001).

Each tightened set keeps the rows of the original constraint and only lowers the
offsets by support values, so ``X_k = {x : H x <= h - h_{C_k}(H)}`` is exact and the
OCP sees the same number of constraints at every stage. An empty stage is a design
error reported with the tightened set, the state or input by name, the original bound,
what the tube takes off it and the knobs that shrink the tube — never an infeasible
OCP discovered online.

``K_tube`` is the tube (ancillary) gain, in the sign convention of the package
(``u = ũ + K_tube (x − x̄)``, ``A_K = A + B K_tube``; see :mod:`lbnmpc.terminal`); it is
not the terminal gain ``K_terminal`` of Ω.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix
from ..sets import Box, HPolytope, as_set

#: What moves a tightened bound, named by the arguments of :func:`lbnmpc.design` that
#: set it; every empty-set message lists them.
KNOBS = ("a shorter horizon N (fewer stages of the tube) or a smaller Ts",
         "bound W over a smaller region (W_region_x / W_region_u of design(), the X/U "
         "boxes given to bound_disturbance)",
         "a gentler tube gain K_tube (Q_tube / R_tube or tube_gain of design(): a smaller "
         "K_tube C_k for the inputs, a slower decay for the states)",
         "a smaller Θ box (theta_box)")


def row_text(H_i: ArrayLike, h_i: float, names: Sequence[str]) -> str:
    """One constraint row ``H_i · v <= h_i`` written with the variables' names.

    An axis-aligned row reads ``q1 <= 1.5`` or ``q1 >= -1.5``; a general one
    ``q1 + 0.5 q2 <= 3``.
    """
    H_i = np.asarray(H_i, float)
    nz = np.flatnonzero(H_i)
    if nz.size == 1:
        j = int(nz[0])
        c = float(H_i[j])
        if c > 0:
            return f"{names[j]} <= {h_i / c:.6g}"
        return f"{names[j]} >= {h_i / c:.6g}"
    terms = []
    for j in nz:
        c = float(H_i[j])
        mag = "" if abs(c) == 1 else f"{abs(c):.4g} "
        sign = "-" if c < 0 else "+"
        terms.append((sign, f"{mag}{names[j]}"))
    if not terms:
        return f"0 <= {h_i:.6g}"
    text = ("-" if terms[0][0] == "-" else "") + terms[0][1]
    for sign, t in terms[1:]:
        text += f" {sign} {t}"
    return f"{text} <= {h_i:.6g}"


class EmptyTighteningError(ValueError):
    """A tightened constraint set ``X ⊖ C_k`` or ``U ⊖ K_tube C_k`` is empty.

    The message names the tightened set, the states or inputs by name, their original
    bounds, what the tube takes off them and the knobs (:data:`KNOBS`).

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
    message : str
        The explanation (``str(error)``).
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
        ``U ⊖ K_tube C_k``. Exact.
    offsets_x : ndarray, shape (N+1, rows of X)
        ``h_{C_k}(H_i)``, the amounts subtracted from the state offsets.
    offsets_u : ndarray, shape (N+1, rows of U)
        ``h_{C_k}(K_tube' H^u_j)``, the amounts subtracted from the input offsets.
    margins : ndarray, shape (N+1, 2)
        Room left per stage, columns (state, input): the radius of the largest
        Euclidean ball inside ``X_k`` / ``U_k`` (for a box: its smallest half-width).
    K_tube : ndarray
        The tube gain used (formerly ``K``, still readable with a DeprecationWarning).
    """

    X: tuple[HPolytope, ...]
    U: tuple[HPolytope, ...]
    offsets_x: NDArray[np.float64]
    offsets_u: NDArray[np.float64]
    margins: NDArray[np.float64]
    K_tube: NDArray[np.float64]

    @property
    def K(self) -> NDArray[np.float64]:
        """Deprecated alias of :attr:`K_tube` (the tube gain, not the terminal gain)."""
        warnings.warn("Tightening.K is deprecated: use Tightening.K_tube (the tube gain; "
                      "the terminal gain is Design.K_terminal)", DeprecationWarning,
                      stacklevel=2)
        return self.K_tube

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
                     orig: NDArray[np.float64], orig_name: str) -> float:
    """Exact per-coordinate emptiness for a box (rows [I; -I]); returns the margin."""
    ub, lb = h[:n], -h[n:]
    width = ub - lb
    bad = np.flatnonzero(width < 0)
    if bad.size:
        parts = []
        for i in bad:
            parts.append(
                f"{kind} {names[i]} (coordinate {i}): the original bound {orig_name} says "
                f"{-orig[n + i]:.6g} <= {names[i]} <= {orig[i]:.6g}; the tube takes "
                f"{offsets[i]:.6g} off the upper and {offsets[n + i]:.6g} off the lower "
                f"bound, leaving {set_name} = [{lb[i]:.6g}, {ub[i]:.6g}] — short by "
                f"{-width[i]:.6g}")
        worst = float(-width[bad].min())
        msg = (f"the tightened {kind} set {set_name} is empty at stage k={k}: "
               + "; ".join(parts) + f". Relaxing {orig_name} is not the only way: the "
               "knobs that shrink the tube are " + "; ".join(KNOBS) + ".")
        raise EmptyTighteningError(msg, kind, k, worst, tuple(names[i] for i in bad))
    return float(0.5 * width.min()) if n else float("inf")


def _poly_stage_check(P: HPolytope, kind: str, k: int, set_name: str,
                      offsets: NDArray[np.float64], orig_h: NDArray[np.float64],
                      names: list[str], orig_name: str) -> float:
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
    parts = [f"row {i}: {orig_name} says {row_text(P.H[i], orig_h[i], names)}, the tube "
             f"takes {offsets[i]:.6g} off, leaving {row_text(P.H[i], P.h[i], names)}"
             for i in active]
    msg = (f"the tightened {kind} set {set_name} is empty at stage k={k}: the rows "
           + "; ".join(parts) + f" conflict; the set would need a uniform relaxation of "
           f"{-r:.6g} (Euclidean) to be non-empty. Relaxing {orig_name} is not the only "
           f"way: the knobs that shrink the tube are " + "; ".join(KNOBS) + ".")
    raise EmptyTighteningError(msg, kind, k, -r, tuple(f"row {i}" for i in active))


def tighten(X, U, K_tube: ArrayLike | None = None, tube: Sequence | None = None, *,
            state_names: Sequence[str] | None = None,
            input_names: Sequence[str] | None = None, K: ArrayLike | None = None
            ) -> Tightening:
    """Tightened constraints ``X ⊖ C_k`` and ``U ⊖ K_tube C_k`` for ``k = 0..N``.

    Parameters
    ----------
    X, U : Box, HPolytope or (lower, upper)
        State and input constraint sets.
    K_tube : array_like, shape (nu, nx)
        Tube (ancillary) gain, ``u = ũ + K_tube (x − x̄)`` (the package's sign
        convention, see :mod:`lbnmpc.terminal`).
    tube : sequence of sets
        ``[C_0, ..., C_N]`` (e.g. :func:`reachable_tube`); any sets with a support
        function.
    state_names, input_names : sequence of str, optional
        Names used in error messages (e.g. ``plant.state_names``).
    K : array_like, optional
        Deprecated keyword for ``K_tube`` (DeprecationWarning).

    Returns
    -------
    Tightening
        Exact tightened sets, offsets and margins.

    Raises
    ------
    EmptyTighteningError
        At the first stage whose tightened state or input set is empty; exact per
        coordinate for boxes, by an LP (``HPolytope.chebyshev_center``) otherwise.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> from lbnmpc.tubes import reachable_tube, tighten
    >>> C = reachable_tube(0.5 * np.eye(2), Box([-0.1, -0.1], [0.1, 0.1]), 2)
    >>> tg = tighten(Box([-1, -1], [1, 1]), Box([-1], [1]), np.array([[-0.5, 0.0]]), C)
    >>> tg.X[2].h.round(6).tolist()                 # every facet moved in by 0.15
    [0.85, 0.85, 0.85, 0.85]
    """
    if K is not None:
        if K_tube is not None:
            raise TypeError("tighten got both K_tube and the deprecated K; pass K_tube only")
        warnings.warn("tighten(..., K=...) is deprecated: the keyword is K_tube (the tube "
                      "gain)", DeprecationWarning, stacklevel=2)
        K_tube = K
    if K_tube is None or tube is None:
        raise TypeError("tighten needs X, U, K_tube and tube")
    tube = list(tube)
    if not tube:
        raise ValueError("tube must contain at least C_0")
    nx = tube[0].dim
    for k, C in enumerate(tube):
        if C.dim != nx:
            raise ValueError(f"dimension mismatch in tighten: C_0 has dimension {nx}, "
                             f"C_{k} has dimension {C.dim}")
    Kt = as_matrix(K_tube, "K_tube")
    if Kt.shape[1] != nx:
        raise ValueError(f"dimension mismatch in tighten: K_tube is {Kt.shape[0]}x"
                         f"{Kt.shape[1]}, the tube has dimension {nx}")
    nu = Kt.shape[0]
    Xs = as_set(X, "X", nx)
    Us = as_set(U, "U", nu)
    Hx, x_is_box = _box_rows(Xs)
    Hu, u_is_box = _box_rows(Us)
    sx = _row_names(state_names, nx, "x")
    su = _row_names(input_names, nu, "u")
    # Supports of K_tube C_k in the input rows are supports of C_k in the directions
    # K_tube' H_u.
    dirs = np.vstack([Hx.H, Hu.H @ Kt])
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
        xs, us = f"X ⊖ C_{k}", f"U ⊖ K_tube C_{k}"
        if x_is_box:
            margins[k, 0] = _box_stage_check(Px.h, nx, sx, "state", k, xs, off_x[k], Hx.h,
                                             "X")
        else:
            margins[k, 0] = _poly_stage_check(Px, "state", k, xs, off_x[k], Hx.h, sx, "X")
        if u_is_box:
            margins[k, 1] = _box_stage_check(Pu.h, nu, su, "input", k, us, off_u[k], Hu.h,
                                             "U")
        else:
            margins[k, 1] = _poly_stage_check(Pu, "input", k, us, off_u[k], Hu.h, su, "U")
        Xk.append(Px)
        Uk.append(Pu)
    for a in (off_x, off_u, margins):
        a.setflags(write=False)
    return Tightening(X=tuple(Xk), U=tuple(Uk), offsets_x=off_x, offsets_u=off_u,
                      margins=margins, K_tube=Kt)


def paired_numbers(stored: Tightening, recomputed: Tightening
                   ) -> list[tuple[str, int | None, str, Any, Any]]:
    """Every number of two tightenings side by side, for a recomputation check:
    ``(set, stage, field, stored, recomputed)`` — ``K_tube``, each stage's ``H`` and ``h``
    of ``X`` and ``U`` (``("X", None, "stages", n, m)`` where the stage counts differ),
    the offsets and the margins.

    Parameters
    ----------
    stored, recomputed : Tightening

    Returns
    -------
    list of tuple

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> X, U = Box(-np.ones(1), np.ones(1)), Box(-np.ones(1), np.ones(1))
    >>> t = tighten(X, U, np.zeros((1, 1)), [Box(-0.1 * np.ones(1), 0.1 * np.ones(1))])
    >>> [(s, k, f) for s, k, f, _, _ in paired_numbers(t, t)][:3]
    [('K_tube', None, ''), ('X', 0, 'H'), ('X', 0, 'h')]
    """
    out: list[tuple[str, int | None, str, Any, Any]] = [
        ("K_tube", None, "", stored.K_tube, recomputed.K_tube)]
    for which in ("X", "U"):
        a, b = getattr(stored, which), getattr(recomputed, which)
        if len(a) != len(b):
            out.append((which, None, "stages", len(a), len(b)))
            continue
        for k, (S, S2) in enumerate(zip(a, b, strict=True)):
            out += [(which, k, "H", S.H, S2.H), (which, k, "h", S.h, S2.h)]
    out += [(f, None, "", getattr(stored, f), getattr(recomputed, f))
            for f in ("offsets_x", "offsets_u", "margins")]
    return out
