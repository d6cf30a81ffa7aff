"""Axis-aligned boxes ``{x : lb <= x <= ub}``."""

from __future__ import annotations

from dataclasses import dataclass
from math import isfinite
from operator import gt

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector
from . import base
from .base import F64, ConvexSet, all_finite, check_dims, fast_vector, hull_2d, owned, set_class

_EYE: dict[int, NDArray[np.float64]] = {}


@dataclass(frozen=True, eq=False)
class Box(ConvexSet):
    """The box ``{x : lb <= x <= ub}``.

    Parameters
    ----------
    lb, ub : array_like
        Lower and upper bounds of equal length; ``lb <= ub`` elementwise. A box with
        ``lb == ub`` in some coordinate is flat there but not empty.

    Examples
    --------
    >>> from lbnmpc.sets import Box
    >>> B = Box([-1.0, -2.0], [1.0, 2.0])
    >>> B.center.tolist(), float(B.support([1.0, 1.0]))
    ([0.0, 0.0], 3.0)
    >>> bool(B.contains([0.5, -1.5])), bool(B.contains([1.5, 0.0]))
    (True, False)
    """

    lb: NDArray[np.float64]
    ub: NDArray[np.float64]

    def __post_init__(self) -> None:
        lb0, ub0 = lb, ub = self.lb, self.ub
        if (type(lb) is np.ndarray and type(ub) is np.ndarray and lb.dtype is F64
                and ub.dtype is F64 and lb.ndim == 1 and lb.shape == ub.shape):
            # Fast path, one pass over the bounds as Python floats: what as_vector would
            # return unchanged (finite 1-D float64 of equal length), then the order check.
            lo, hi = lb.tolist(), ub.tolist()
            if not (all(map(isfinite, lo)) and all(map(isfinite, hi))):
                lb = fast_vector(lb, "lb")  # raises the checked constructor's error
                ub = fast_vector(ub, "ub", lb.shape[0])
        else:
            lb = fast_vector(lb, "lb")
            ub = fast_vector(ub, "ub", lb.shape[0])
            lo, hi = lb.tolist(), ub.tolist()
        if any(map(gt, lo, hi)):
            i = int(np.flatnonzero(lb > ub)[0])
            raise ValueError(
                f"Box lower bound above upper bound in coordinate {i}: lb[{i}]={lb[i]:g} > "
                f"ub[{i}]={ub[i]:g}; swap them or fix the bounds")
        lb, ub = owned(lb, lb0), owned(ub, ub0)
        object.__setattr__(self, "lb", lb)
        object.__setattr__(self, "ub", ub)

    @classmethod
    def symmetric(cls, half_widths: ArrayLike, center: ArrayLike | None = None) -> Box:
        """The box ``center ± half_widths``.

        Parameters
        ----------
        half_widths : array_like
            Non-negative half-widths, one per coordinate.
        center : array_like, optional
            The center (default the origin).

        Returns
        -------
        Box
            ``center ± half_widths``.

        Raises
        ------
        ValueError
            If a half-width is negative.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> Box.symmetric([1.0, 0.5], center=[2.0, 0.0]).lb.tolist()
        [1.0, -0.5]
        """
        r = as_vector(half_widths, "half_widths")
        if np.any(r < 0):
            raise ValueError("half_widths must be >= 0")
        c = np.zeros_like(r) if center is None else as_vector(center, "center", r.shape[0])
        return cls(c - r, c + r)

    @property
    def dim(self) -> int:
        """Dimension of the ambient space."""
        return int(self.lb.shape[0])

    @property
    def center(self) -> NDArray[np.float64]:
        """Midpoint ``(lb + ub) / 2``."""
        return 0.5 * (self.lb + self.ub)

    @property
    def radius(self) -> NDArray[np.float64]:
        """Half-widths ``(ub - lb) / 2``."""
        return 0.5 * (self.ub - self.lb)

    def is_empty(self) -> bool:
        """A validated box is never empty.

        Returns
        -------
        bool
            Always False.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> Box([0.0], [0.0]).is_empty()
        False
        """
        return False

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Membership of one point (shape ``(n,)``) or many (shape ``(k, n)``). Exact.

        Parameters
        ----------
        points : array_like
            One point, shape ``(n,)``, or many, shape ``(k, n)``.
        tol : float, optional
            Absolute slack on every bound.

        Returns
        -------
        bool or ndarray of bool
            Membership of the point, or one flag per row.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> B = Box([-1.0, 0.0], [1.0, 2.0])
        >>> B.contains([0.0, 1.0])
        True
        >>> B.contains([[0.0, 1.0], [2.0, 1.0]]).tolist()
        [True, False]
        """
        p, single = base.points(points, self.dim)
        inside = np.all((p >= self.lb - tol) & (p <= self.ub + tol), axis=1)
        return bool(inside[0]) if single else inside

    def support(self, directions: ArrayLike) -> NDArray[np.float64] | float:
        """Support function ``max_{x in box} d'x`` for one or many directions (rows). Exact.

        Parameters
        ----------
        directions : array_like
            One direction ``(n,)`` or many as rows ``(k, n)``.

        Returns
        -------
        float or ndarray
            ``max_{x in box} d'x`` per direction.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> Box([-1.0, 0.0], [1.0, 2.0]).support([1.0, 1.0])
        3.0
        """
        d, single = base.directions(directions, self.dim)
        val = d @ self.center + np.abs(d) @ self.radius
        return float(val[0]) if single else val

    def to_hpolytope(self):
        """The same set as an :class:`HPolytope` with ``2 n`` facets. Exact.

        Returns
        -------
        HPolytope
            The box's ``2 n`` facets.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> P = Box([0.0, 0.0], [1.0, 2.0]).to_hpolytope()
        >>> P.H.shape, bool(P.contains([1.0, 2.0]))
        ((4, 2), True)
        """
        eye = np.eye(self.dim)
        return set_class("HPolytope")(np.vstack([eye, -eye]), np.concatenate([self.ub, -self.lb]))

    def interval_hull(self) -> Box:
        """The box itself.

        Returns
        -------
        Box
            ``self``.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> B = Box([0.0], [1.0])
        >>> B.interval_hull() is B
        True
        """
        return self

    def to_zonotope(self):
        """The same set as a :class:`Zonotope` with one generator per non-flat axis. Exact.

        Returns
        -------
        Zonotope
            Center ``c`` and one generator per non-flat axis.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> Z = Box([0.0, 0.0], [1.0, 2.0]).to_zonotope()
        >>> Z.c.tolist(), Z.G.tolist()
        ([0.5, 1.0], [[0.5, 0.0], [0.0, 1.0]])
        """
        c, G = self._center_generators()
        return set_class("Zonotope")._trusted(c, G)  # type: ignore[attr-defined]

    def _center_generators(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        # Center and generator matrix of to_zonotope() (one column per non-flat axis),
        # from already validated bounds.
        r, c = self.radius, self.center
        finite = all_finite(r) and all_finite(c)
        if finite and all(r.tolist()):  # no flat axis: G = diag(r), one product with a
            n = r.shape[0]               # cached identity
            eye = _EYE.get(n)
            if eye is None:
                eye = np.eye(n)
                eye.setflags(write=False)
                eye = _EYE.setdefault(n, eye)
            return c, eye * r
        nz = np.flatnonzero(r > 0)
        G = np.zeros((self.dim, nz.size))
        G[nz, np.arange(nz.size)] = r[nz]
        if not finite:  # overflow: the checked constructor raises as it always did
            Z = set_class("Zonotope")(c, G)
            return Z.c, Z.G
        return c, G

    def vertices(self, dims: tuple[int, int] = (0, 1)) -> NDArray[np.float64]:
        """Corners of the projection onto ``dims``, counter-clockwise. Exact.

        Parameters
        ----------
        dims : tuple of int, optional
            The two coordinates to project onto.

        Returns
        -------
        ndarray
            The corners as rows, counter-clockwise.

        Examples
        --------
        >>> from lbnmpc.sets import Box
        >>> Box([0.0, 0.0], [1.0, 2.0]).vertices().tolist()
        [[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [0.0, 2.0]]
        """
        i, j = check_dims(dims, self.dim)
        lo, hi = self.lb[[i, j]], self.ub[[i, j]]
        return hull_2d(np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]],
                                 [lo[0], hi[1]]]))

    def __repr__(self) -> str:
        return f"Box(lb={self.lb.tolist()}, ub={self.ub.tolist()})"
