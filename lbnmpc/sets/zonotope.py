"""Zonotopes ``{c + G ξ : ||ξ||_∞ <= 1}``: the representation the tubes live in.

Linear maps and Minkowski sums are exact and cost a matrix product / a concatenation,
which is why ``C_k = ⊕_{j<k} A_K^j W`` is computed with zonotopes and only turned into
halfspace offsets (support values) at the end.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from math import comb

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from .._validate import as_matrix, as_vector
from . import base
from .base import ConvexSet, check_dims, hull_2d, owned
from .box import Box
from .hpolytope import HPolytope

#: Facet enumeration (``to_hpolytope``) is attempted only up to this many generator
#: subsets; beyond it, reduce the zonotope first.
MAX_FACET_COMBINATIONS = 20000
#: Up to this many generator subsets, membership and containment tests use the exact
#: halfspace form (facet enumeration); beyond it, LPs.
EXACT_FACET_LIMIT = 2000


def _n_subsets(m: int, r: int) -> int:
    """Generator subsets facet enumeration visits: ``C(m, r-1)`` (1 when ``r < 2``)."""
    return comb(m, r - 1) if r >= 2 else 1


@dataclass(frozen=True, eq=False)
class Zonotope(ConvexSet):
    """The zonotope ``{c + G ξ : ξ ∈ [-1, 1]^m}``.

    Parameters
    ----------
    c : array_like, shape (n,)
        Center.
    G : array_like, shape (n, m)
        Generators as columns; ``m`` may be 0 (the single point ``c``). A 1-D ``G`` of
        length ``n`` is read as one generator.

    Notes
    -----
    Never empty. ``support``, ``interval_hull``, linear maps and Minkowski sums are
    exact closed forms; ``contains`` and facet enumeration are exact but cost more
    (see their docstrings).

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Zonotope
    >>> Z = Zonotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
    >>> float(Z.support([1.0, 0.0])), Z.interval_hull().ub.tolist()
    (1.5, [1.5, 1.0])
    >>> (np.eye(2) * 2 @ Z).G.tolist()              # a linear map, exact
    [[2.0, 1.0], [0.0, 2.0]]
    """

    c: NDArray[np.float64]
    G: NDArray[np.float64]

    def __post_init__(self) -> None:
        c = as_vector(self.c, "c")
        G0 = self.G
        G = np.asarray(G0, dtype=float)
        if G.size == 0:
            G = np.zeros((c.shape[0], 0))
        if G.ndim == 1:
            G = G.reshape(-1, 1)
        G = as_matrix(G, "G")
        if G.shape[0] != c.shape[0]:
            raise ValueError(f"dimension mismatch in Zonotope: center c has dimension "
                             f"{c.shape[0]}, generators G have {G.shape[0]} rows")
        c, G = owned(c, self.c), owned(G, G0)
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "G", G)

    @classmethod
    def _trusted(cls, c: NDArray[np.float64], G: NDArray[np.float64]) -> Zonotope:
        # Internal constructor for arrays we produced ourselves: the tube and mRPI loops
        # build thousands of zonotopes, and re-validating finite products is pure overhead.
        z = object.__new__(cls)
        c = np.ascontiguousarray(c, dtype=float)
        G = np.asarray(G, dtype=float)
        c.setflags(write=False)
        G.setflags(write=False)
        object.__setattr__(z, "c", c)
        object.__setattr__(z, "G", G)
        return z

    @classmethod
    def _wrap(cls, c: NDArray[np.float64], G: NDArray[np.float64]) -> Zonotope:
        # Leanest internal constructor: c and G are already read-only float64 arrays of
        # matching shapes (the views reachable_tube hands out).
        z = object.__new__(cls)
        object.__setattr__(z, "c", c)
        object.__setattr__(z, "G", G)
        return z

    @classmethod
    def point(cls, c: ArrayLike) -> Zonotope:
        """The single point ``{c}`` (no generators).

        Parameters
        ----------
        c : array_like
            The point.

        Returns
        -------
        Zonotope
            ``{c}``, with an ``(n, 0)`` generator matrix.

        Examples
        --------
        >>> from lbnmpc.sets import Zonotope
        >>> Zonotope.point([1.0, 2.0]).G.shape
        (2, 0)
        """
        c = as_vector(c, "c")
        return cls(c, np.zeros((c.shape[0], 0)))

    # ------------------------------------------------------------------ basic queries
    @property
    def dim(self) -> int:
        """Dimension of the ambient space."""
        return int(self.c.shape[0])

    @property
    def n_generators(self) -> int:
        """Number of generators ``m``."""
        return int(self.G.shape[1])

    @property
    def order(self) -> float:
        """Order ``m / n`` (generators per dimension)."""
        return self.n_generators / self.dim

    def is_empty(self) -> bool:
        """A zonotope is never empty (it contains its center).

        Returns
        -------
        bool
            Always False.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Zonotope
        >>> Zonotope.point([0.0]).is_empty()
        False
        """
        return False

    def support(self, d: ArrayLike) -> NDArray[np.float64] | float:
        """Support function ``h(d) = d'c + ||G' d||_1``, one value per row of ``d``. Exact.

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
        >>> from lbnmpc.sets import Zonotope
        >>> Z = Zonotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
        >>> Z.support([[1.0, 0.0], [1.0, 1.0]]).tolist()
        [1.5, 2.5]
        """
        D, single = base.directions(d, self.dim)
        val = D @ self.c + np.abs(D @ self.G).sum(axis=1)
        return float(val[0]) if single else val

    def interval_hull(self) -> Box:
        """The smallest box containing the zonotope: ``c ± Σ_j |g_j|``. Exact.

        Returns
        -------
        Box
            ``c ± Σ_j |g_j|``.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Zonotope
        >>> Zonotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]])).interval_hull().ub.tolist()
        [1.5, 1.0]
        """
        r = np.abs(self.G).sum(axis=1)
        return Box(self.c - r, self.c + r)

    def rank(self) -> int:
        """Dimension of the affine hull (rank of ``G``).

        Returns
        -------
        int
            ``rank(G)``.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Zonotope
        >>> Zonotope(np.zeros(2), np.array([[1.0, 2.0], [1.0, 2.0]])).rank()
        1
        """
        if self.n_generators == 0:
            return 0
        return int(np.linalg.matrix_rank(self.G))

    # ------------------------------------------------------------------ reduction
    def reduce(self, order: float, method: str = "girard") -> Zonotope:
        """A zonotope with at most ``order * n`` generators that contains this one.

        Always an outer approximation (support never smaller in any direction), since
        each method replaces a set of generators ``G_r`` by a parallelotope containing
        the zonotope they span.

        Parameters
        ----------
        order : float
            Target order, >= 1. ``order=1`` returns a parallelotope (``n`` generators).
        method : {"girard", "pca", "box"}
            ``"girard"`` (Girard 2005): keep the ``n (order - 1)`` generators with the
            largest ``||g||_1 - ||g||_∞`` and replace the rest by their interval hull.
            ``"pca"``: the same split, but the rest is boxed in the principal axes of
            its generators (tighter for elongated remainders). ``"box"``: the interval
            hull of the whole zonotope (as ``n`` diagonal generators).

        Returns
        -------
        Zonotope
            The reduced zonotope, a superset of this one.

        Raises
        ------
        ValueError
            If ``order < 1`` or ``method`` is unknown.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Zonotope
        >>> Z = Zonotope(np.zeros(2), np.array([[1.0, 0.5, 0.2, 0.1], [0.0, 1.0, 0.1, 0.3]]))
        >>> R = Z.reduce(1)
        >>> R.G.shape[1], bool(Z.is_subset(R))
        (2, True)
        """
        order = float(order)
        if not np.isfinite(order) or order < 1:
            raise ValueError(f"order must be >= 1, got {order}")
        n = self.dim
        nz = self.G.any(axis=0)
        G = self.G if nz.all() else self.G[:, nz]
        m = G.shape[1]
        if m <= order * n and method != "box":
            return Zonotope._trusted(self.c, G)
        if method == "girard":
            # Same split as the stable argsort below, without sorting all m scores: the
            # n_keep largest by a partition (ties at the threshold by lowest index), then
            # only those sorted. The rest is summed in place (kept columns zeroed).
            n_keep = min(int(np.floor(n * (order - 1))), m)
            aG = np.abs(G)
            score = aG.sum(axis=0) - aG.max(axis=0)
            if n_keep:
                t = score[np.argpartition(-score, n_keep - 1)[:n_keep]].min()
                above = np.flatnonzero(score > t)
                ties = np.flatnonzero(score == t)[: n_keep - above.size]
                sel = np.sort(np.concatenate([above, ties]))
                sel = sel[np.argsort(-score[sel], kind="stable")]
            else:
                sel = np.zeros(0, dtype=np.intp)
            keep = G[:, sel]
            aG[:, sel] = 0.0
            boxed = np.diag(aG.sum(axis=1))
            boxed = boxed[:, np.any(boxed != 0, axis=0)]
            return Zonotope._trusted(self.c, np.hstack([keep, boxed]))
        if method == "box":
            keep, rest = G[:, :0], G
        elif method == "pca":
            n_keep = int(np.floor(n * (order - 1)))
            score = np.abs(G).sum(axis=0) - np.abs(G).max(axis=0)
            idx = np.argsort(-score, kind="stable")
            keep, rest = G[:, idx[:n_keep]], G[:, idx[n_keep:]]
        else:
            raise ValueError(f"method must be 'girard', 'pca' or 'box', got {method!r}")
        if method == "pca" and rest.shape[1] > 0:
            U = np.linalg.svd(rest, full_matrices=True)[0]
            boxed = U @ np.diag(np.abs(U.T @ rest).sum(axis=1))
        else:
            boxed = np.diag(np.abs(rest).sum(axis=1))
        boxed = boxed[:, np.any(boxed != 0, axis=0)]
        return Zonotope._trusted(self.c, np.hstack([keep, boxed]))

    # ------------------------------------------------------------------ H-form, membership
    def n_facet_combinations(self) -> int:
        """How many generator subsets facet enumeration would visit.

        Returns
        -------
        int
            The number of generator subsets.
        """
        m = int(np.count_nonzero(np.any(self.G != 0, axis=0)))
        return _n_subsets(m, self.rank())

    def to_hpolytope(self) -> HPolytope:
        """The same set in halfspace form. Exact (facet enumeration).

        Facet normals of an ``r``-dimensional zonotope are orthogonal to ``r - 1``
        generators; every such subset is visited (``C(m, r-1)`` of them), so this is only
        for small zonotopes (raises beyond ``MAX_FACET_COMBINATIONS``; reduce first). A
        flat zonotope (``rank G < n``) also gets the equalities of its affine hull, as
        pairs of inequalities.

        Returns
        -------
        HPolytope
            The zonotope's facets.

        Raises
        ------
        ValueError
            If facet enumeration would visit too many generator subsets.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Zonotope
        >>> P = Zonotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]])).to_hpolytope()
        >>> P.H.shape, bool(P.contains([1.5, 1.0], tol=1e-9))
        ((4, 2), True)
        """
        cached = getattr(self, "_hrep", None)
        if cached is not None:
            return cached
        n = self.dim
        G = self.G[:, np.any(self.G != 0, axis=0)]
        # One SVD gives both the rank (numpy.linalg.matrix_rank's tolerance, on the full
        # G's shape; zero columns add no singular values) and the basis of the hull.
        if G.shape[1]:
            U, sv = np.linalg.svd(G, full_matrices=True)[:2]
            r = int(np.count_nonzero(sv > sv.max() * max(self.G.shape) * np.finfo(float).eps))
        else:
            U, r = np.eye(n), 0
        n_subsets = _n_subsets(G.shape[1], r)
        if n_subsets > MAX_FACET_COMBINATIONS:
            raise ValueError(
                f"to_hpolytope: {G.shape[1]} generators in dimension {n} need "
                f"{n_subsets} generator subsets (limit "
                f"{MAX_FACET_COMBINATIONS}); reduce the zonotope first (Zonotope.reduce)")
        Ur, Nn = U[:, :r], U[:, r:]
        normals: list[NDArray[np.float64]] = []
        if r == 1:
            normals.append(Ur[:, 0])
        elif r >= 2:
            Gr = Ur.T @ G
            subsets = np.array(list(combinations(range(Gr.shape[1]), r - 1)))
            blocks = Gr[:, subsets].transpose(1, 0, 2)  # (subsets, r, r-1)
            # The generalized cross product: component k is the signed minor without
            # row k, i.e. the normal to the r-1 generators of the subset.
            cof = np.empty((blocks.shape[0], r))
            for k in range(r):
                minor = np.delete(blocks, k, axis=1)
                cof[:, k] = (-1) ** k * np.linalg.det(minor)
            norms = np.linalg.norm(cof, axis=1)
            ok = norms > 1e-12 * max(1.0, float(norms.max(initial=0.0)))
            cof = cof[ok] / norms[ok, None]
            # One sign per normal line, then drop duplicates (parallel generators).
            first = np.argmax(np.abs(cof) > 1e-12, axis=1)
            cof *= np.sign(cof[np.arange(cof.shape[0]), first])[:, None]
            cof = np.unique(np.round(cof, 12), axis=0)
            normals.extend(Ur @ cof.T[:, k] for k in range(cof.shape[0]))
        rows = [np.zeros((0, n))]
        if normals:
            A = np.array(normals)
            rows.append(np.vstack([A, -A]))
        if Nn.shape[1]:
            rows.append(np.vstack([Nn.T, -Nn.T]))
        H = np.vstack(rows)
        h = H @ self.c + np.abs(H @ G).sum(axis=1)
        poly = HPolytope(H, h)
        object.__setattr__(self, "_hrep", poly)
        return poly

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Membership of one point (shape ``(n,)``) or many (rows). Exact.

        Uses the halfspace form when facet enumeration is cheap (``tol`` is then a
        Euclidean slack: normals are unit vectors), otherwise one LP per point
        (``G ξ = p - c``, ``|ξ| <= 1 + tol``).

        Parameters
        ----------
        points : array_like
            One point ``(n,)`` or many as rows ``(k, n)``.
        tol : float, optional
            Slack on the membership test.

        Returns
        -------
        bool or ndarray of bool
            Membership of the point, or one flag per row.

        Examples
        --------
        >>> import numpy as np
        >>> from lbnmpc.sets import Zonotope
        >>> Z = Zonotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
        >>> Z.contains([[1.5, 1.0], [1.5, -1.0]]).tolist()
        [True, False]
        """
        P, single = base.points(points, self.dim)
        if (getattr(self, "_hrep", None) is not None
                or self.n_facet_combinations() <= EXACT_FACET_LIMIT):
            H = self.to_hpolytope()
            inside = np.all(P @ H.H.T <= H.h + tol + 1e-12 * np.abs(H.h).max(initial=1), axis=1)
        else:
            m = self.n_generators
            inside = np.empty(P.shape[0], dtype=bool)
            for i, p in enumerate(P):
                res = linprog(np.zeros(m), A_eq=self.G, b_eq=p - self.c,
                              bounds=[(-1 - tol, 1 + tol)] * m, method="highs")
                inside[i] = res.status == 0
        return bool(inside[0]) if single else inside

    # ------------------------------------------------------------------ 2-D projection
    def vertices(self, dims: tuple[int, int] = (0, 1)) -> NDArray[np.float64]:
        """Vertices of the projection onto ``dims``, counter-clockwise. Exact.

        The projection is a 2-D zonotope: orient the projected generators into the upper
        half-plane, sort them by angle and walk ``c - Σg``, adding ``2 g`` in that order,
        then subtracting it.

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
        >>> from lbnmpc.sets import Zonotope
        >>> Zonotope(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]])).vertices().tolist()
        [[-1.5, -1.0], [0.5, -1.0], [1.5, 1.0], [-0.5, 1.0]]
        """
        i, j = check_dims(dims, self.dim)
        c = self.c[[i, j]]
        g = self.G[[i, j], :]
        g = g[:, np.any(g != 0, axis=0)]
        if g.shape[1] == 0:
            return c.reshape(1, 2)
        flip = (g[1] < 0) | ((g[1] == 0) & (g[0] < 0))
        g = np.where(flip, -g, g)
        g = g[:, np.argsort(np.arctan2(g[1], g[0]), kind="stable")]
        start = c - g.sum(axis=1)
        steps = np.hstack([2 * g, -2 * g])
        walk = start + np.cumsum(steps, axis=1).T
        return hull_2d(np.vstack([start, walk]))

    def __repr__(self) -> str:
        return f"Zonotope(dim={self.dim}, generators={self.n_generators})"
