"""Hypothesis strategies of points of a set: inside, on the boundary, at the vertices.

For property tests of your own geometry — a tightened set, a terminal set, a tube
section — against the sets of :mod:`lbnmpc.sets`::

    from hypothesis import given
    from lbnmpc.testing.strategies import points_in

    @given(points_in(d.X_tight[3]))
    def test_tightened_points_are_in_X(x):
        assert d.plant.X.contains(x)

hypothesis is imported when a strategy is built, not with this module (it is in the
``test`` extra, not a dependency of lbnmpc): without it, building one raises an
ImportError that says ``pip install hypothesis``.

Every strategy draws a direction or coefficients with hypothesis and maps them to the set
with its exact geometry, so shrinking works on the coefficients:

* :func:`points_in` — ``c + G ξ`` (zonotope, ``ξ ∈ [−1, 1]^m``), a point of the box,
  ``c + sqrt(α) L y`` with ``|y| <= 1`` (ellipsoid), a convex combination of vertices
  (polytope);
* :func:`boundary_points` — ``x0 + v / γ(v)`` on the ray from an inner point ``x0`` in a
  direction ``v`` of the set's span, ``γ`` the set's gauge about ``x0`` (closed form for a
  box, an ellipsoid and a polytope; one LP for a zonotope);
* :func:`vertices_of` — the maximizer of a generic linear function (a box or zonotope:
  ``c + G sign(G' d)``), or one of the vertices of a polytope.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from ..sets import Box, Ellipsoid, HPolytope, Zonotope

#: Largest |coordinate| hypothesis draws for a direction (directions are scaled anyway).
_UNIT = 1.0


def _hypothesis():
    try:
        from hypothesis import assume
        from hypothesis import strategies as st
    except ImportError as exc:  # pragma: no cover - the test extra has it
        raise ImportError("lbnmpc.testing.strategies needs hypothesis: pip install "
                          "hypothesis (or pip install 'lbnmpc[test]')") from exc
    return st, assume


def _check_set(S: Any) -> None:
    if not isinstance(S, Box | Zonotope | HPolytope | Ellipsoid):
        raise TypeError(f"a strategy needs a Box, Zonotope, HPolytope or Ellipsoid of "
                        f"lbnmpc.sets, got {type(S).__name__}")


def _unit_vectors(st, n: int):
    return st.lists(st.floats(-_UNIT, _UNIT, allow_nan=False), min_size=n, max_size=n).map(
        lambda v: np.asarray(v, float))


def _polytope_vertices(S: HPolytope) -> NDArray[np.float64]:
    if S.is_empty():
        raise ValueError("the polytope is empty: it has no points to draw")
    S.require_bounded("a strategy")
    return S.vertices_nd()


def points_in(S: Box | Zonotope | HPolytope | Ellipsoid):
    """A strategy of points of ``S`` (shape ``(n,)`` arrays).

    Parameters
    ----------
    S : Box, Zonotope, HPolytope or Ellipsoid
        A polytope must be bounded, non-empty and full-dimensional (its vertices are
        enumerated once).

    Returns
    -------
    hypothesis.strategies.SearchStrategy

    Raises
    ------
    TypeError
        When ``S`` is not one of these sets.
    ImportError
        Without hypothesis.

    Examples
    --------
    >>> from hypothesis import given, settings
    >>> from lbnmpc.sets import Box
    >>> S = Box([-1, 0], [1, 2])
    >>> @settings(max_examples=20)
    ... @given(points_in(S))
    ... def inside(x):
    ...     assert S.contains(x)
    >>> inside()
    """
    st, _ = _hypothesis()
    _check_set(S)
    if isinstance(S, Box):
        return st.tuples(*(st.floats(float(lo), float(hi), allow_nan=False)
                           for lo, hi in zip(S.lb, S.ub, strict=True))).map(
            lambda v: np.clip(np.asarray(v, float), S.lb, S.ub))
    if isinstance(S, Zonotope):
        m = S.n_generators
        return _unit_vectors(st, m).map(lambda xi: S.c + S.G @ xi)
    if isinstance(S, Ellipsoid):
        L = np.linalg.cholesky(np.linalg.inv(S.P / S.alpha))

        def ball(y: NDArray[np.float64]) -> NDArray[np.float64]:
            r = np.linalg.norm(y)
            return S.c + L @ (y / r if r > 1 else y)

        return _unit_vectors(st, S.dim).map(ball)
    V = _polytope_vertices(S)
    return st.lists(st.floats(0.0, 1.0, allow_nan=False), min_size=len(V),
                    max_size=len(V)).map(lambda t: _convex(V, np.asarray(t, float)))


def _convex(V: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    s = t.sum()
    lam = t / s if s > 0 else np.full(len(t), 1.0 / len(t))
    return lam @ V


def _center(S) -> NDArray[np.float64]:
    if isinstance(S, Box):
        return S.center
    if isinstance(S, Zonotope | Ellipsoid):
        return S.c
    return S.chebyshev_center()[0]


def _span(S) -> NDArray[np.float64]:
    """Columns spanning the directions the set extends in (a flat box or zonotope has
    fewer than n)."""
    if isinstance(S, Box):
        return np.eye(S.dim)[:, S.ub > S.lb]
    if isinstance(S, Zonotope):
        return S.G
    return np.eye(S.dim)


def gauge(S, v: NDArray[np.float64], x0: NDArray[np.float64]) -> float:
    """The gauge of ``S`` about ``x0`` in direction ``v``: the smallest ``γ > 0`` with
    ``x0 + v / γ ∈ S`` (so ``x0 + v / γ`` is on the boundary); ``inf`` when ``v`` leaves
    the set's span at once.

    Parameters
    ----------
    S : Box, Zonotope, HPolytope or Ellipsoid
    v : ndarray, shape (n,)
    x0 : ndarray, shape (n,)
        A point of the relative interior (the centre; a polytope's Chebyshev centre).

    Returns
    -------
    float

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> gauge(Box([-2, -1], [2, 1]), np.array([1.0, 1.0]), np.zeros(2))
    1.0
    """
    v = np.asarray(v, float)
    if isinstance(S, Box):
        r = S.ub - S.lb
        flat = r <= 0
        if np.any(np.abs(v[flat]) > 0):
            return float("inf")
        up = np.where(v > 0, v / np.where(flat, 1.0, S.ub - x0), 0.0)
        down = np.where(v < 0, -v / np.where(flat, 1.0, x0 - S.lb), 0.0)
        return float(np.max(np.concatenate([up, down])))
    if isinstance(S, Ellipsoid):
        z = v
        return float(np.sqrt(z @ S.P @ z / S.alpha))
    if isinstance(S, HPolytope):
        room = S.h - S.H @ x0
        return float(np.max((S.H @ v) / room))
    m = S.n_generators  # zonotope: min s with G ξ = v, |ξ| <= s (one LP)
    cost = np.r_[np.zeros(m), 1.0]
    A_ub = np.block([[np.eye(m), -np.ones((m, 1))], [-np.eye(m), -np.ones((m, 1))]])
    res = linprog(cost, A_ub=A_ub, b_ub=np.zeros(2 * m),
                  A_eq=np.hstack([S.G, np.zeros((S.dim, 1))]), b_eq=v,
                  bounds=[(None, None)] * m + [(0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else float("inf")


def boundary_points(S: Box | Zonotope | HPolytope | Ellipsoid):
    """A strategy of points on the (relative) boundary of ``S``.

    Each point is ``x0 + v / γ(v)``: the ray from the inner point ``x0`` in a drawn
    direction ``v`` of the set's span, cut at the set's gauge :func:`gauge`. Scaled about
    ``x0`` by ``1 + ε`` it leaves the set, by ``1 − ε`` it stays inside.

    Parameters
    ----------
    S : Box, Zonotope, HPolytope or Ellipsoid
        Not a single point; a polytope bounded and with an interior.

    Returns
    -------
    hypothesis.strategies.SearchStrategy

    Raises
    ------
    TypeError
        When ``S`` is not one of these sets.
    ValueError
        When ``S`` is a single point (it has no boundary to draw from).

    Examples
    --------
    >>> from hypothesis import given, settings
    >>> from lbnmpc.sets import Ellipsoid
    >>> import numpy as np
    >>> E = Ellipsoid(np.diag([1.0, 4.0]), 1.0)
    >>> @settings(max_examples=20)
    ... @given(boundary_points(E))
    ... def on_boundary(x):
    ...     assert abs(x @ E.P @ x - 1.0) < 1e-9
    >>> on_boundary()
    """
    st, assume = _hypothesis()
    _check_set(S)
    B = _span(S)
    if B.shape[1] == 0 or not np.any(B):
        raise ValueError("the set is a single point: it has no boundary to draw from")
    if isinstance(S, HPolytope):
        S.require_bounded("boundary_points")
    x0 = _center(S)

    def on_ray(y: NDArray[np.float64]) -> NDArray[np.float64]:
        v = B @ y
        assume(np.linalg.norm(v) > 1e-6 * max(1.0, float(np.abs(B).max())))
        g = gauge(S, v, x0)
        assume(np.isfinite(g) and g > 0)
        return x0 + v / g

    return _unit_vectors(st, B.shape[1]).map(on_ray)


def vertices_of(S: Box | Zonotope | HPolytope):
    """A strategy of vertices of ``S``.

    A box or a zonotope: ``c + G sign(G' d)``, the maximizer of ``d' x`` for a drawn
    direction ``d`` with no zero in ``G' d`` (then it is unique: a vertex). A polytope:
    one of its vertices (enumerated once, exact up to floating point).

    Parameters
    ----------
    S : Box, Zonotope or HPolytope

    Returns
    -------
    hypothesis.strategies.SearchStrategy

    Raises
    ------
    TypeError
        For an Ellipsoid (every boundary point is extreme: use :func:`boundary_points`)
        or anything else.

    Examples
    --------
    >>> from hypothesis import given, settings
    >>> from lbnmpc.sets import Box
    >>> import numpy as np
    >>> S = Box([-1, 0], [1, 2])
    >>> @settings(max_examples=10)
    ... @given(vertices_of(S))
    ... def corner(x):
    ...     assert np.all((x == S.lb) | (x == S.ub))
    >>> corner()
    """
    st, assume = _hypothesis()
    if isinstance(S, Ellipsoid):
        raise TypeError("an ellipsoid has no vertices (every boundary point is extreme): "
                        "use boundary_points")
    _check_set(S)
    if isinstance(S, HPolytope):
        V = _polytope_vertices(S)
        return st.sampled_from(range(len(V))).map(lambda i: V[i].copy())
    if isinstance(S, Box):
        return st.lists(st.booleans(), min_size=S.dim, max_size=S.dim).map(
            lambda up: np.where(up, S.ub, S.lb))
    G = S.G[:, np.any(S.G != 0, axis=0)]

    def argmax(dvec: NDArray[np.float64]) -> NDArray[np.float64]:
        s = G.T @ dvec
        assume(np.all(np.abs(s) > 1e-9))
        return S.c + G @ np.sign(s)

    return _unit_vectors(st, S.dim).map(argmax)


__all__ = ["boundary_points", "gauge", "points_in", "vertices_of"]
