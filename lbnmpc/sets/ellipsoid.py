"""Ellipsoids ``{x : (x - c)' P (x - c) <= α}``: the shape of terminal sets ``Ω_α``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_vector, as_weight, positive
from . import base
from .base import ConvexSet, check_dims, owned
from .box import Box


@dataclass(frozen=True, eq=False)
class Ellipsoid(ConvexSet):
    """The ellipsoid ``{x : (x - c)' P (x - c) <= alpha}``.

    Parameters
    ----------
    P : array_like, shape (n, n)
        Symmetric positive definite shape matrix.
    alpha : float
        Level, > 0.
    c : array_like, shape (n,), optional
        Center (default the origin).

    Notes
    -----
    Never empty. Support function, membership, interval hull, containment in a
    polytope and linear maps by invertible matrices are exact closed forms.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Ellipsoid
    >>> E = Ellipsoid(np.diag([1.0, 4.0]), 1.0, np.zeros(2))   # x'Px <= 1
    >>> round(float(E.support([0.0, 1.0])), 12)
    0.5
    """

    P: NDArray[np.float64]
    alpha: float = 1.0
    c: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        P = np.asarray(self.P, dtype=float)
        n = P.shape[0] if P.ndim == 2 else (P.size if P.ndim == 1 else 1)
        P = as_weight(P, "P", n, definite=True)
        alpha = positive(self.alpha, "alpha")
        c = np.zeros(n) if self.c is None else as_vector(self.c, "c")
        if c.shape[0] != n:
            raise ValueError(f"dimension mismatch in Ellipsoid: P is {n}x{n}, center c has "
                             f"dimension {c.shape[0]}")
        P.setflags(write=False)  # as_weight returned a fresh (symmetrized) array
        c = owned(c, self.c)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "c", c)
        # α P⁻¹ is the "shape" matrix of the support function; factor it once.
        Q = alpha * np.linalg.inv(P)
        Q = 0.5 * (Q + Q.T)
        Q.setflags(write=False)
        object.__setattr__(self, "_Q", Q)

    @property
    def dim(self) -> int:
        """Dimension of the ambient space."""
        return int(self.P.shape[0])

    @property
    def shape_matrix(self) -> NDArray[np.float64]:
        """``α P⁻¹``: the ellipsoid is ``{c + L u : ||u|| <= 1}`` with ``L L' = α P⁻¹``."""
        return self._Q  # type: ignore[attr-defined]

    def is_empty(self) -> bool:
        """An ellipsoid with ``α > 0`` is never empty.

        Returns
        -------
        bool
            Always False.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Ellipsoid
        >>> Ellipsoid(np.eye(2), 1.0, np.zeros(2)).is_empty()
        False
        """
        return False

    def support(self, d: ArrayLike) -> NDArray[np.float64] | float:
        """Support function ``h(d) = d'c + sqrt(α d' P⁻¹ d)`` per row of ``d``. Exact.

        Parameters
        ----------
        d : array_like
            One direction ``(n,)`` or many as rows ``(k, n)``.

        Returns
        -------
        float or ndarray
            ``h(d)`` per direction.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Ellipsoid
        >>> E = Ellipsoid(np.diag([1.0, 4.0]), 1.0, np.zeros(2))
        >>> E.support([[1.0, 0.0], [0.0, 1.0]]).tolist()
        [1.0, 0.5]
        """
        D, single = base.directions(d, self.dim)
        quad = np.einsum("ij,jk,ik->i", D, self.shape_matrix, D)
        val = D @ self.c + np.sqrt(np.maximum(quad, 0.0))
        return float(val[0]) if single else val

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Membership of one point or many (rows): ``(x-c)'P(x-c) <= α + tol``. Exact.

        Parameters
        ----------
        points : array_like
            One point ``(n,)`` or many as rows ``(k, n)``.
        tol : float, optional
            Absolute slack on the level ``α``.

        Returns
        -------
        bool or ndarray of bool
            Membership of the point, or one flag per row.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Ellipsoid
        >>> E = Ellipsoid(np.diag([1.0, 4.0]), 1.0, np.zeros(2))
        >>> E.contains([[0.0, 0.5], [0.0, 0.6]]).tolist()
        [True, False]
        """
        X, single = base.points(points, self.dim)
        e = X - self.c
        inside = np.einsum("ij,jk,ik->i", e, self.P, e) <= self.alpha + tol
        return bool(inside[0]) if single else inside

    def interval_hull(self) -> Box:
        """The smallest box containing the ellipsoid: ``c ± sqrt(diag(α P⁻¹))``. Exact.

        Returns
        -------
        Box
            ``c ± sqrt(diag(α P⁻¹))``.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Ellipsoid
        >>> Ellipsoid(np.diag([1.0, 4.0]), 1.0, np.zeros(2)).interval_hull().ub.tolist()
        [1.0, 0.5]
        """
        r = np.sqrt(np.diag(self.shape_matrix))
        return Box(self.c - r, self.c + r)

    def vertices(self, dims: tuple[int, int] = (0, 1), n_points: int = 200
                 ) -> NDArray[np.float64]:
        """``n_points`` points on the boundary of the projection onto ``dims``.

        The projection is the ellipse with shape matrix ``(α P⁻¹)[dims, dims]`` (exact);
        the polygon through these points is an inner approximation of it.

        Parameters
        ----------
        dims : tuple of int, optional
            The two coordinates to project onto.
        n_points : int, optional
            How many boundary points.

        Returns
        -------
        ndarray
            ``(n_points, 2)`` points on the projection's boundary (an inscribed polygon).

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Ellipsoid
        >>> Ellipsoid(np.eye(2), 1.0, np.zeros(2)).vertices(n_points=8).shape
        (8, 2)
        """
        i, j = check_dims(dims, self.dim)
        S = self.shape_matrix[np.ix_([i, j], [i, j])]
        L = np.linalg.cholesky(S + 1e-300 * np.eye(2))
        t = np.linspace(0, 2 * np.pi, int(n_points), endpoint=False)
        return self.c[[i, j]] + (L @ np.vstack([np.cos(t), np.sin(t)])).T

    def __repr__(self) -> str:
        return f"Ellipsoid(dim={self.dim}, alpha={self.alpha:g})"
