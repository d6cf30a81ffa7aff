"""Polytopes in halfspace form ``{x : H x <= h}``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from .._validate import as_matrix, as_vector


@dataclass(frozen=True, eq=False)
class HPolytope:
    """The polyhedron ``{x : H x <= h}``.

    Rows of ``H`` are not normalized, so support computations and tightening are
    exact in the user's own units. Boundedness is not assumed at construction; the
    operations that need it say so and check it.
    """

    H: NDArray[np.float64]
    h: NDArray[np.float64]

    def __post_init__(self) -> None:
        H = as_matrix(self.H, "H")
        h = as_vector(self.h, "h", H.shape[0])
        if np.any(np.all(H == 0, axis=1)):
            i = int(np.flatnonzero(np.all(H == 0, axis=1))[0])
            raise ValueError(f"row {i} of H is zero; drop it (or it makes the set empty)")
        H.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    @property
    def dim(self) -> int:
        """Dimension of the ambient space."""
        return int(self.H.shape[1])

    @property
    def n_facets(self) -> int:
        """Number of halfspaces (rows of ``H``)."""
        return int(self.H.shape[0])

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Membership of one point (shape ``(n,)``) or many (shape ``(k, n)``). Exact."""
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        if p.shape[1] != self.dim:
            raise ValueError(f"points must have {self.dim} columns, got shape {p.shape}")
        inside = np.all(p @ self.H.T <= self.h + tol, axis=1)
        return bool(inside[0]) if single else inside

    def _lp(self, c: NDArray[np.float64]):
        return linprog(-c, A_ub=self.H, b_ub=self.h, bounds=[(None, None)] * self.dim,
                       method="highs")

    def support(self, directions: ArrayLike) -> NDArray[np.float64] | float:
        """Support function ``max_{H x <= h} d'x``, one LP per direction (exact).

        Returns ``+inf`` in directions of unboundedness and ``-inf`` for an empty set.
        """
        d = np.asarray(directions, dtype=float)
        single = d.ndim == 1
        d = np.atleast_2d(d)
        if d.shape[1] != self.dim:
            raise ValueError(f"directions must have {self.dim} columns, got shape {d.shape}")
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
        """Whether no point satisfies ``H x <= h`` (one LP, exact up to LP tolerance)."""
        res = linprog(np.zeros(self.dim), A_ub=self.H, b_ub=self.h,
                      bounds=[(None, None)] * self.dim, method="highs")
        return res.status == 2

    def is_bounded(self) -> bool:
        """Whether the set is bounded (support finite along ± every axis)."""
        eye = np.eye(self.dim)
        return bool(np.all(np.isfinite(self.support(np.vstack([eye, -eye])))))

    def interval_hull(self):
        """The smallest box containing the set (2 n LPs, exact). Requires boundedness."""
        from .box import Box

        eye = np.eye(self.dim)
        s = self.support(np.vstack([eye, -eye]))
        if not np.all(np.isfinite(s)):
            raise ValueError("interval_hull needs a bounded, non-empty HPolytope")
        return Box(-s[self.dim:], s[: self.dim])

    def to_hpolytope(self) -> HPolytope:
        """The polytope itself."""
        return self

    def __repr__(self) -> str:
        return f"HPolytope(dim={self.dim}, facets={self.n_facets})"


def as_set(value, name: str, dim: int):
    """Normalize a constraint set given by the user.

    Accepts a :class:`Box`, an :class:`HPolytope` or a ``(lower, upper)`` pair (scalars
    broadcast to ``dim``); the pair becomes a :class:`Box`. Raises with ``name`` in the
    message on a wrong type or dimension.
    """
    from .box import Box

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
    """Like :func:`as_set` but always returns the H-form (exact conversion)."""
    return as_set(value, name, dim).to_hpolytope()
