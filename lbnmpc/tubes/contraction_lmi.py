"""The LMIs of a contraction metric, and the rate a given ``P_δ, K_δ`` certifies.

Two ways to ask ``(A + B K_δ)' P_δ (A + B K_δ) ⪯ ρ² P_δ`` of every Jacobian the hull
encloses (:mod:`lbnmpc.tubes.jacobian_hull`):

* **at the vertices** (exact for the hull: the set of ``M`` with ``M' P M ⪯ ρ² P`` is
  convex): one LMI per vertex, ``2^m`` of them for ``m`` varying entries;
* **by the S-procedure over the interval box** (sufficient, more conservative; one LMI of
  size ``2 nx + m``): write the closed-loop Jacobian as ``M(δ) = M_0 + L Δ N`` with
  ``Δ = diag(δ)``, ``|δ_i| <= 1`` one per varying entry (an entry ``(r, c)`` of A with
  half-width ``a``: ``L e_i = √a e_r``, ``N_i = √a e_c'``; of B: ``N_i = √b e_c' K``).
  For any diagonal ``Λ ≻ 0``, ``−(U Δ V + V' Δ U') ⪯ U Λ U' + V' Λ⁻¹ V`` (Δ commutes with
  Λ and ``Δ² ⪯ I``), so with ``E = P⁻¹``, ``Y = K E``

      [[ρ² E, G', H'], [G, E − L Λ L', 0], [H, 0, Λ]] ⪰ 0,
      G = A_0 E + B_0 Y,  H = C_x E + C_u Y,

  implies the condition for every δ of the box (Petersen's lemma with a diagonal scaling;
  Boyd, El Ghaoui, Feron & Balakrishnan 1994, §5.1). For a given ``P, K, Λ`` the rate it
  certifies is closed form (:func:`interval_rate`), so the multipliers are the
  certificate a design stores and anyone re-checks without a solver.

The model error enters as ``|w|_{P_δ} <= 1`` for every ``w ∈ W`` (a box, or a zonotope
when the error's components are correlated): at W's vertices, or by the S-procedure over
its generators (``w = c + D ζ``, ``|ζ_i| <= 1``) when it has more than
:data:`W_VERTEX_LIMIT` vertices. cvxpy + Clarabel; built once per problem with ρ² a
parameter.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..sets import Box, Zonotope
from .jacobian_hull import ContractionInfeasibleError, JacobianHull
from .rate_search import FAILED

#: Clarabel's tolerances for a contraction LMI of at least :data:`LOOSE_SIZE` rows (below,
#: Clarabel's own 1e-8, which costs little there). Loose on purpose: ρ, w̄ and the
#: tightening are recomputed from the returned P and K (and Λ), so accuracy buys only
#: optimality. At 1e-5 the chain of 12 pendula's solves (size 60) take 1.9 s against
#: 2.45 s, and its share at stage N grows by 3e-4 relative (0.38547 → 0.38557); on the
#: pendulum (size 4) the certified ρ would grow by 6e-6 relative. Without Clarabel's
#: iterative refinement of its linear solves each SDP of the chain takes 20–25 % less
#: (0.93: 1.76 → 1.38 s, 0.95: 2.06 → 1.57 s, timed by hand), the certified ρ and the share
#: moving by 4e-10 relative; the second attempt (:data:`_LOOSER`) refines again.
TOLERANCES = {"tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5, "tol_feas": 1e-6,
              "iterative_refinement_enable": False}
#: The size of the contraction LMI (``2 nx``, or ``2 nx + m`` by the S-procedure) from
#: which :data:`TOLERANCES` apply.
LOOSE_SIZE = 48
#: The second attempt after a numerical failure.
_LOOSE = {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-7}
_LOOSER = {"tol_gap_abs": 1e-4, "tol_gap_rel": 1e-4, "tol_feas": 1e-5}
#: W's vertices are used as constraints up to this many; beyond, the S-procedure (one
#: cone instead of 2^nw: the chain of 6 pendula's 64 vertex cones took 1.0 s per ρ in
#: Clarabel, the S-procedure 0.2 s for the same optimum).
W_VERTEX_LIMIT = 4

Solution = tuple[NDArray[np.float64], NDArray[np.float64], float, NDArray[np.float64] | None,
                 float]


def lft_data(hull: JacobianHull) -> tuple[NDArray[np.float64], ...]:
    """``A_0, B_0, L, C_x, C_u`` of the hull's interval box (plant coordinates): the
    midpoints and one column of L / row of ``C = [C_x, C_u]`` per varying entry, so that
    ``A + B K = A_0 + B_0 K + L Δ (C_x + C_u K)`` over ``|δ_i| <= 1``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.tubes.jacobian_hull import interval_hull
    >>> h = interval_hull(np.array([[0.5]]), np.array([[1.5]]), np.ones((1, 1)),
    ...                   np.ones((1, 1)), "given")
    >>> A0, B0, L, Cx, Cu = lft_data(h)
    >>> round(float(A0[0, 0]), 12), round(float((L @ Cx)[0, 0]), 12)
    (1.0, 0.5)
    """
    nx, nu = hull.A_lo.shape[0], hull.B_lo.shape[1]
    A0 = 0.5 * (hull.A_lo + hull.A_hi)
    B0 = 0.5 * (hull.B_lo + hull.B_hi)
    cols, cx, cu = [], [], []
    for lo, hi, is_a in ((hull.A_lo, hull.A_hi, True), (hull.B_lo, hull.B_hi, False)):
        for r, c in np.argwhere(hi > lo):
            s = np.sqrt(0.5 * (hi[r, c] - lo[r, c]))
            col = np.zeros(nx)
            col[r] = s
            rx, ru = np.zeros(nx), np.zeros(nu)
            (rx if is_a else ru)[c] = s
            cols.append(col)
            cx.append(rx)
            cu.append(ru)
    m = len(cols)
    L = np.array(cols).T if m else np.zeros((nx, 0))
    Cx = np.array(cx) if m else np.zeros((0, nx))
    Cu = np.array(cu) if m else np.zeros((0, nu))
    return A0, B0, L, Cx, Cu


def interval_rate(hull: JacobianHull, P: NDArray[np.float64], K: NDArray[np.float64],
                  multipliers: NDArray[np.float64]) -> float:
    """The rate ``P, K`` and the multipliers Λ certify over the hull's whole interval box:
    the least ρ with ``ρ² P ⪰ M_0' S⁻¹ M_0 + N' Λ⁻¹ N``, ``S = P⁻¹ − L Λ L' ≻ 0``
    (the Schur complement of the S-procedure LMI; ``inf`` when Λ is not positive or S is
    not positive definite). An upper bound of ``max |A + B K|_P`` over the box.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.tubes.jacobian_hull import interval_hull
    >>> h = interval_hull(np.array([[0.4]]), np.array([[0.6]]), np.zeros((1, 1)),
    ...                   np.zeros((1, 1)), "given")
    >>> round(interval_rate(h, np.eye(1), np.zeros((1, 1)), np.array([5 / 3])), 9)
    0.6
    >>> round(interval_rate(h, np.eye(1), np.zeros((1, 1)), np.array([0.2])), 4)  # loose Λ
    0.869
    """
    A0, B0, L, Cx, Cu = lft_data(hull)
    lam = np.asarray(multipliers, float).ravel()
    if lam.size != L.shape[1] or np.any(~(lam > 0)):
        return float("inf")
    M0 = A0 + B0 @ K
    Nm = Cx + Cu @ K
    S = np.linalg.inv(P) - (L * lam) @ L.T
    try:
        Ls = np.linalg.cholesky(0.5 * (S + S.T))
    except np.linalg.LinAlgError:
        return float("inf")
    Z = np.linalg.solve(Ls, M0)            # Z' Z = M0' S⁻¹ M0
    Q = Z.T @ Z + (Nm.T / lam) @ Nm
    Lp = np.linalg.cholesky(P)
    Li = np.linalg.inv(Lp)
    R = Li @ Q @ Li.T
    return float(np.sqrt(max(np.max(np.linalg.eigvalsh(0.5 * (R + R.T))), 0.0)))


def box_vertices(W: Box, max_vertices: int = 2 ** 14) -> NDArray[np.float64]:
    """The vertices of a box (only the coordinates of positive width vary).

    Raises
    ------
    ContractionInfeasibleError
        With more than ``max_vertices`` vertices.
    """
    var = np.flatnonzero(W.ub > W.lb)
    if 2 ** var.size > max_vertices:
        raise ContractionInfeasibleError(
            f"W has 2^{var.size} vertices (more than {max_vertices}): {var.size} "
            f"uncertain directions")
    V = np.tile(W.lb, (2 ** var.size, 1))
    for r, corner in enumerate(itertools.product((0, 1), repeat=var.size)):
        V[r, var] = np.where(np.array(corner, bool), W.ub[var], W.lb[var])
    return V


def as_generators(W: Box | Zonotope) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(c, D)`` with ``W = {c + D ζ : |ζ|_∞ <= 1}``, zero columns dropped (a box's
    generators are its positive half-widths).

    Examples
    --------
    >>> import numpy as np
    >>> c, D = as_generators(Box(np.array([0.0, 1.0]), np.array([2.0, 1.0])))
    >>> c.tolist(), D.tolist()
    ([1.0, 1.0], [[1.0], [0.0]])
    """
    if isinstance(W, Zonotope):
        G = np.asarray(W.G, float)
        return np.asarray(W.c, float), G[:, np.any(G != 0, axis=0)]
    var = np.flatnonzero(W.ub > W.lb)
    D = np.zeros((W.lb.size, var.size))
    D[var, np.arange(var.size)] = 0.5 * (W.ub - W.lb)[var]
    return 0.5 * (W.lb + W.ub), D


def set_vertices(W: Box | Zonotope, max_vertices: int = 2 ** 14) -> NDArray[np.float64]:
    """The vertices of a box or a zonotope (``c + D s``, ``s ∈ {±1}^m``; a superset of a
    zonotope's vertices, exact for its hull).

    Raises
    ------
    ContractionInfeasibleError
        With more than ``max_vertices`` of them.
    """
    if isinstance(W, Box):
        return box_vertices(W, max_vertices)
    c, D = as_generators(W)
    if D.shape[1] == 0:
        return c[None, :]
    if 2 ** D.shape[1] > max_vertices:
        raise ContractionInfeasibleError(
            f"W has 2^{D.shape[1]} vertices (more than {max_vertices}): {D.shape[1]} "
            f"generators")
    S = np.array(list(itertools.product((-1.0, 1.0), repeat=D.shape[1]))).reshape(-1, D.shape[1])
    return c + S @ D.T


def _w_constraints(cp, E, W: Box | Zonotope, scale: NDArray[np.float64]) -> list:
    """``|w|_{E⁻¹} <= 1`` for every w of W (scaled by ``1/scale``): at the vertices or by
    the S-procedure over the generators."""
    c, D = as_generators(W)
    if 2 ** D.shape[1] <= W_VERTEX_LIMIT:
        return [cp.bmat([[np.ones((1, 1)), w[None, :]], [w[:, None], E]]) >> 0
                for w in set_vertices(W) / scale]
    c, D = c / scale, D / scale[:, None]
    m = D.shape[1]
    t = cp.Variable(m, nonneg=True)
    top = cp.reshape(1 - cp.sum(t), (1, 1), order="F")
    return [cp.bmat([[top, np.zeros((1, m)), c[None, :]],
                     [np.zeros((m, 1)), cp.diag(t), D.T],
                     [c[:, None], D, E]]) >> 0]


def _unsigned(H, r):
    """Rows of H up to sign, with the least room of each pair (``h' E h`` is the same for
    ``h`` and ``−h``: a box's two facets per coordinate are one constraint)."""
    keep: dict[bytes, int] = {}
    rows, rooms = [], []
    for h, room in zip(H, r, strict=True):
        j = int(np.flatnonzero(h)[0]) if np.any(h) else 0
        # + 0.0: −0.0 and 0.0 have different bytes
        key = ((h if h[j] >= 0 else -h).round(12) + 0.0).tobytes()
        if key in keep:
            rooms[keep[key]] = min(rooms[keep[key]], room)
        else:
            keep[key] = len(rows)
            rows.append(h if h[j] >= 0 else -h)
            rooms.append(room)
    return np.array(rows).reshape(-1, H.shape[1]), np.array(rooms)


def contraction_lmi(hull: JacobianHull, W: Box | Zonotope, Sx: NDArray[np.float64],
                    Su: NDArray[np.float64], Hx, rx, Hu, ru
                    ) -> Callable[[float], Solution | str | None]:
    """The LMI problem in scaled coordinates (``x = Sx x̃``, ``u = Su ũ``), built once with
    ρ² a parameter; the returned function solves it for one ρ: ``(E, Y, γ, Λ, dγ/dρ²)``
    (Λ in the plant's LFT of :func:`lft_data`, None at the vertices; the slope of the
    optimal value from the duals of the ``ρ² E`` blocks, ``−Σ ⟨Z_i, E⟩``, nan where a
    dual is missing), None when infeasible, or :data:`~lbnmpc.tubes.rate_search.FAILED`
    when Clarabel gave no verdict.

    ``hull.form`` picks the vertex LMIs or the S-procedure; the facet rows ``h_j' E h_j <=
    γ r_j²`` and ``g_j' Y E⁻¹ Y' g_j <= γ r_j²`` are the same for both. The input rows go
    into one cone ``[[Z, H_u Y], [., E]] ⪰ 0``, ``diag Z <= γ`` (exact: take ``Z = H_u Y
    E⁻¹ Y' H_u'``; the chain of 12 pendula: 3.5 s per ρ against 31 s with one cone per
    row); where Clarabel fails on it (the two-link arm) the per-row cones are solved.
    """
    sx = np.diag(Sx)
    # Everything but W's constraint is homogeneous in (E, Y, γ, Λ): W is normalized to
    # unit size so that E is O(1) (a small model error otherwise makes E tiny and the
    # solver's absolute tolerance a large error in the rate), and the solution scaled back.
    Wb = W.interval_hull() if isinstance(W, Zonotope) else W
    omega = float(max(np.max(np.maximum(np.abs(Wb.lb), np.abs(Wb.ub)) / sx), 1e-300))
    Wn = (Zonotope(W.c / omega, W.G / omega) if isinstance(W, Zonotope)
          else Box(W.lb / omega, W.ub / omega))
    Hx, rx = _unsigned(np.asarray(Hx, float), np.asarray(rx, float))
    Hu, ru = _unsigned(np.asarray(Hu, float), np.asarray(ru, float))
    # Rows divided by their room: h' E h <= γ r² becomes (h/r)' E (h/r) <= γ, every
    # bound of unit size (a heat input's row and room are 1e4, its square 1e8).
    Hx, Hu = Hx / rx[:, None], Hu / ru[:, None]
    built: dict[bool, Callable[[float], Solution | None | str]] = {}

    def solve(rho: float) -> Solution | str | None:
        for one_cone in (True, False):
            if one_cone not in built:
                built[one_cone] = _problem(hull, Wn, Sx, Su, Hx, Hu, omega, one_cone)
            sol = built[one_cone](rho)
            if sol != FAILED:
                return sol  # type: ignore[return-value]
        return FAILED

    return solve


def _problem(hull, Wn, Sx, Su, Hx, Hu, omega, one_cone):
    """One cvxpy problem of :func:`contraction_lmi`; its solve returns the solution, None
    (infeasible) or ``FAILED`` (Clarabel failed at both tolerances)."""
    import cvxpy as cp

    sx = np.diag(Sx)
    Sxi = np.diag(1 / sx)
    n, m = Sx.shape[0], Su.shape[0]
    E = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    g = cp.Variable(nonneg=True)
    rho2 = cp.Parameter(nonneg=True)
    cons = [E >> 1e-9 * np.eye(n)]
    lam_var, tscale = None, None
    rho_cons = []           # the LMIs with a ρ² E block (their duals give dγ/dρ²)
    if hull.form == "vertices":
        As = np.einsum("ij,vjk,kl->vil", Sxi, hull.A, Sx)
        Bs = np.einsum("ij,vjk,kl->vil", Sxi, hull.B, Su)
        for A, B in zip(As, Bs, strict=True):
            M = A @ E + B @ Y
            rho_cons.append(cp.bmat([[rho2 * E, M.T], [M, E]]) >> 0)
            cons.append(rho_cons[-1])
    else:
        A0, B0, L, Cx, Cu = lft_data(hull)
        A0, B0, L = Sxi @ A0 @ Sx, Sxi @ B0 @ Su, Sxi @ L
        Cx, Cu = Cx @ Sx, Cu @ Su
        k = L.shape[1]
        # Balance each δ's column of L and row of C (Λ absorbs the factor; it is mapped
        # back to the plant's LFT on return).
        tscale = np.sqrt(np.linalg.norm(np.hstack([Cx, Cu]), axis=1)
                         / np.maximum(np.linalg.norm(L, axis=0), 1e-300))
        L, Cx, Cu = L * tscale, Cx / tscale[:, None], Cu / tscale[:, None]
        lam_var = cp.Variable(k, nonneg=True)
        G = A0 @ E + B0 @ Y
        H = Cx @ E + Cu @ Y
        rho_cons.append(cp.bmat([[rho2 * E, G.T, H.T],
                                 [G, E - L @ cp.diag(lam_var) @ L.T, np.zeros((n, k))],
                                 [H, np.zeros((k, n)), cp.diag(lam_var)]]) >> 0)
        cons.append(rho_cons[-1])
        cons.append(lam_var >= 1e-9)
    cons += _w_constraints(cp, E, Wn, sx)
    for h in Hx:
        cons.append(h @ E @ h <= g)
    if one_cone and Hu.shape[0]:
        k = Hu.shape[0]
        Z = cp.Variable((k, k), symmetric=True)
        V = Hu @ Y
        cons += [cp.bmat([[Z, V], [V.T, E]]) >> 0, cp.diag(Z) <= g]
    else:
        for q in Hu:
            row = (q @ Y)[None, :]
            cons.append(cp.bmat([[cp.reshape(g, (1, 1), order="F"), row],
                                 [row.T, E]]) >> 0)
    prob = cp.Problem(cp.Minimize(g), cons)
    size = rho_cons[0].shape[0] if rho_cons else 0
    attempts = ((TOLERANCES, _LOOSER) if size >= LOOSE_SIZE else ({}, _LOOSE))

    def solve(rho: float) -> Solution | None | str:
        rho2.value = float(rho) ** 2
        for opts in attempts:
            try:
                with warnings.catch_warnings():
                    # "optimal_inaccurate" is accepted: ρ and w̄ are recomputed from the
                    # returned P and K, so the solver's accuracy cannot make the tube
                    # unsound.
                    warnings.simplefilter("ignore", UserWarning)
                    prob.solve(solver="CLARABEL", **opts)
                break
            except cp.error.SolverError:
                # Clarabel's "insufficient progress" near the optimum (the two-link arm at
                # a gap of 8e-5): once more at looser tolerances, which the recomputation
                # of ρ and w̄ makes safe.
                continue
        else:
            return FAILED
        if prob.status in ("infeasible", "infeasible_inaccurate"):
            return None
        if prob.status not in ("optimal", "optimal_inaccurate") or E.value is None:
            return FAILED
        lam = None
        if lam_var is not None:
            # Λ of the balanced LFT → the plant's (L t, C / t: λ_plant = λ t²); the
            # scaled coordinates map by congruence, which leaves Λ as it is.
            lam = (np.maximum(np.asarray(lam_var.value, float), 1e-12) * tscale ** 2
                   * omega ** 2)
        duals = [c.dual_value for c in rho_cons]
        slope = (-sum(float(np.sum(np.asarray(z)[:n, :n] * E.value)) for z in duals)
                 if all(z is not None for z in duals) else float("nan"))
        return (E.value * omega ** 2, Y.value * omega ** 2, float(g.value) * omega ** 2,
                lam, slope * omega ** 2)

    return solve
