"""The contraction tube's sets as the reachable sets of the closed-loop difference inclusion.

With the gain ``K_δ`` the error ``e = x − z`` between the true and the nominal state obeys
(integral form of the mean-value theorem along the segment, which lies in the region)

    e⁺ = M̄ e + w,    M̄ = ∫_0^1 [A + B K_δ](z + t e) dt ∈ conv{M_i = A_i + B_i K_δ},

so ``e⁺ ∈ conv ∪_i M_i S ⊕ W`` when ``e ∈ S`` (``M̄ e = Σ λ_i M_i e``). The *gaps*
``G_0 = conv(W ∪ {0})`` (the origin in every set keeps ``X ⊖ T_k ⊆ X``: the plan stays in
the hull's region), ``G_{j+1} = conv ∪_i M_i G_j`` bound how one step's model error
spreads over j steps, and the tube ``C_k = G_0 ⊕ … ⊕ G_{k−1}`` is what the contraction
metric's ellipsoids bound from outside (each ``M_i`` contracts the ``P_δ`` norm by ρ, so
``G_j`` lies in the ball of radius ``ρ^j w̄``): the same certificate, a tighter tube.
``C_k ⊕ G_k = C_{k+1}`` holds by construction, which is what Lemma 1's candidate needs
(its deviation from the previous plan at stage k lies in ``G_k``); the recursion
``C_{k+1} = conv ∪ M_i C_k ⊕ W`` would be tighter still but breaks that inclusion.

Every set is kept by its vertices (:class:`~lbnmpc.sets.VPolytope`): the hull of the images
of a polytope's vertices is exact for ``conv ∪_i M_i S``, and a Minkowski sum is the hull
of the pairwise sums. The pruning (Qhull in the sets' affine hull) is floating point, so
each set is pushed outward from its centroid by a relative 1e-12 (**certified by the hull
up to that rounding**). Vertex counts grow with the dimension: the refinement is offered
for ``nx <=`` :data:`LDI_MAX_NX` and stops with :class:`LDITooLarge` past
:data:`MAX_POINTS` candidate points in one step (the caller keeps the ellipsoids).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..sets import VPolytope, Zonotope, extreme_points

#: Largest state dimension for which :func:`~lbnmpc.tubes.contraction.contraction_tube`
#: refines the ellipsoids by the difference inclusion's sets (vertex counts grow fast
#: beyond; the CSTR's sets have up to ~300 vertices in the plane).
LDI_MAX_NX = 3
#: Most candidate points one step may produce before pruning.
MAX_POINTS = 400_000


class LDITooLarge(ValueError):
    """The difference inclusion's sets grew past :data:`MAX_POINTS` candidate points."""


def closed_loop_vertices(A: NDArray[np.float64], B: NDArray[np.float64],
                         K: NDArray[np.float64]) -> NDArray[np.float64]:
    """``M_i = A_i + B_i K`` for a hull's vertices (shapes (V, n, n), (V, n, m)).

    Examples
    --------
    >>> import numpy as np
    >>> M = closed_loop_vertices(np.ones((2, 1, 1)), np.ones((2, 1, 1)), -0.5 * np.eye(1))
    >>> M[:, 0, 0]
    array([0.5, 0.5])
    """
    return np.asarray(A, float) + np.asarray(B, float) @ np.asarray(K, float)


def ldi_gaps(M: NDArray[np.float64], W_vertices: NDArray[np.float64], N: int, *,
             max_points: int = MAX_POINTS) -> tuple[NDArray[np.float64], ...]:
    """The vertices of ``G_0 = conv(W ∪ {0})``, ``G_{j+1} = conv ∪_i M_i G_j``, ``j < N``.

    Parameters
    ----------
    M : ndarray, shape (V, n, n)
        The closed-loop vertices (:func:`closed_loop_vertices`).
    W_vertices : ndarray, shape (p, n)
        Points whose hull contains the model error.
    N : int
        How many gaps (``G_0 .. G_{N−1}``).
    max_points : int
        Candidate points allowed in one step.

    Returns
    -------
    tuple of ndarray
        The vertices of each ``G_j`` (outward-rounded).

    Raises
    ------
    LDITooLarge
        When a step would produce more than ``max_points`` candidates.

    Examples
    --------
    >>> import numpy as np
    >>> M = np.array([[[0.5]], [[-0.8]]])
    >>> [sorted(g.ravel().round(6).tolist()) for g in ldi_gaps(M, np.array([[-1.0], [2.0]]), 3)]
    [[-1.0, 2.0], [-1.6, 1.0], [-0.8, 1.28]]
    """
    M = np.asarray(M, float)
    Wv = np.asarray(W_vertices, float)
    # The origin joins W: every set then contains it, so X ⊖ T_k ⊆ X keeps the nominal
    # state in the hull's region too (a W off the origin, a biased D, would otherwise
    # give negative offsets and a plan outside the region; found by review).
    G = extreme_points(np.vstack([Wv, np.zeros((1, Wv.shape[1]))]))
    out = []
    for _ in range(int(N)):
        out.append(G)
        if G.shape[0] * M.shape[0] > max_points:
            raise LDITooLarge(f"{G.shape[0]} vertices × {M.shape[0]} hull vertices exceed "
                              f"{max_points} points")
        G = extreme_points(np.einsum("vij,pj->vpi", M, G).reshape(-1, M.shape[1]))
    return tuple(out)


def ldi_tube(gaps: tuple[NDArray[np.float64], ...], *, max_points: int = MAX_POINTS
             ) -> tuple[VPolytope | Zonotope, ...]:
    """``C_0 = {0}``, ``C_{k+1} = C_k ⊕ G_k`` (vertex sets; the pairwise sums pruned).

    Parameters
    ----------
    gaps : tuple of ndarray
        :func:`ldi_gaps`.
    max_points : int
        Candidate points allowed in one sum.

    Returns
    -------
    tuple
        ``C_0`` (a point zonotope, as the other tubes') and ``C_1 .. C_N``
        (:class:`~lbnmpc.sets.VPolytope`).

    Raises
    ------
    LDITooLarge
        When a sum would have more than ``max_points`` candidates.
    """
    n = gaps[0].shape[1] if gaps else 0
    out: list[VPolytope | Zonotope] = [Zonotope.point(np.zeros(n))]
    C = np.zeros((1, n))
    for G in gaps:
        if C.shape[0] * G.shape[0] > max_points:
            raise LDITooLarge(f"{C.shape[0]} × {G.shape[0]} vertices exceed {max_points} "
                              f"points")
        C = extreme_points((C[:, None, :] + G[None, :, :]).reshape(-1, n))
        out.append(VPolytope(C))
    return tuple(out)


def ldi_offsets(gaps: tuple[NDArray[np.float64], ...], D: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """Support values of ``C_0 .. C_N`` in the directions ``D`` (rows): the running sums
    of the gaps' supports (a Minkowski sum's support is the sum; exact).

    Parameters
    ----------
    gaps : tuple of ndarray
    D : ndarray, shape (q, n)

    Returns
    -------
    ndarray, shape (N + 1, q)

    Examples
    --------
    >>> import numpy as np
    >>> ldi_offsets((np.array([[-1.0], [2.0]]), np.array([[0.5]])), np.array([[1.0]])).ravel()
    array([0. , 2. , 2.5])
    """
    D = np.asarray(D, float)
    steps = [np.zeros(D.shape[0])] + [(D @ G.T).max(axis=1) for G in gaps]
    return np.cumsum(np.array(steps), axis=0)
