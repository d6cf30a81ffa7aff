"""Set algebra for every pair of representations, each with its exactness stated.

The class operators (``M @ S``, ``S1 + S2``, ``P - Z``, ``a * S``, ``S.is_subset(T)``)
call these functions. An operation that cannot be done exactly in the available
representations raises a ``TypeError`` saying what to convert, rather than quietly
returning an approximation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._validate import as_matrix
from .base import ConvexSet, all_finite, operation, same_dim
from .box import Box
from .ellipsoid import Ellipsoid
from .hpolytope import HPolytope
from .vpolytope import VPolytope
from .zonotope import EXACT_FACET_LIMIT, MAX_FACET_COMBINATIONS, Zonotope

#: Zonotope/box vertex enumeration (for containment in an ellipsoid) is exact but
#: exponential; refuse beyond this many generators.
MAX_VERTEX_GENERATORS = 16


def _is_set(x) -> bool:
    return isinstance(x, ConvexSet)


def _vector(v, dim: int, op: str):
    """``v`` as a translation vector of length ``dim``, or None if it is not a vector."""
    if _is_set(v):
        return None
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.ndim == 0 and dim == 1:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        return None
    same_dim(dim, arr.shape[0], op, "set", "vector")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{op}: the vector must be finite")
    return arr


def _invertible(M: np.ndarray, what: str) -> np.ndarray:
    if M.shape[0] != M.shape[1] or np.linalg.cond(M) > 1e12:
        raise ValueError(
            f"linear_map of {what} is exact only for an invertible square matrix, got a "
            f"{M.shape[0]}x{M.shape[1]} matrix" + (" that is singular" if M.shape[0] ==
                                                  M.shape[1] else "")
            + f"; convert the {what} to a Zonotope (e.g. its interval_hull()) first")
    return np.linalg.inv(M)


@operation
def linear_map(M: ArrayLike, S):
    """The image ``M S = {M x : x ∈ S}``.

    Exact in every supported case:

    * Box → Zonotope ``(M c, M diag(r))``, any ``M`` of shape ``(p, n)``;
    * Zonotope → Zonotope ``(M c, M G)``, any ``M``;
    * VPolytope → VPolytope ``(V M')``, any ``M``;
    * Ellipsoid → Ellipsoid ``(M^-T P M^-1, α, M c)``, invertible ``M`` only;
    * HPolytope → HPolytope ``(H M^-1, h)``, invertible ``M`` only.

    A singular or non-square map of an ellipsoid or H-polytope raises ValueError
    (the image is not representable exactly in the same form).

    Parameters
    ----------
    M : array_like
        The matrix, shape ``(p, n)``.
    S : ConvexSet
        The set, of dimension ``n``.

    Returns
    -------
    Zonotope, Ellipsoid or HPolytope
        The image, exact.

    Raises
    ------
    ValueError
        For a singular or non-square ``M`` on an ellipsoid or H-polytope.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box, linear_map
    >>> Z = linear_map(np.array([[1.0, 1.0]]), Box([-1, -1], [1, 1]))
    >>> Z.interval_hull().lb.tolist(), Z.interval_hull().ub.tolist()
    ([-2.0], [2.0])
    """
    if not _is_set(S):
        raise TypeError(f"linear_map needs a set as second argument, got {type(S).__name__}")
    M = as_matrix(M, "M")
    if M.shape[1] != S.dim:
        raise ValueError(f"dimension mismatch in linear_map: the matrix has {M.shape[1]} "
                         f"columns, the set has dimension {S.dim}")
    if isinstance(S, Box):
        c, G = S._center_generators()
        return Zonotope._trusted(M @ c, M @ G)
    if isinstance(S, Zonotope):
        return Zonotope._trusted(M @ S.c, M @ S.G)
    if isinstance(S, VPolytope):  # the hull of the images of the vertices
        return VPolytope(S.V @ M.T)
    Minv = _invertible(M, type(S).__name__)
    if isinstance(S, Ellipsoid):
        return Ellipsoid(Minv.T @ S.P @ Minv, S.alpha, M @ S.c)
    return HPolytope(S.H @ Minv, S.h)


@operation
def scale(a: float, S):
    """``a S`` for a scalar ``a``. Exact; keeps the representation (a box stays a box).

    ``a = 0`` maps an ellipsoid or H-polytope to a point, returned as a Zonotope.

    Parameters
    ----------
    a : float
        The scalar.
    S : ConvexSet
        The set.

    Returns
    -------
    ConvexSet
        ``a S``, of the type of ``S``.

    Raises
    ------
    ValueError
        If ``a`` is not finite.
    TypeError
        If ``S`` is not a set.
    """
    a = float(a)
    if not np.isfinite(a):
        raise ValueError(f"scale factor must be finite, got {a}")
    if isinstance(S, Box):
        lo, hi = a * S.lb, a * S.ub
        return Box(np.minimum(lo, hi), np.maximum(lo, hi))
    if isinstance(S, Zonotope):
        return Zonotope._trusted(a * S.c, a * S.G)
    if isinstance(S, VPolytope):
        return VPolytope(a * S.V)
    if a == 0:
        return Zonotope.point(np.zeros(S.dim))
    if isinstance(S, Ellipsoid):
        return Ellipsoid(S.P / a**2, S.alpha, a * S.c)
    if isinstance(S, HPolytope):
        return HPolytope(S.H * np.sign(a), S.h * abs(a))
    raise TypeError(f"cannot scale a {type(S).__name__}")


def _shift(S, v):
    """``S + v`` for a validated vector ``v``: the same type, translated. Exact."""
    if isinstance(S, Box):
        return Box(S.lb + v, S.ub + v)
    if isinstance(S, Zonotope):
        return Zonotope._trusted(S.c + v, S.G)
    if isinstance(S, HPolytope):
        return HPolytope(S.H, S.h + S.H @ v)
    if isinstance(S, VPolytope):
        return VPolytope(S.V + v)
    return Ellipsoid(S.P, S.alpha, S.c + v)


@operation
def translate(S, v, sign: float = 1.0, op: str = "translate"):
    """The translate ``S + sign·v`` of a set by a vector; same type as ``S``. Exact.

    ``S - v`` is ``translate(S, v, -1)``: a zonotope minus a vector stays a zonotope
    (no facet enumeration), an ellipsoid stays an ellipsoid. ``op`` names the operation
    in error messages.

    Parameters
    ----------
    S : ConvexSet
        The set.
    v : array_like
        The vector, of the set's dimension.
    sign : float, optional
        ``-1`` subtracts ``v``.
    op : str, optional
        The operation's name in error messages.

    Returns
    -------
    ConvexSet
        ``S + sign·v``, of the type of ``S``.

    Raises
    ------
    TypeError
        If ``S`` is not a set or ``v`` not a vector of its dimension.
    """
    if not _is_set(S):
        raise TypeError(f"{op} needs a set, got {type(S).__name__}")
    arr = _vector(v, S.dim, op)
    if arr is None:
        raise TypeError(f"cannot subtract a {type(v).__name__} from a set" if sign < 0 else
                        f"{op} needs a vector of length {S.dim}, got {type(v).__name__}")
    return _shift(S, sign * arr)


@operation
def minkowski_sum(S1, S2):
    """The Minkowski sum ``S1 ⊕ S2 = {x + y : x ∈ S1, y ∈ S2}``.

    Exact cases: Box + Box → Box; Box/Zonotope + Box/Zonotope → Zonotope (generators
    concatenated, centers added); any set + vector → the translated set (same type).
    Other pairs (H-polytopes, ellipsoids) raise TypeError: their exact sums are not
    representable cheaply; convert to zonotopes (or bound them) first.

    Parameters
    ----------
    S1, S2 : ConvexSet or array_like
        The sets (a vector translates).

    Returns
    -------
    ConvexSet
        ``S1 ⊕ S2``.

    Raises
    ------
    TypeError
        If neither operand is a set, or the pair has no exact sum.

    Examples
    --------
    >>> from lbnmpc.sets import Box, minkowski_sum
    >>> S = minkowski_sum(Box([-1, -1], [1, 1]), Box([0, 0], [1, 2]))
    >>> S.interval_hull().ub.tolist()
    [2.0, 3.0]
    """
    if not _is_set(S1):
        S1, S2 = S2, S1
    if not _is_set(S1):
        raise TypeError("minkowski_sum needs at least one set operand, got "
                        f"{type(S1).__name__} and {type(S2).__name__}")
    if not _is_set(S2):
        v = _vector(S2, S1.dim, "minkowski_sum")
        if v is not None:
            return _shift(S1, v)
    if not _is_set(S2):
        raise TypeError(f"cannot add a {type(S1).__name__} and a {type(S2).__name__}")
    same_dim(S1.dim, S2.dim, "minkowski_sum")
    if isinstance(S1, Box) and isinstance(S2, Box):
        return Box(S1.lb + S2.lb, S1.ub + S2.ub)
    if isinstance(S1, Box | Zonotope) and isinstance(S2, Box | Zonotope):
        Z1 = S1.to_zonotope() if isinstance(S1, Box) else S1
        Z2 = S2.to_zonotope() if isinstance(S2, Box) else S2
        return Zonotope._trusted(Z1.c + Z2.c, np.hstack([Z1.G, Z2.G]))
    raise TypeError(
        f"minkowski_sum of a {type(S1).__name__} and a {type(S2).__name__} is not available "
        f"exactly; use Zonotope/Box operands (e.g. an interval_hull() as an outer bound)")


@operation
def pontryagin_difference(P, S):
    """The Pontryagin difference ``P ⊖ S = {x : x + S ⊆ P}`` as an HPolytope.

    ``{x : H_i x <= h_i - h_S(H_i)}`` with ``h_S`` the support function of ``S``; the
    result keeps the minuend's rows and may be empty — check :meth:`HPolytope.is_empty`.
    This is also the operator ``P - S`` when ``S`` is a set (``P - v`` with a vector is
    :func:`translate`, which keeps the type of ``P``).

    Result type and exactness by pair (minuend ⊖ subtrahend → result):

    ==========================  ===========================  ==========  ==============
    minuend ``P``               subtrahend ``S``             result      exactness
    ==========================  ===========================  ==========  ==============
    Box, HPolytope              Box, Zonotope, Ellipsoid     HPolytope   exact
    Box, HPolytope              bounded HPolytope            HPolytope   exact (1 LP per
                                                                         facet of ``P``)
    Zonotope                    any of the above             HPolytope   exact (facet
                                                                         enumeration;
                                                                         small only)
    Box, Zonotope, HPolytope    vector ``v``                 HPolytope   exact
    Ellipsoid                   anything                     —           TypeError
    ==========================  ===========================  ==========  ==============

    No pair returns an outer or inner approximation: an unbounded subtrahend raises
    ValueError and a zonotope with too many generator subsets raises ValueError from
    :meth:`Zonotope.to_hpolytope` (reduce it first — an outer approximation of the
    minuend, so the difference would no longer be exact).

    Parameters
    ----------
    P : Box or HPolytope
        The minuend.
    S : ConvexSet
        The subtrahend.

    Returns
    -------
    HPolytope
        ``P ⊖ S`` (possibly empty).

    Raises
    ------
    TypeError
        If ``P`` or ``S`` is of an unsupported type.
    ValueError
        If ``S`` is empty or unbounded.

    Examples
    --------
    >>> from lbnmpc.sets import Box, pontryagin_difference
    >>> D = pontryagin_difference(Box([-1, -1], [1, 1]), Box([-0.25, -0.5], [0.25, 0.5]))
    >>> D.interval_hull().ub.tolist()
    [0.75, 0.5]
    """
    if isinstance(P, Ellipsoid) or not _is_set(P):
        raise TypeError(f"pontryagin_difference needs a Box, Zonotope or HPolytope minuend, "
                        f"got {type(P).__name__}")
    Hp = P.to_hpolytope()
    v = _vector(S, P.dim, "pontryagin_difference")
    if v is not None:
        return HPolytope(Hp.H, Hp.h - Hp.H @ v)
    if not _is_set(S):
        raise TypeError(f"cannot subtract a {type(S).__name__} from a set")
    same_dim(P.dim, S.dim, "pontryagin_difference", "minuend", "subtrahend")
    offs = np.atleast_1d(S.support(Hp.H))
    h = Hp.h - offs
    if not all_finite(h):
        raise ValueError("pontryagin_difference needs a bounded, non-empty subtrahend; its "
                         "support function is infinite in some facet direction")
    # Hp's rows are validated already and the offsets are finite: no re-validation.
    return HPolytope._trusted(Hp.H, h)


# ---------------------------------------------------------------------- containment
def _within_supports(S, Hp: HPolytope, tol: float) -> bool:
    if Hp.n_facets == 0:
        return True
    s = np.atleast_1d(S.support(Hp.H))
    if np.any(s == -np.inf):  # S is an empty H-polytope
        return True
    return bool(np.all(s <= Hp.h + tol * np.maximum(1.0, np.abs(Hp.h))))


def _zonotope_in_zonotope_lp(Z1: Zonotope, Z2: Zonotope, tol: float) -> bool:
    """Sadraddini & Tedrake (2019) sufficient condition, as an LP.

    ``Z1 ⊆ Z2`` if there are ``Γ, β`` with ``G1 = G2 Γ``, ``c2 - c1 = G2 β`` and
    ``||[Γ, β]||_∞ <= 1`` (every row's absolute sum at most one).
    """
    import cvxpy as cp

    m1, m2 = Z1.n_generators, Z2.n_generators
    if m2 == 0:
        return bool(m1 == 0 or not np.any(Z1.G)) and bool(np.allclose(Z1.c, Z2.c, atol=tol))
    Gam = cp.Variable((m2, m1)) if m1 else None
    beta = cp.Variable(m2)
    cons = [Z2.G @ beta == Z2.c - Z1.c]
    rowsum = cp.abs(beta)
    if Gam is not None:
        cons.append(Z2.G @ Gam == Z1.G)
        rowsum = rowsum + cp.sum(cp.abs(Gam), axis=1)
    t = cp.Variable()
    cons.append(rowsum <= t)
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return False
    return prob.status in ("optimal", "optimal_inaccurate") and float(t.value) <= 1 + tol


def _ellipsoid_in_ellipsoid(E1: Ellipsoid, E2: Ellipsoid, tol: float) -> bool:
    """Exact by the S-lemma: ``E1 ⊆ E2`` iff ``λ M1 - M2 ⪰ 0`` for some ``λ >= 0`` with
    ``Mi = [[Pi, -Pi ci], [-ci'Pi, ci'Pi ci - αi]]``. Solved as a tiny SDP."""
    import cvxpy as cp

    def M(E):
        Pc = E.P @ E.c
        return np.block([[E.P, -Pc[:, None]], [-Pc[None, :], np.array([[E.c @ Pc - E.alpha]])]])

    M1, M2 = M(E1), M(E2)
    lam = cp.Variable(nonneg=True)
    s = cp.Variable()
    n1 = M1.shape[0]
    prob = cp.Problem(cp.Maximize(s), [lam * M1 - M2 - s * np.eye(n1) >> 0, s <= 1])
    prob.solve(solver=cp.CLARABEL)
    return prob.status in ("optimal", "optimal_inaccurate") and float(s.value) >= -tol


def _zonotope_vertices_nd(Z: Zonotope) -> np.ndarray:
    G = Z.G[:, np.any(Z.G != 0, axis=0)]
    m = G.shape[1]
    if m > MAX_VERTEX_GENERATORS:
        raise NotImplementedError(
            f"containment in an ellipsoid enumerates the 2^{m} corners of the zonotope; "
            f"reduce it to at most {MAX_VERTEX_GENERATORS} generators first (an outer "
            f"approximation, so a True answer stays valid)")
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * m, indexing="ij")).reshape(m, -1) \
        if m else np.zeros((0, 1))
    return (Z.c[:, None] + G @ signs).T


@operation
def is_subset(A, B, tol: float = 1e-9, method: str = "auto") -> bool:
    """Whether ``A ⊆ B``.

    Exactness by pair:

    * anything ⊆ Box/HPolytope: **exact**, ``h_A(H_i) <= h_i`` for every facet of ``B``
      (closed-form supports for Box, Zonotope, Ellipsoid; one LP per facet of ``B``
      when ``A`` is an HPolytope).
    * Box/Zonotope ⊆ Zonotope: ``method="exact"`` enumerates the facets of ``B``
      (exact; small ``B`` only); ``method="lp"`` is the Sadraddini–Tedrake LP, a
      **sufficient** condition (True is a proof, False may be a false negative);
      ``"auto"`` uses the exact test when ``B`` has at most ``EXACT_FACET_LIMIT`` (2000)
      generator subsets — or, for a planar ``B`` (rank ≤ 2, 2m facets), at most
      ``MAX_FACET_COMBINATIONS`` — and the LP otherwise.
    * HPolytope/Ellipsoid ⊆ Zonotope: exact via the facets of ``B`` (small ``B`` only).
    * Box/Zonotope ⊆ Ellipsoid: exact, all corners (at most 2^16) in ``B``.
    * HPolytope ⊆ Ellipsoid: exact, all vertices in ``B`` (low-dimensional ``A``).
    * Ellipsoid ⊆ Ellipsoid: exact by the S-lemma (a one-variable SDP).

    ``tol`` is a relative slack on the support comparisons.

    Parameters
    ----------
    A, B : ConvexSet
        The sets, of equal dimension.
    tol : float, optional
        Relative slack on the support comparisons.
    method : {"auto", "exact", "lp"}, optional
        How a zonotope ``B`` is tested (see above).

    Returns
    -------
    bool
        Whether ``A ⊆ B`` (for ``method="lp"`` False may be a false negative).

    Raises
    ------
    TypeError
        If ``A`` or ``B`` is not a set, or the pair has no test.

    Examples
    --------
    >>> from lbnmpc.sets import Box, is_subset
    >>> bool(is_subset(Box([0, 0], [1, 1]), Box([-1, -1], [2, 2])))
    True
    """
    if not (_is_set(A) and _is_set(B)):
        raise TypeError(f"is_subset needs two sets, got {type(A).__name__} and "
                        f"{type(B).__name__}")
    same_dim(A.dim, B.dim, "is_subset", "left set", "right set")
    if method not in ("auto", "exact", "lp"):
        raise ValueError(f"method must be 'auto', 'exact' or 'lp', got {method!r}")
    if isinstance(A, HPolytope) and A.is_empty():
        return True
    if isinstance(B, Box | HPolytope):
        return _within_supports(A, B.to_hpolytope(), tol)
    if isinstance(B, Zonotope):
        # A planar zonotope has only 2m facets (C(m, 1) subsets), so its exact test stays
        # cheap far beyond the general limit, where the LP's m1 x m2 unknowns do not
        # (a 2-D mRPI bound with 3000 generators took 10 GB in Clarabel).
        n_sub = B.n_facet_combinations()
        small = n_sub <= EXACT_FACET_LIMIT or (B.rank() <= 2 and n_sub <= MAX_FACET_COMBINATIONS)
        if isinstance(A, Box | Zonotope) and (method == "lp" or (method == "auto" and not small)):
            Z1 = A.to_zonotope() if isinstance(A, Box) else A
            return _zonotope_in_zonotope_lp(Z1, B, tol)
        if isinstance(A, HPolytope):
            A.require_bounded("is_subset of a zonotope")
        return _within_supports(A, B.to_hpolytope(), tol)
    # B is an ellipsoid: maximize a convex quadratic over A, attained at vertices.
    if isinstance(A, Ellipsoid):
        return _ellipsoid_in_ellipsoid(A, B, tol)
    if isinstance(A, Box):
        A = A.to_zonotope()
    verts = _zonotope_vertices_nd(A) if isinstance(A, Zonotope) else A.vertices_nd()
    return bool(np.all(B.contains(verts, tol=tol * max(1.0, B.alpha))))


def intersect_box(S, region):
    """``S ∩ region`` for a Box or HPolytope ``S`` and a Box ``region`` (exact); a box
    stays a box, a polytope gains the box's rows. ``region=None`` returns ``S``.

    Parameters
    ----------
    S : Box or HPolytope
    region : Box or None

    Returns
    -------
    Box or HPolytope

    Raises
    ------
    ValueError
        When two boxes do not intersect.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> intersect_box(Box(-np.ones(2), np.ones(2)), Box(np.zeros(2), 2 * np.ones(2))).lb
    array([0., 0.])
    """
    if region is None:
        return S
    if isinstance(S, Box):
        lb, ub = np.maximum(S.lb, region.lb), np.minimum(S.ub, region.ub)
        if np.any(lb > ub):
            raise ValueError("the W region does not intersect the constraint set")
        return Box(lb, ub)
    R = region.to_hpolytope()
    return HPolytope(np.vstack([S.H, R.H]), np.concatenate([S.h, R.h]))
