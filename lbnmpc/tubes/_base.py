"""What every set class shares: operators that read like math, argument checks, 2-D geometry.

The operators only dispatch; the mathematics lives in :mod:`.operations` so that each
operation (and its exactness statement) is written once for all pairs of set types.
"""

from __future__ import annotations

from collections.abc import Callable
from math import isfinite

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix, as_vector

_F64 = np.dtype(np.float64)
_pontryagin_difference = None  # operations.pontryagin_difference, imported on first use


def all_finite(a: NDArray[np.float64]) -> bool:
    """Whether every entry of the float array ``a`` is finite (no floating-point flags
    raised; small arrays are checked as Python floats, which is faster)."""
    if a.size <= 64:
        return all(map(isfinite, a.ravel().tolist()))
    return bool(np.isfinite(a).all())


def fast_vector(value, name: str, n: int | None = None) -> NDArray[np.float64]:
    """:func:`lbnmpc._validate.as_vector` with a fast path for what it would return
    unchanged (a finite 1-D float64 ndarray of the right length); same result, same
    errors."""
    if (type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 1
            and (n is None or value.shape[0] == n) and all_finite(value)):
        return value
    return as_vector(value, name, n)


def fast_matrix(value, name: str) -> NDArray[np.float64]:
    """:func:`lbnmpc._validate.as_matrix` (no shape check) with a fast path for a finite
    2-D float64 ndarray, which it would return unchanged; same result, same errors."""
    if (type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 2
            and all_finite(value)):
        return value
    return as_matrix(value, name)


class ConvexSet:
    """Mixin giving the set classes ``M @ S``, ``S1 + S2``, ``P - Z``, ``a * S``.

    Setting ``__array_ufunc__ = None`` makes NumPy arrays return ``NotImplemented`` for
    ``ndarray @ S`` and ``ndarray + S``, so Python falls back to our reflected operators
    instead of NumPy trying to broadcast the set as an object array.
    """

    __array_ufunc__ = None

    def __rmatmul__(self, M):
        from .operations import linear_map

        return linear_map(M, self)

    def __add__(self, other):
        from .operations import minkowski_sum

        return minkowski_sum(self, other)

    def __radd__(self, other):
        from .operations import minkowski_sum

        return minkowski_sum(other, self)

    def __sub__(self, other):
        global _pontryagin_difference
        if _pontryagin_difference is None:
            from .operations import pontryagin_difference as _pontryagin_difference
        return _pontryagin_difference(self, other)

    def __mul__(self, a):
        from .operations import scale

        if not np.isscalar(a):
            return NotImplemented
        return scale(a, self)

    __rmul__ = __mul__

    def __neg__(self):
        from .operations import scale

        return scale(-1.0, self)

    def is_subset(self, other, tol: float = 1e-9, method: str = "auto") -> bool:
        """Whether ``self ⊆ other``; see :func:`lbnmpc.tubes.is_subset` for exactness."""
        from .operations import is_subset

        return is_subset(self, other, tol=tol, method=method)

    def _repr_html_(self) -> str:
        """Jupyter's rich display: kind, size, interval hull and (2-D) an SVG figure.

        See :func:`lbnmpc.display.set_html`; ``repr`` is unchanged.
        """
        from ..display import set_html

        return set_html(self)

    def plot(self, ax=None, dims: tuple[int, int] = (0, 1), **kwargs):
        """Draw the 2-D projection onto ``dims`` with matplotlib.

        The polygon comes from :meth:`vertices` (exact for polytopes and zonotopes, an
        inscribed polygon for ellipsoids). Keyword arguments go to
        ``matplotlib.patches.Polygon`` (defaults: translucent fill, solid edge); a flat
        projection is drawn as a segment or a point. Returns the artist.
        """
        import matplotlib.pyplot as plt
        from matplotlib.patches import Polygon

        if ax is None:
            ax = plt.gca()
        v = self.vertices(dims)  # type: ignore[attr-defined]
        label = kwargs.pop("label", None)
        if v.shape[0] >= 3:
            kwargs.setdefault("alpha", 0.35)
            kwargs.setdefault("edgecolor", "k")
            artist = Polygon(v, closed=True, label=label, **kwargs)
            ax.add_patch(artist)
            ax.update_datalim(v)
            ax.autoscale_view()
            return artist
        color = kwargs.get("facecolor", kwargs.get("color", "k"))
        (artist,) = ax.plot(v[:, 0], v[:, 1], "o-" if v.shape[0] == 1 else "-", color=color,
                            label=label)
        return artist


def _rows(a: ArrayLike, dim: int, what: str) -> tuple[NDArray[np.float64], bool]:
    """Rows of ``what`` as a 2-D array with ``dim`` columns, and whether one was given."""
    arr = np.asarray(a, dtype=float)
    single = arr.ndim == 1
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{what} must have {dim} columns (the set's dimension), "
                         f"got shape {np.shape(a)}")
    return arr, single


def directions(d: ArrayLike, dim: int) -> tuple[NDArray[np.float64], bool]:
    """Rows of directions as a 2-D array, and whether a single vector was given."""
    return _rows(d, dim, "directions")


def points(p: ArrayLike, dim: int) -> tuple[NDArray[np.float64], bool]:
    """Rows of points as a 2-D array, and whether a single point was given."""
    return _rows(p, dim, "points")


def check_dims(dims, n: int) -> tuple[int, int]:
    """Two distinct coordinate indices of an ``n``-dimensional space."""
    try:
        i, j = (int(k) for k in dims)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dims must be a pair of coordinate indices, got {dims!r}") from exc
    if not (0 <= i < n and 0 <= j < n) or i == j:
        raise ValueError(f"dims must be two distinct indices in 0..{n - 1}, got {dims!r}")
    return i, j


def same_dim(a: int, b: int, op: str, left: str = "left operand",
             right: str = "right operand") -> None:
    """Raise a ValueError naming both dimensions when they differ."""
    if a != b:
        raise ValueError(f"dimension mismatch in {op}: {left} has dimension {a}, "
                         f"{right} has dimension {b}")


def hull_2d(pts: NDArray[np.float64], tol: float = 1e-12) -> NDArray[np.float64]:
    """Convex hull of 2-D points, counter-clockwise, collinear points dropped.

    Andrew's monotone chain; unlike ``scipy.spatial.ConvexHull`` it accepts flat inputs
    and returns a segment (2 points) or a single point for them.
    """
    p = np.unique(np.round(np.asarray(pts, float), 14), axis=0)
    if p.shape[0] <= 2:
        return p
    scale = max(1.0, float(np.abs(p).max()))

    def chain(seq):
        out: list[NDArray[np.float64]] = []
        for q in seq:
            while len(out) >= 2:
                a, b = out[-2], out[-1]
                cross = (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
                if cross > tol * scale * scale:
                    break
                out.pop()
            out.append(q)
        return out

    lower = chain(p)
    upper = chain(p[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if hull.shape[0] >= 1 else p[:1]


def polygon_by_support(support_point: Callable[[NDArray[np.float64]],
                                                tuple[float, NDArray[np.float64]]],
                       max_queries: int = 2000, rtol: float = 1e-9) -> NDArray[np.float64]:
    """Exact vertices of a 2-D polytope known only through its support function.

    ``support_point(d)`` returns ``(h(d), a maximizer)``. Start from the four axis
    directions, then query the outward normal of every hull edge; a query that lands
    beyond the edge adds a vertex. For a polytope this terminates with the exact
    vertex set (each query either finds a new vertex or certifies an edge).
    """
    pts = [support_point(d)[1] for d in np.array([[1.0, 0], [0, 1.0], [-1.0, 0], [0, -1.0]])]
    certified: set[tuple[float, float, float, float]] = set()
    queries = 4
    while True:
        hull = hull_2d(np.array(pts))
        scale = max(1.0, float(np.abs(hull).max()))
        if hull.shape[0] == 1:
            return hull
        grew = False
        edges = [(hull[0], hull[1]), (hull[1], hull[0])] if hull.shape[0] == 2 else \
            [(hull[k], hull[(k + 1) % hull.shape[0]]) for k in range(hull.shape[0])]
        for a, b in edges:
            key = (*np.round(a, 12), *np.round(b, 12))
            if key in certified:
                continue
            normal = np.array([b[1] - a[1], a[0] - b[0]])
            nn = np.linalg.norm(normal)
            if nn == 0:
                continue
            normal /= nn
            val, q = support_point(normal)
            queries += 1
            if val > normal @ a + rtol * scale:
                pts.append(q)
                grew = True
            else:
                certified.add(key)
            if queries >= max_queries:
                return hull_2d(np.array(pts))
        if not grew:
            return hull
