"""What every set class shares: operators that read like math, argument checks, 2-D geometry.

The operators only dispatch; the mathematics lives in :mod:`.operations` so that each
operation (and its exactness statement) is written once for all pairs of set types.

The modules of this package import each other in one direction only: ``base`` ← ``box``
← ``hpolytope`` ← ``zonotope``, ``ellipsoid`` ← ``operations`` ← ``serialize``. What points
the other way — the operators here, which need :mod:`.operations`, and ``Box.to_zonotope``
/ ``Box.to_hpolytope``, which return classes defined after ``Box`` — goes through two
small registries filled at import time: :func:`set_class` (every subclass of
:class:`ConvexSet`, by name, at class definition) and :func:`operation` (the functions of
:mod:`.operations`). ``lbnmpc/sets/__init__.py`` imports every module, and Python runs it
before any of them, so both registries are complete before a set can be built.
"""

from __future__ import annotations

from collections.abc import Callable
from math import isfinite
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix, as_vector
from .html import set_html

F64 = np.dtype(np.float64)

#: The set classes by name, filled by ConvexSet.__init_subclass__.
_CLASSES: dict[str, type[ConvexSet]] = {}
#: The set-algebra functions by name, filled by the @operation decorator in .operations.
_OPERATIONS: dict[str, Callable[..., Any]] = {}


def set_class(name: str) -> type[ConvexSet]:
    """The set class called ``name`` (``"Box"``, ``"Zonotope"``, ``"HPolytope"``, ...)."""
    return _CLASSES[name]


def operation(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator registering a set-algebra function under its name for the operators."""
    _OPERATIONS[fn.__name__] = fn
    return fn


def owned(arr: NDArray[np.float64], value: Any) -> NDArray[np.float64]:
    """``arr`` (validated from the caller's ``value``) as a read-only array the set owns.

    A list, tuple or number was already converted into a fresh array; anything else (an
    ndarray, a view of one, a buffer) may share memory with the caller's array, so it is
    copied first: freezing must not make the caller's array read-only (``lb[:] = ...``
    in a loop), and a later write to it must not change the set.
    """
    if not isinstance(value, list | tuple | float | int):
        arr = arr.copy()
    arr.setflags(write=False)
    return arr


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
    if (type(value) is np.ndarray and value.dtype is F64 and value.ndim == 1
            and (n is None or value.shape[0] == n) and all_finite(value)):
        return value
    return as_vector(value, name, n)


def fast_matrix(value, name: str) -> NDArray[np.float64]:
    """:func:`lbnmpc._validate.as_matrix` (no shape check) with a fast path for a finite
    2-D float64 ndarray, which it would return unchanged; same result, same errors."""
    if (type(value) is np.ndarray and value.dtype is F64 and value.ndim == 2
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

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        _CLASSES[cls.__name__] = cls

    def __rmatmul__(self, M):
        return _OPERATIONS["linear_map"](M, self)

    def __add__(self, other):
        return _OPERATIONS["minkowski_sum"](self, other)

    def __radd__(self, other):
        return _OPERATIONS["minkowski_sum"](other, self)

    def __sub__(self, other):
        """``S - v`` translates by ``-v`` (same type); ``S - T`` is ``S ⊖ T``.

        See :func:`lbnmpc.sets.pontryagin_difference` for the type and exactness of the
        difference of two sets.
        """
        if not isinstance(other, ConvexSet):
            return _OPERATIONS["translate"](self, other, -1.0, "S - v")
        return _OPERATIONS["pontryagin_difference"](self, other)

    def __mul__(self, a):
        if not np.isscalar(a):
            return NotImplemented
        return _OPERATIONS["scale"](a, self)

    __rmul__ = __mul__

    def __neg__(self):
        return _OPERATIONS["scale"](-1.0, self)

    def is_subset(self, other, tol: float = 1e-9, method: str = "auto") -> bool:
        """Whether ``self ⊆ other``; see :func:`lbnmpc.sets.is_subset` for exactness.

        Parameters
        ----------
        other : ConvexSet
            The candidate superset.
        tol : float, optional
            Relative slack on the support comparisons.
        method : {"auto", "exact", "lp"}, optional
            How a zonotope superset is tested (see :func:`lbnmpc.sets.is_subset`).

        Returns
        -------
        bool
            Whether ``self ⊆ other``.

        Examples
        --------
        >>> from lbnmpc.sets import Box, Ellipsoid
        >>> import numpy as np
        >>> Box([-0.5, -0.5], [0.5, 0.5]).is_subset(Ellipsoid(np.eye(2), 1.0, np.zeros(2)))
        True
        """
        return _OPERATIONS["is_subset"](self, other, tol=tol, method=method)

    def _repr_html_(self) -> str:
        """Jupyter's rich display: kind, size, interval hull and (2-D) an SVG figure.

        See :func:`lbnmpc.sets.html.set_html`; ``repr`` is unchanged.
        """
        return set_html(self)

    def plot(self, ax=None, dims: tuple[int, int] = (0, 1), **kwargs):
        """Draw the 2-D projection onto ``dims`` with matplotlib.

        The polygon comes from the subclass's ``vertices(dims)`` (exact for polytopes and
        zonotopes, an inscribed polygon for ellipsoids). Keyword arguments go to
        ``matplotlib.patches.Polygon`` (defaults: translucent fill, solid edge); a flat
        projection is drawn as a segment or a point. Returns the artist.

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw (default the current axes).
        dims : tuple of int, optional
            The two coordinates to project onto.
        **kwargs
            Passed to ``matplotlib.patches.Polygon`` (or to ``plot`` for a flat projection).

        Returns
        -------
        matplotlib.artist.Artist
            The drawn patch or line.

        Examples
        --------
        >>> import matplotlib.pyplot as plt
        >>> from lbnmpc.sets import Box
        >>> fig, ax = plt.subplots()
        >>> patch = Box([0.0, 0.0], [1.0, 2.0]).plot(ax, facecolor="C0")
        >>> type(patch).__name__
        'Polygon'
        >>> plt.close(fig)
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
