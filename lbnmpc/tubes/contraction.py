"""A contraction (incremental-Lyapunov) tube from the plant's own Jacobian hull.

For a plant whose Jacobian varies much over the operating window the remainder fixed point
of :mod:`lbnmpc.tubes.remainder` diverges; one quadratic incremental Lyapunov function
``V_δ(x, z) = |x − z|²_{P_δ}`` with a gain ``K_δ`` replaces it (Bayer, Bürger & Allgöwer,
ECC 2013; Köhler, Soloperto, Müller & Allgöwer, IEEE TAC 66(2), 2021). If every closed-loop
Jacobian ``A(ξ) + B(ξ) K_δ`` over the region satisfies

    (A + B K_δ)' P_δ (A + B K_δ) ⪯ ρ² P_δ,

then for any two states of the region and inputs ``u_x = u_z + K_δ (x − z)``

    |f(x, u_x) − f(z, u_z)|_{P_δ} <= ρ |x − z|_{P_δ}

(mean-value theorem along the segment: the averaged Jacobian lies in the hull, and the
set of matrices with ``M' P M ⪯ ρ² P`` is convex). With the model error
``|w|_{P_δ} <= w̄`` the true state stays within ``s_k`` of the nominal one,
``s_{k+1} = ρ s_k + w̄``, ``s_0 = 0``, and a facet ``h'x <= b`` tightens by
``s_k sqrt(h' P_δ⁻¹ h)`` (an input facet ``g'u <= c`` by ``s_k sqrt(g' K P⁻¹ K' g)``).

The hull
--------
Each entry of ``∂f/∂x`` and ``∂f/∂u`` (nominal model) is enclosed over the region by
outward-rounded interval arithmetic (:mod:`lbnmpc.tubes.jacobian_hull`): **certified**.
Its vertices (the extreme points of the sub-boxes' union, or the corners of the entrywise
box) are a superset of every Jacobian in the region, so the LMIs at them imply the
condition everywhere; where they are too many, the hull is the entrywise box itself and
the LMI the S-procedure over it (:mod:`lbnmpc.tubes.contraction_lmi`).

The LMIs
--------
In ``E = P_δ⁻¹``, ``Y = K_δ E``, for a fixed ρ (scaled coordinates: every state and input
divided by the half-width of its range, W normalized to unit size, for conditioning):

* ``[[ρ² E, (A_i E + B_i Y)'], [A_i E + B_i Y, E]] ⪰ 0`` at every vertex (or the
  S-procedure LMI over the box, with diagonal multipliers Λ);
* ``|w|_{E⁻¹} <= 1`` for every w of W (its vertices, or the S-procedure over its box);
* ``h_j' E h_j <= γ r_j²`` per state facet, ``[[γ c_j², g_j' Y], [Y' g_j, E]] ⪰ 0`` per
  input facet (``r_j, c_j`` the room of the facet at the equilibrium);

minimize γ. The share of a facet's room the tube takes at stage N is then at most
``sqrt(γ) (1 − ρ^N) / (1 − ρ)``, and the infinite tube's ``sqrt(γ) / (1 − ρ)``. ρ is
chosen on a grid: the least share at stage N among the rates whose infinite tube takes at
most :data:`TERMINAL_SHARE` of the room (those leave a robust terminal set in the metric's
own shape, :func:`lbnmpc.terminal.contraction_terminal`), else the least share at stage
N — found by a walk from ρ = 0.95 that the SDP's slope in ρ steers
(:mod:`lbnmpc.tubes.rate_search`). cvxpy + Clarabel.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..plant import Plant
from ..resources import worker_count
from ..sets import Box, Ellipsoid, HPolytope, VPolytope, Zonotope, as_polytope
from .contraction_lmi import (
    LOOSE_SIZE,
    as_generators,
    contraction_lmi,
    interval_rate,
    set_vertices,
)
from .contraction_lmi import box_vertices as box_vertices

# The sampled premise has its own module (re-exported: its home was this one).
from .contraction_sample import sample_contraction as sample_contraction

# Re-exported: the hull's home was this module before lbnmpc.tubes.jacobian_hull.
from .jacobian_hull import CELL_COVER_MAX_ENTRIES as CELL_COVER_MAX_ENTRIES
from .jacobian_hull import MAX_VERTICES as MAX_VERTICES
from .jacobian_hull import ContractionInfeasibleError as ContractionInfeasibleError
from .jacobian_hull import JacobianHull as JacobianHull
from .jacobian_hull import hull_from_bounds as hull_from_bounds
from .jacobian_hull import jacobian_hull as jacobian_hull
from .ldi import LDI_MAX_NX, LDITooLarge, closed_loop_vertices, ldi_gaps, ldi_tube
from .ldi_rates import ldi_scan, ldi_share, plant_metric
from .rate_search import search_rate

#: ρ tried by :func:`contraction_tube` (largest share of the room wins the least).
RHO_GRID = (0.5, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995)
#: Largest share of a bound's room the infinite tube ``s_∞ = w̄ / (1 − ρ)`` may take for
#: ρ to be preferred (it leaves a robust terminal set of the metric's own shape).
TERMINAL_SHARE = 0.9
@dataclass(frozen=True, eq=False)
class ContractionTube:
    """Result of :func:`contraction_tube`.

    Attributes
    ----------
    P : ndarray
        ``P_δ`` (plant coordinates).
    K : ndarray
        ``K_δ`` (``u = ū + K_δ (x − x̄)``).
    rho : float
        Contraction rate: the P-norm of the closed loop at the hull's vertices,
        recomputed from P and K (:func:`vertex_rate`), not the solver's.
    wbar : float
        ``max_{w ∈ W} |w|_{P_δ}`` (exact: the vertices of W).
    s : ndarray, shape (N+1,)
        ``s_k = w̄ (1 − ρ^k) / (1 − ρ)``.
    c_x, c_u : ndarray
        ``sqrt(h_j' P⁻¹ h_j)`` per state facet, ``sqrt(g_j' K P⁻¹ K' g_j)`` per input facet.
    share : float
        Largest share of a facet's room at the equilibrium taken at stage N (by the
        difference inclusion's sets when ``ldi``, else by the ellipsoids).
    hull : JacobianHull
    tried : list of dict
        Per ρ the search solved (:func:`~lbnmpc.tubes.rate_search.search_rate`):
        feasible, share.
    seconds : float
    rho_lmi : float
        The grid value the LMIs were solved for.
    multipliers : ndarray or None
        The S-procedure's Λ (interval-form hull; the certificate of ρ with P and K,
        :func:`certified_rate`); None at the vertices.
    W_poly : Zonotope or None
        The model error's set the LMIs and w̄ used when it is not the box W.
    ldi : bool
        The share is the difference inclusion's (:mod:`lbnmpc.tubes.ldi`).
    sets : tuple or None
        ``(tube, gaps)`` of :meth:`ContractionMetric.stage_sets` for the horizon, computed
        once here (the difference inclusion's sums are the costly part); None for the
        ellipsoids (cheap to derive).
    """

    P: NDArray[np.float64]
    K: NDArray[np.float64]
    rho: float
    wbar: float
    s: NDArray[np.float64]
    c_x: NDArray[np.float64]
    c_u: NDArray[np.float64]
    share: float
    hull: JacobianHull
    tried: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    rho_lmi: float = float("nan")
    multipliers: NDArray[np.float64] | None = None
    W_poly: Zonotope | None = None
    ldi: bool = False
    sets: tuple | None = None

    def tightened(self, X: HPolytope, U: HPolytope) -> tuple[tuple[HPolytope, ...],
                                                             tuple[HPolytope, ...]]:
        """``X ⊖ s_k`` and ``U ⊖ s_k`` per stage, by the ellipsoids (exact for them: per
        facet; :meth:`ContractionMetric.stage_sets` gives the difference inclusion's
        tighter sets when ``ldi``).

        Parameters
        ----------
        X, U : HPolytope
            State and input sets.

        Returns
        -------
        tuple of tuple of HPolytope
            The tightened state sets and input sets, ``k = 0..N``.
        """
        Xs = tuple(HPolytope(X.H, X.h - self.c_x * sk) for sk in self.s)
        Us = tuple(HPolytope(U.H, U.h - self.c_u * sk) for sk in self.s)
        return Xs, Us

    @property
    def metric(self) -> ContractionMetric:
        """The primary data (what a design stores and recomputes the tube from)."""
        return ContractionMetric(self.P, self.rho, self.wbar, self.hull, self.multipliers,
                                 self.W_poly, self.ldi)


@dataclass(frozen=True, eq=False)
class ContractionMetric:
    """What a contraction tube is made of: ``P_δ``, the rate ρ, the model error's size
    ``w̄`` in the ``P_δ`` norm and the Jacobian hull they hold over (the gain ``K_δ`` is
    the design's ``K_tube``).

    Everything else is derived: the radii ``s_k`` and the stage sets
    (:meth:`stage_sets`).

    Attributes
    ----------
    P : ndarray, shape (nx, nx)
    rho : float
    wbar : float
    hull : JacobianHull
    multipliers : ndarray or None
        The S-procedure's Λ for an interval-form hull (with P and ``K_δ`` the certificate
        of ρ, :func:`certified_rate`); None for a hull given by its vertices.
    W_poly : Zonotope or None
        The model error's set w̄ was taken over when it is not the design's box W (a
        parallelotope along the error's principal axes,
        :func:`~lbnmpc.tubes.bound_disturbance`'s ``W_zonotope``).
    ldi : bool
        The tube is the difference inclusion's reachable sets (:mod:`lbnmpc.tubes.ldi`)
        over the hull's vertices, inside the ellipsoids; needs a vertex-form hull.
    """

    P: NDArray[np.float64]
    rho: float
    wbar: float
    hull: JacobianHull
    multipliers: NDArray[np.float64] | None = None
    W_poly: Zonotope | None = None
    ldi: bool = False

    def radii(self, N: int) -> NDArray[np.float64]:
        """``s_k = w̄ (1 − ρ^k) / (1 − ρ)``, ``k = 0..N`` (summed term by term, so
        ``s_{k+1} = s_k + ρ^k w̄`` holds as computed).

        Parameters
        ----------
        N : int
            The horizon.

        Returns
        -------
        ndarray
            ``s_0 .. s_N``.
        """
        steps = self.wbar * self.rho ** np.arange(N)
        return np.concatenate([[0.0], np.cumsum(steps)])

    def stage_sets(self, N: int, K: NDArray[np.float64] | None = None
                   ) -> tuple[tuple[Ellipsoid | Zonotope | VPolytope, ...],
                              tuple[Zonotope, ...]]:
        """The tube ``T_k = {e : |e|_P <= s_k}`` (exact ellipsoids; ``T_0 = {0}``) and the
        gaps ``E_j ⊇ {e : |e|_P <= ρ^j w̄}`` as boxes (outer: the ellipsoid's interval
        hull, rounded outward) for the terminal step's disturbance. With ``ldi`` the
        difference inclusion's sets instead (:func:`~lbnmpc.tubes.ldi.ldi_tube`: vertex
        sets inside the ellipsoids), the gaps their interval hulls.

        Parameters
        ----------
        N : int
            The horizon.
        K : ndarray, optional
            ``K_δ`` (the design's K_tube); needed with ``ldi``.

        Raises
        ------
        TypeError
            With ``ldi`` and no K.
        ValueError
            With ``ldi`` and no ``W_poly``.

        Returns
        -------
        tubes : tuple of Ellipsoid or Zonotope
            ``T_0 .. T_N``.
        gaps : tuple of Zonotope
            ``E_0 .. E_{N−1}``.

        Examples
        --------
        >>> import numpy as np
        >>> h = hull_from_bounds(np.eye(1), np.eye(1), np.eye(1), np.eye(1), "given")
        >>> tube, gaps = ContractionMetric(np.eye(1), 0.5, 0.1, h).stage_sets(2)
        >>> round(float(tube[2].support(np.array([1.0]))), 9), round(float(gaps[1].G[0, 0]), 9)
        (0.15, 0.05)
        """
        nx = self.P.shape[0]
        if self.ldi:
            if K is None:
                raise TypeError("stage_sets of a difference-inclusion tube needs K (K_tube)")
            G = ldi_gaps(closed_loop_vertices(self.hull.A, self.hull.B, K),
                         self.error_vertices(), int(N))
            return ldi_tube(G), tuple(gap_box(g) for g in G)
        s = self.radii(N)
        half = np.sqrt(np.diag(np.linalg.inv(self.P))) * (1 + 1e-12)
        zero = Zonotope.point(np.zeros(nx))
        tube = tuple(Ellipsoid(self.P, float(sk) ** 2) if sk > 0 else zero for sk in s)
        gaps = tuple(Zonotope(np.zeros(nx), np.diag(half * self.wbar * self.rho ** j))
                     for j in range(N))
        return tube, gaps

    def error_vertices(self) -> NDArray[np.float64]:
        """The vertices of the model error's polytope (``W_poly``; ldi tubes need it).

        Returns
        -------
        ndarray, shape (p, nx)

        Raises
        ------
        ValueError
            Without ``W_poly``.
        """
        if self.W_poly is None:
            raise ValueError("the metric has no W_poly: the difference inclusion needs it")
        return set_vertices(self.W_poly)


def contraction_tube(plant: Plant, W: Box, N: int, X=None, U=None, *,
                     rho_grid: tuple[float, ...] = RHO_GRID,
                     hull: JacobianHull | None = None, W_poly: Zonotope | None = None,
                     ldi: bool = True) -> ContractionTube:
    """A contraction metric ``P_δ, K_δ, ρ`` over ``X × U`` and the tube it gives.

    Parameters
    ----------
    plant : Plant
    W : Box
        Bound of the one-step model error.
    N : int
        Horizon (the share is taken at stage N).
    X, U : Box, optional
        The region (default the plant's X and U; boxes).
    rho_grid : tuple of float
        Rates tried.
    hull : JacobianHull, optional
        Precomputed (default :func:`jacobian_hull` over ``X × U``).
    W_poly : Zonotope, optional
        A tighter set of the model error than the box W (``bound_disturbance(...,
        zonotope=True).W_zonotope``: correlated components): the LMIs and w̄ use it.
    ldi : bool
        Where the hull is given by its vertices and ``nx <=``
        :data:`~lbnmpc.tubes.ldi.LDI_MAX_NX`, take the tube as the difference
        inclusion's reachable sets (:mod:`lbnmpc.tubes.ldi`, inside the ellipsoids).
        Where the walk's pick leaves no room for the metric's own terminal set (outside
        the pool), the rates are judged by those sets' share at stage N instead (a scan
        from the top: the walk's slope is the ellipsoids').

    Returns
    -------
    ContractionTube

    Raises
    ------
    ContractionInfeasibleError
        When no ρ of the grid is feasible.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.sets import Box
    >>> from lbnmpc.tubes import bound_disturbance
    >>> p = pendulum()
    >>> X = Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0]))
    >>> t = contraction_tube(p, bound_disturbance(p, X, p.U).W, 10, X, p.U)
    >>> bool(0 < t.rho < 1 and t.share < 1)
    True
    """
    t0 = time.perf_counter()
    X = plant.X if X is None else X
    U = plant.U if U is None else U
    if not isinstance(X, Box) or not isinstance(U, Box):
        raise TypeError("contraction_tube needs box regions X and U")
    hull = jacobian_hull(plant, X, U) if hull is None else hull
    sx = 0.5 * (X.ub - X.lb)
    su = 0.5 * (U.ub - U.lb)
    Sx, Su = np.diag(sx), np.diag(su)
    Xp, Up = as_polytope(X, "X", plant.nx), as_polytope(U, "U", plant.nu)
    Hx = Xp.H @ Sx
    rx = Xp.h - Xp.H @ plant.x_e
    Hu = Up.H @ Su
    ru = Up.h - Up.H @ plant.u_e
    if np.any(rx <= 0) or np.any(ru <= 0):
        raise ContractionInfeasibleError("the equilibrium is not inside the region")
    use_ldi = bool(ldi) and hull.form == "vertices" and plant.nx <= LDI_MAX_NX
    if use_ldi and W_poly is None:
        W_poly = Zonotope(*as_generators(W))
    Wm = W if W_poly is None else W_poly
    solve = contraction_lmi(hull, Wm, Sx, Su, Hx, rx, Hu, ru)
    memo: dict[float, Any] = {}
    ahead: dict[float, Future] = {}
    # A large LMI (seconds per rate) and a second core: the rate the walk likely needs
    # second is solved meanwhile, on its own copy of the problem.
    spare = (contraction_lmi(hull, Wm, Sx, Su, Hx, rx, Hu, ru)
             if 2 * plant.nx >= LOOSE_SIZE and worker_count(-1, 2) >= 2 else None)
    pool = ThreadPoolExecutor(1) if spare is not None else None

    def once(rho: float) -> Any:
        if rho not in memo:
            f = ahead.pop(rho, None)
            memo[rho] = f.result() if f is not None else solve(rho)
        return memo[rho]

    def prefetch(rho: float) -> None:
        if pool is not None and rho not in memo and rho not in ahead:
            ahead[rho] = pool.submit(spare, rho)

    try:
        pick, tried = search_rate(once, tuple(rho_grid), N, terminal_share=TERMINAL_SHARE,
                                  prefetch=prefetch if pool is not None else None)
    finally:
        if pool is not None:
            pool.shutdown(wait=True)    # an unused guess still runs to its end
    sets = None
    if use_ldi and pick is not None:
        # In the pool (the metric's own terminal set can exist) the walk's pick stays:
        # that set's balls are the ellipsoids' geometry. Outside it the difference
        # inclusion's share decides, by a scan (the walk's slope is the ellipsoids').
        dirs = (Xp.H, Up.H, np.concatenate([rx, ru]))
        try:
            if pick["share_inf"] <= TERMINAL_SHARE:
                pick = {**pick, "share": ldi_share(pick["sol"], N, hull, Sx, Su,
                                                    set_vertices(Wm), dirs)}
            else:
                pick, tried = ldi_scan(once, tuple(rho_grid), N, hull, Sx, Su,
                                       set_vertices(Wm), dirs, TERMINAL_SHARE)
            if pick is not None:
                # the sums too must fit; kept: the design uses them (computed once)
                _, Kp = plant_metric(pick["sol"][0], pick["sol"][1], Sx, Su)
                gaps = ldi_gaps(closed_loop_vertices(hull.A, hull.B, Kp),
                                set_vertices(Wm), int(N))
                sets = (ldi_tube(gaps), tuple(gap_box(g) for g in gaps))
        except LDITooLarge:
            use_ldi, sets = False, None
            pick, tried = search_rate(once, tuple(rho_grid), N,
                                      terminal_share=TERMINAL_SHARE)
    if pick is None:
        raise ContractionInfeasibleError(
            f"no contraction metric over the region for ρ in {list(rho_grid)} "
            f"({hull.n_vertices} Jacobian vertices, {hull.varying} varying entries): "
            f"shrink the region (W_region_x / W_region_u) or the uncertain directions")
    rho_lmi = pick["rho"]
    E, Y, _, lam = pick["sol"]
    P, K = plant_metric(E, Y, Sx, Su)
    Et = np.linalg.inv(P)            # P_δ⁻¹ in plant coordinates
    # The solver meets the LMIs only to its tolerance: ρ is recomputed from P and K at
    # every vertex (the P-norm of A_i + B_i K) or from P, K and Λ over the interval box,
    # with a relative 1e-9 for the eigenvalue.
    rho = certified_rate(hull, P, K, lam) * (1 + 1e-9)
    if not rho < 1:
        raise ContractionInfeasibleError(
            f"the LMIs' solution certifies no contraction (rate {rho:.6g} recomputed "
            f"from P and K, the solver's {rho_lmi}): shrink the region or the uncertain "
            f"directions")
    wbar = metric_size(Wm, P)
    s = ContractionMetric(P, float(rho), wbar, hull, lam).radii(N)
    c_x = np.sqrt(np.einsum("ji,ik,jk->j", Xp.H, Et, Xp.H))
    KE = K @ Et @ K.T
    c_u = np.sqrt(np.einsum("ji,ik,jk->j", Up.H, KE, Up.H))
    share = (float(pick["share"]) if use_ldi else
             float(max(np.max(c_x * s[-1] / rx), np.max(c_u * s[-1] / ru))))
    return ContractionTube(P, K, float(rho), wbar, s, c_x, c_u, share, hull, tried,
                           time.perf_counter() - t0, float(rho_lmi), lam, W_poly, use_ldi,
                           sets)


def gap_box(V: NDArray[np.float64]) -> Zonotope:
    """The interval hull of a gap's vertices as a zonotope, pushed out by 1e-12 relative
    (what the terminal step and the path constraints take as the gap).

    Parameters
    ----------
    V : ndarray, shape (p, nx)

    Returns
    -------
    Zonotope

    Examples
    --------
    >>> import numpy as np
    >>> gap_box(np.array([[0.0, 1.0], [2.0, -1.0]])).interval_hull().ub.round(9).tolist()
    [2.0, 1.0]
    """
    lo, hi = V.min(axis=0), V.max(axis=0)
    return Zonotope(0.5 * (hi + lo), np.diag(0.5 * (hi - lo) * (1 + 1e-12)))


def metric_size(W: Box | Zonotope, P: NDArray[np.float64]) -> float:
    """``max_{w ∈ W} |w|_P`` — exact: a convex function's maximum over a box or a
    zonotope is at a vertex (rounded up by a relative 1e-12).

    Parameters
    ----------
    W : Box or Zonotope
        The disturbance set.
    P : ndarray
        The metric.

    Returns
    -------
    float

    Examples
    --------
    >>> import numpy as np
    >>> round(metric_size(Box(np.array([-1.0, 0.0]), np.array([1.0, 0.0])), 4 * np.eye(2)), 9)
    2.0
    """
    V = set_vertices(W)
    return float(np.sqrt(np.max(np.einsum("vi,ij,vj->v", V, P, V)))) * (1 + 1e-12)


def vertex_rate(hull: JacobianHull, P: NDArray[np.float64], K: NDArray[np.float64]) -> float:
    """``max_i |A_i + B_i K|_P`` over the hull's vertices (the induced P-norm: the square
    root of the largest eigenvalue of ``P^{-1/2} M' P M P^{-1/2}``), the rate the tube
    can claim for this P and K over the whole hull (the norm is convex in M).

    Parameters
    ----------
    hull : JacobianHull
        The Jacobian hull ``{(A_i, B_i)}``.
    P, K : ndarray
        The metric and the gain.

    Returns
    -------
    float
    """
    L = np.linalg.cholesky(P)        # P = L L'
    Li = np.linalg.inv(L)
    worst = 0.0
    for A, B in zip(hull.A, hull.B, strict=True):
        M = L.T @ (A + B @ K) @ Li.T   # |M x|_P / |x|_P = ||L' M L'^{-1} y|| / ||y||
        worst = max(worst, float(np.linalg.norm(M, 2)))
    return worst


def certified_rate(hull: JacobianHull, P: NDArray[np.float64], K: NDArray[np.float64],
                   multipliers: NDArray[np.float64] | None = None) -> float:
    """The contraction rate ``P, K`` certify over the hull: :func:`vertex_rate` at the
    vertices, or :func:`~lbnmpc.tubes.contraction_lmi.interval_rate` with the
    S-procedure's multipliers over the interval box (``inf`` without them).

    Examples
    --------
    >>> import numpy as np
    >>> h = hull_from_bounds(np.array([[0.4]]), np.array([[0.6]]), np.zeros((1, 1)),
    ...                      np.zeros((1, 1)), "given")
    >>> certified_rate(h, np.eye(1), np.zeros((1, 1)))
    0.6
    """
    if hull.form == "vertices":
        return vertex_rate(hull, P, K)
    if multipliers is None:
        return float("inf")
    return interval_rate(hull, P, K, multipliers)


def recertify_rate(plant: Plant, metric: ContractionMetric, K: NDArray[np.float64],
                   X: Box, U: Box) -> tuple[bool, float, str, JacobianHull]:
    """The metric's rate re-established from the plant: the Jacobian hull recomputed over
    ``X × U`` (certified interval enclosure; with as many vertices as the stored one for
    a difference-inclusion tube) must lie inside the stored bounds, and the rate is taken at the
    *recomputed* hull's vertices (vertex form: whatever was stored
    cannot vouch for itself) or over the stored interval box with the stored multipliers
    (interval form: it contains the recomputed one).

    Returns
    -------
    inside : bool
        The recomputed enclosure lies inside the stored one.
    rate : float
        The certified rate (compare with ``metric.rho``).
    detail : str
        What was done.
    fresh : JacobianHull
        The recomputed hull.

    Raises
    ------
    ContractionInfeasibleError
        When the hull cannot be recomputed (unbounded Jacobian, too many vertices).
    """
    old = metric.hull
    if old.form == "interval":
        fresh = jacobian_hull(plant, X, U, max_vertices=1, interval=True)
    else:
        # A difference-inclusion tube is computed from the vertices: the design's own
        # budget gives the same cover (or the same box corners) again. Else the largest
        # budget: the tightest cover (a file stores the bounds only, read as the corners).
        fresh = jacobian_hull(plant, X, U, max_vertices=(
            old.n_vertices if metric.ldi else max(MAX_VERTICES, old.n_vertices)))
    inside = bool(np.all(fresh.A_lo >= old.A_lo) and np.all(fresh.A_hi <= old.A_hi)
                  and np.all(fresh.B_lo >= old.B_lo) and np.all(fresh.B_hi <= old.B_hi))
    if old.form == "interval":
        rate = certified_rate(old, metric.P, K, metric.multipliers)
        detail = (f"{old.label}; the S-procedure's bound with the stored multipliers over "
                  f"the stored box")
    else:
        rate = vertex_rate(fresh, metric.P, K)
        detail = (f"{fresh.label}; the P-norm of A_i + B_i K_tube at every vertex of the "
                  f"recomputed hull")
    return inside, rate, (f"{detail} (recomputed enclosure "
                          f"{'inside' if inside else 'NOT inside'} the stored one)"), fresh
