"""Polytopes by their vertices ``conv{v_1, ..., v_p}``: the representation in which the
reachable sets of a linear difference inclusion stay exact (``conv ∪_i M_i S`` is the hull
of the images of S's vertices).

Support values are a maximum over the vertices (exact); membership is one LP per point.
:func:`extreme_points` prunes a point cloud to its hull's vertices in the cloud's own
affine hull (a flat cloud — a segment in the plane — is not an error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from .._validate import as_matrix
from . import base
from .base import ConvexSet, check_dims, hull_2d, owned
from .box import Box

#: Relative size below which a singular value of a point cloud's spread counts as zero
#: (the cloud is flat in that direction).
FLAT_RTOL = 1e-12


def extreme_points(points: ArrayLike, *, inflate: float = 1e-12) -> NDArray[np.float64]:
    """The vertices of a polytope containing ``conv(points)``: the hull's vertices, moved
    outward from their centroid by the relative ``inflate`` (the pruning is floating
    point: the small push keeps the result a superset of the cloud's hull).

    The cloud's affine hull is found first (an SVD of the centred points, each coordinate
    scaled to its range; singular values below :data:`FLAT_RTOL` of the largest are flat
    directions) and Qhull runs in it, so flat clouds are handled; 1-D clouds keep their two
    ends. What the flat directions held (thinner than ``FLAT_RTOL``, but not zero) is not
    dropped: the vertices are summed with its box along them, so the result still
    contains every point.

    Parameters
    ----------
    points : array_like, shape (m, n)
    inflate : float
        Relative outward push of the vertices from their centroid.

    Returns
    -------
    ndarray, shape (p, n)

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.5, 0.5]])
    >>> extreme_points(pts, inflate=0.0).tolist()       # a flat cloud: its two ends
    [[0.0, 0.0], [2.0, 2.0]]
    """
    # No np.unique first: sorting the rows cost more than Qhull itself (1.3 of 1.9 s over
    # the CSTR's design), and Qhull and the SVD take repeated points as they are.
    P = as_matrix(points, "points")
    if P.shape[0] <= 1:
        return P
    c = P.mean(axis=0)
    width = P.max(axis=0) - P.min(axis=0)
    scale = np.where(width > 0, width, 1.0)
    D = (P - c) / scale
    _, sv, Vt = np.linalg.svd(D, full_matrices=False)
    rank = int(np.sum(sv > FLAT_RTOL * sv[0])) if sv[0] > 0 else 0
    if rank == 0:
        return P[:1]
    Y = D @ Vt[:rank].T
    if rank == 1:
        keep = np.unique([int(np.argmin(Y[:, 0])), int(np.argmax(Y[:, 0]))])
    else:
        from scipy.spatial import ConvexHull

        keep = np.sort(ConvexHull(Y).vertices)
    V = D[keep]
    flat = Vt[rank:]
    R = D @ flat.T
    # Thicker than rounding along a flat direction: the kept vertices, projected into the
    # affine hull, summed with the box of what the points hold along the flat ones.
    if flat.shape[0] and np.abs(R).max() > 64 * np.finfo(float).eps * np.abs(D).max():
        lo, hi = R.min(axis=0), R.max(axis=0)
        corners = np.array(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij")
                           ).reshape(flat.shape[0], -1).T
        V = (Y[keep] @ Vt[:rank])[:, None, :] + (corners @ flat)[None, :, :]
        V = V.reshape(-1, P.shape[1])
    return c + V * scale * (1.0 + inflate)


@dataclass(frozen=True, eq=False)
class VPolytope(ConvexSet):
    """The polytope ``conv{v_1, ..., v_p}`` (vertices as rows of ``V``; redundant points
    are allowed: every operation is exact for the hull).

    Parameters
    ----------
    V : array_like, shape (p, n)
        At least one point.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import VPolytope
    >>> S = VPolytope(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]))
    >>> float(S.support([1.0, 1.0])), S.interval_hull().ub.tolist()
    (2.0, [1.0, 2.0])
    >>> S.contains([[0.2, 0.2], [1.0, 1.0]]).tolist()
    [True, False]
    """

    V: NDArray[np.float64]

    def __post_init__(self) -> None:
        V = as_matrix(self.V, "V")
        if V.shape[0] < 1:
            raise ValueError("a VPolytope needs at least one vertex")
        if not base.all_finite(V):
            raise ValueError("V must be finite")
        object.__setattr__(self, "V", owned(V, self.V))

    @property
    def dim(self) -> int:
        """Ambient dimension ``n``."""
        return int(self.V.shape[1])

    @property
    def n_vertices(self) -> int:
        """Number of stored points ``p`` (the hull's vertices after :func:`extreme_points`)."""
        return int(self.V.shape[0])

    def is_empty(self) -> bool:
        """Never empty (it holds at least one point).

        Returns
        -------
        bool
            Always False.
        """
        return False

    def support(self, d: ArrayLike) -> NDArray[np.float64] | float:
        """``h(d) = max_i v_i' d`` for one direction ``(n,)`` or many (rows). Exact.

        Parameters
        ----------
        d : array_like
            One direction or many as rows.

        Returns
        -------
        float or ndarray
        """
        D, single = base.directions(d, self.dim)
        h = (D @ self.V.T).max(axis=1)
        return float(h[0]) if single else h

    def interval_hull(self) -> Box:
        """The smallest box containing the polytope. Exact.

        Returns
        -------
        Box
        """
        return Box(self.V.min(axis=0), self.V.max(axis=0))

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Membership of one point or many (rows): one LP per point, ``V' λ = p``,
        ``λ >= 0``, ``Σ λ = 1`` (``tol`` an absolute slack per coordinate). Exact up to
        the LP's tolerance.

        Parameters
        ----------
        points : array_like
            One point ``(n,)`` or many as rows ``(k, n)``.
        tol : float, optional
            Slack on the membership test.

        Returns
        -------
        bool or ndarray of bool
        """
        P, single = base.points(points, self.dim)
        p = self.n_vertices
        A_ub = np.vstack([self.V.T, -self.V.T])
        inside = np.empty(P.shape[0], dtype=bool)
        for i, x in enumerate(P):
            res = linprog(np.zeros(p), A_ub=A_ub, b_ub=np.concatenate([x + tol, -x + tol]),
                          A_eq=np.ones((1, p)), b_eq=[1.0], bounds=[(0, None)] * p,
                          method="highs")
            inside[i] = res.status == 0
        return bool(inside[0]) if single else inside

    def vertices(self, dims: tuple[int, int] = (0, 1)) -> NDArray[np.float64]:
        """Vertices of the projection onto ``dims``, counter-clockwise. Exact.

        Parameters
        ----------
        dims : tuple of int, optional

        Returns
        -------
        ndarray
        """
        i, j = check_dims(dims, self.dim)
        return hull_2d(self.V[:, [i, j]])

    def __repr__(self) -> str:
        return f"VPolytope(dim={self.dim}, vertices={self.n_vertices})"
