"""Polytopes in halfspace form ``{x : H x <= h}``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from . import base
from .base import ConvexSet, check_dims, fast_matrix, fast_vector, owned, polygon_by_support
from .box import Box


@dataclass(frozen=True, eq=False)
class HPolytope(ConvexSet):
    """The polyhedron ``{x : H x <= h}``.

    Rows of ``H`` are not normalized, so support computations and tightening are
    exact in the user's own units. Boundedness is not assumed at construction; the
    operations that need it say so and check it.

    Parameters
    ----------
    H : ndarray
        Facet normals as rows, shape ``(m, n)``.
    h : ndarray
        Offsets, shape ``(m,)``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import HPolytope
    >>> H = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        >>> P = HPolytope(H, np.array([1.0, 0.0, 0.0]))        # the triangle x, y >= 0, x + y <= 1
    >>> round(float(P.support([1.0, 0.0])), 9)     # one LP: the vertex (1, 0)
    1.0
    >>> bool(P.contains([0.2, 0.2])), bool(P.contains([0.8, 0.8]))
    (True, False)
    """

    H: NDArray[np.float64]
    h: NDArray[np.float64]

    def __post_init__(self) -> None:
        H0, h0 = self.H, self.h
        H = fast_matrix(H0, "H")
        h = fast_vector(h0, "h", H.shape[0])
        small = H.size <= 256  # a zero row has no truthy entry; checked in Python if small
        if not (all(map(any, H.tolist())) if small else H.any(axis=1).all()):
            i = int(np.flatnonzero(np.all(H == 0, axis=1))[0])
            raise ValueError(f"row {i} of H is zero; drop it (or it makes the set empty)")
        H, h = owned(H, H0), owned(h, h0)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    @classmethod
    def _trusted(cls, H: NDArray[np.float64], h: NDArray[np.float64]) -> HPolytope:
        # Internal constructor: tightening builds 2 (N + 1) polytopes sharing one read-only
        # H; validating the same rows again each time is pure overhead.
        P = object.__new__(cls)
        h = np.ascontiguousarray(h, dtype=float)
        h.setflags(write=False)
        object.__setattr__(P, "H", H)
        object.__setattr__(P, "h", h)
        return P

    @property
    def dim(self) -> int:
        """Dimension of the ambient space."""
        return int(self.H.shape[1])

    @property
    def n_facets(self) -> int:
        """Number of halfspaces (rows of ``H``)."""
        return int(self.H.shape[0])

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Membership of one point (shape ``(n,)``) or many (shape ``(k, n)``). Exact.

        Parameters
        ----------
        points : array_like
            One point ``(n,)`` or many as rows ``(k, n)``.
        tol : float, optional
            Absolute slack on every facet.

        Returns
        -------
        bool or ndarray of bool
            Membership of the point, or one flag per row.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import HPolytope
        >>> H = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        >>> P = HPolytope(H, np.array([1.0, 0.0, 0.0]))        # the triangle x, y >= 0, x + y <= 1
        >>> P.contains([[0.2, 0.2], [0.8, 0.8]]).tolist()
        [True, False]
        """
        p, single = base.points(points, self.dim)
        inside = np.all(p @ self.H.T <= self.h + tol, axis=1)
        return bool(inside[0]) if single else inside

    def _lp(self, c: NDArray[np.float64]):
        return linprog(-c, A_ub=self.H, b_ub=self.h, bounds=[(None, None)] * self.dim,
                       method="highs")

    def support(self, directions: ArrayLike) -> NDArray[np.float64] | float:
        """Support function ``max_{H x <= h} d'x``, one LP per direction (exact).

        Returns ``+inf`` in directions of unboundedness and ``-inf`` for an empty set.

        Parameters
        ----------
        directions : array_like
            One direction ``(n,)`` or many as rows ``(k, n)``.

        Returns
        -------
        float or ndarray
            ``max_{H x <= h} d'x`` per direction (``inf`` where unbounded).

        Raises
        ------
        RuntimeError
            If an LP fails (other than by unboundedness).

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import HPolytope
        >>> H = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        >>> P = HPolytope(H, np.array([1.0, 0.0, 0.0]))        # the triangle x, y >= 0, x + y <= 1
        >>> np.round(P.support([[1.0, 0.0], [1.0, 1.0]]), 9).tolist()
        [1.0, 1.0]
        """
        d, single = base.directions(directions, self.dim)
        out = np.empty(d.shape[0])
        for i, di in enumerate(d):
            res = self._lp(di)
            if res.status == 2:
                out[i] = -np.inf
            elif res.status == 3:
                out[i] = np.inf
            elif res.status == 0:
                out[i] = -res.fun
            else:
                raise RuntimeError(f"support LP failed: {res.message}")
        return float(out[0]) if single else out

    def is_empty(self) -> bool:
        """Whether no point satisfies ``H x <= h`` (one LP, exact up to LP tolerance).

        Returns
        -------
        bool
            Whether the set is empty.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import HPolytope
        >>> HPolytope(np.array([[1.0], [-1.0]]), np.array([0.0, -1.0])).is_empty()
        True
        """
        res = linprog(np.zeros(self.dim), A_ub=self.H, b_ub=self.h,
                      bounds=[(None, None)] * self.dim, method="highs")
        return res.status == 2

    def is_bounded(self) -> bool:
        """Whether the set is bounded (support finite along ± every axis).

        Returns
        -------
        bool
            Whether every axis support is finite.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import HPolytope
        >>> HPolytope(np.array([[1.0, 0.0]]), np.array([1.0])).is_bounded()
        False
        """
        eye = np.eye(self.dim)
        return bool(np.all(np.isfinite(self.support(np.vstack([eye, -eye])))))

    def interval_hull(self) -> Box:
        """The smallest box containing the set (2 n LPs, exact). Requires boundedness.

        Returns
        -------
        Box
            The smallest box containing the set.

        Raises
        ------
        ValueError
            If the set is empty or unbounded.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import HPolytope
        >>> H = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        >>> P = HPolytope(H, np.array([1.0, 0.0, 0.0]))        # the triangle x, y >= 0, x + y <= 1
        >>> np.round(P.interval_hull().ub, 9).tolist()
        [1.0, 1.0]
        """
        eye = np.eye(self.dim)
        s = self.support(np.vstack([eye, -eye]))
        if not np.all(np.isfinite(s)):
            raise ValueError("interval_hull needs a bounded, non-empty HPolytope")
        return Box(-s[self.dim:], s[: self.dim])

    def to_hpolytope(self) -> HPolytope:
        """The polytope itself.

        Returns
        -------
        HPolytope
            ``self``.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> P = Box([0.0], [1.0]).to_hpolytope()
        >>> P.to_hpolytope() is P
        True
        """
        return self

    def require_bounded(self, what: str) -> None:
        """Raise a ValueError naming ``what`` if the set is empty or unbounded.

        Parameters
        ----------
        what : str
            The name of the set in the message.

        Raises
        ------
        ValueError
            If the set is empty or unbounded.
        """
        if self.is_empty():
            raise ValueError(f"{what} needs a non-empty HPolytope, but H x <= h is infeasible")
        if not self.is_bounded():
            raise ValueError(f"{what} needs a bounded HPolytope, but this one is unbounded; "
                             f"add constraints (e.g. intersect with a box)")

    def _chebyshev_lp(self):
        """The Chebyshev-centre LP ``max r s.t. H x + ||H_i|| r <= h`` (HiGHS result)."""
        norms = np.linalg.norm(self.H, axis=1)
        c = np.zeros(self.dim + 1)
        c[-1] = -1.0
        return linprog(c, A_ub=np.hstack([self.H, norms[:, None]]), b_ub=self.h,
                       bounds=[(None, None)] * (self.dim + 1), method="highs")

    def chebyshev_center(self) -> tuple[NDArray[np.float64], float]:
        """Center and radius of the largest Euclidean ball inside the set (one LP, exact).

        The radius is negative when the set is empty (then it is the smallest uniform
        relaxation, in units of ``||H_i||``, that would make it non-empty) and ``inf`` when
        the set contains arbitrarily large balls.

        Returns
        -------
        center : ndarray
            The ball's center.
        radius : float
            Its radius.

        Raises
        ------
        RuntimeError
            If the LP fails.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> c, r = Box([0.0, 0.0], [2.0, 1.0]).to_hpolytope().chebyshev_center()
        >>> round(float(r), 9)
        0.5
        """
        res = self._chebyshev_lp()
        if res.status == 3:
            return np.full(self.dim, np.nan), float("inf")
        if res.status != 0:
            raise RuntimeError(f"Chebyshev-center LP failed: {res.message}")
        return res.x[:-1], float(res.x[-1])

    def _support_point(self, d: NDArray[np.float64], what: str = "vertices"
                       ) -> tuple[float, NDArray[np.float64]]:
        res = self._lp(d)
        if res.status == 2:
            raise ValueError(f"{what} needs a non-empty HPolytope, but H x <= h is infeasible")
        if res.status == 3:
            raise ValueError(f"{what} needs a bounded HPolytope, but this one is unbounded; "
                             f"add constraints (e.g. intersect with a box)")
        if res.status != 0:
            raise RuntimeError(f"support LP failed: {res.message}")
        return -float(res.fun), res.x

    def vertices(self, dims: tuple[int, int] = (0, 1)) -> NDArray[np.float64]:
        """Vertices of the projection onto ``dims``, counter-clockwise. Exact.

        The projection of a polytope is a polygon; it is found from LPs in the outward
        normals of its current edges until every edge is certified (a few LPs per vertex).
        Requires a bounded, non-empty polytope.

        Parameters
        ----------
        dims : tuple of int, optional
            The two coordinates to project onto.

        Returns
        -------
        ndarray
            The vertices as rows, counter-clockwise.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import HPolytope
        >>> H = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        >>> P = HPolytope(H, np.array([1.0, 0.0, 0.0]))        # the triangle x, y >= 0, x + y <= 1
        >>> (np.round(P.vertices(), 9) + 0.0).tolist()     # + 0.0: no -0.0
        [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
        """
        i, j = check_dims(dims, self.dim)
        # The support LPs themselves detect emptiness and unboundedness (in the projected
        # directions — what matters for drawing), so no separate checks are needed.

        def sp(d2):
            d = np.zeros(self.dim)
            d[[i, j]] = d2
            val, x = self._support_point(d)
            return val, x[[i, j]]

        return polygon_by_support(sp)

    def vertices_nd(self) -> NDArray[np.float64]:
        """All vertices in the full dimension (scipy's halfspace intersection, exact up to
        floating point). For small, bounded, full-dimensional polytopes only.

        Returns
        -------
        ndarray
            The vertices as rows, shape ``(k, n)``.

        Raises
        ------
        ValueError
            If the polytope is flat.
        """
        from scipy.spatial import HalfspaceIntersection

        self.require_bounded("vertices_nd")
        x0, r = self.chebyshev_center()
        if r <= 1e-12:
            raise ValueError("vertices_nd needs a full-dimensional polytope (it is flat)")
        if self.dim == 1:
            s = self.support(np.array([[1.0], [-1.0]]))
            return np.array([[s[0]], [-s[1]]])
        hs = HalfspaceIntersection(np.hstack([self.H, -self.h[:, None]]), x0)
        return np.unique(np.round(hs.intersections, 12), axis=0)

    def __repr__(self) -> str:
        return f"HPolytope(dim={self.dim}, facets={self.n_facets})"


def as_set(value, name: str, dim: int) -> Box | HPolytope:
    """Normalize a constraint set given by the user.

    Accepts a :class:`Box`, an :class:`HPolytope` or a ``(lower, upper)`` pair (scalars
    broadcast to ``dim``); the pair becomes a :class:`Box`. Raises with ``name`` in the
    message on a wrong type or dimension.

    Parameters
    ----------
    value : Box, HPolytope or tuple
        The set, or a ``(lower, upper)`` pair.
    name : str
        The set's name in error messages.
    dim : int
        The required dimension.

    Returns
    -------
    Box or HPolytope
        The set (a pair becomes a Box).

    Raises
    ------
    TypeError
        If ``value`` is of another type.
    ValueError
        If its dimension is not ``dim`` or the bounds are invalid.
    """
    if isinstance(value, tuple | list) and len(value) == 2:
        lo = np.asarray(value[0], float)
        hi = np.asarray(value[1], float)
        try:
            value = Box(np.broadcast_to(lo, (dim,)).copy(), np.broadcast_to(hi, (dim,)).copy())
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from exc
    if not isinstance(value, Box | HPolytope):
        raise TypeError(f"{name} must be a Box, an HPolytope or a (lower, upper) pair, "
                        f"got {type(value).__name__}")
    if value.dim != dim:
        raise ValueError(f"{name} has dimension {value.dim}, expected {dim}")
    return value


def as_polytope(value, name: str, dim: int) -> HPolytope:
    """Like :func:`as_set` but always returns the H-form (exact conversion).

    Parameters
    ----------
    value : Box, HPolytope or tuple
        The set, or a ``(lower, upper)`` pair.
    name : str
        The set's name in error messages.
    dim : int
        The required dimension.

    Returns
    -------
    HPolytope
        The set in H-form.

    Raises
    ------
    TypeError, ValueError
        As :func:`as_set`.
    """
    return as_set(value, name, dim).to_hpolytope()
