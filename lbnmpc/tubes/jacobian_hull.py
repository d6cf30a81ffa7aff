"""The Jacobian hull of a plant over a region: certified, by interval arithmetic.

Each entry of ``∂f/∂x`` and ``∂f/∂u`` (nominal model) is enclosed over sub-boxes of the
region by outward-rounded interval arithmetic (:mod:`lbnmpc.tubes.interval`):
**certified**. The hull's vertices are the extreme points of the union of the sub-boxes'
entrywise boxes (Qhull; up to :data:`CELL_COVER_MAX_ENTRIES` varying entries), or the
corners of the one entrywise box (``2^m``): a superset of every Jacobian in the region
either way, so a convex condition met at the vertices holds at every Jacobian. Used by
the contraction tube (:mod:`lbnmpc.tubes.contraction`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..plant import Plant
from ..sets import Box
from .interval import interval_eval

#: Most varying Jacobian entries for which the hull is the convex hull of the sub-boxes'
#: union (Qhull in that dimension); beyond, the corners of the entrywise box.
CELL_COVER_MAX_ENTRIES = 5
#: Most hull vertices accepted (2^m for m varying entries).
MAX_VERTICES = 1024


class ContractionInfeasibleError(ValueError):
    """No ρ of the grid admits a contraction metric over the region (the message names
    the knobs: the region, ρ, the uncertain directions)."""

@dataclass(frozen=True, eq=False)
class JacobianHull:
    """Vertices of an enclosure of the plant's Jacobians over a region.

    Attributes
    ----------
    A, B : ndarray, shapes (V, nx, nx), (V, nx, nu)
        The vertices (corners of the entrywise interval box of ``∂f/∂x``, ``∂f/∂u``).
    A_lo, A_hi, B_lo, B_hi : ndarray
        The certified entrywise enclosures.
    varying : int
        Entries whose enclosure is not a point (``V = 2^varying`` for the box's corners).
    label : str
        How it is established.
    form : {"vertices", "interval"}
        ``"vertices"``: A and B hold the vertices; ``"interval"``: none are enumerated
        (too many), the hull is the entrywise box itself and the contraction LMI is the
        S-procedure over it (:mod:`lbnmpc.tubes.contraction_lmi`).
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    A_lo: NDArray[np.float64]
    A_hi: NDArray[np.float64]
    B_lo: NDArray[np.float64]
    B_hi: NDArray[np.float64]
    varying: int
    label: str
    form: str = "vertices"

    @property
    def n_vertices(self) -> int:
        """Number of vertices (0 for the interval form)."""
        return int(self.A.shape[0])


def jacobian_cells(fn: ca.Function, lb: NDArray[np.float64], ub: NDArray[np.float64],
                   nx: int, *, splits: int = 8) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Certified enclosures of ``vec(∂fn/∂(x, u))`` (column-major) on sub-boxes of
    ``[lb, ub]``: ``splits`` sub-intervals along every coordinate the Jacobian depends on
    (at most 4096 sub-boxes), each by outward-rounded interval arithmetic.

    Parameters
    ----------
    fn : casadi.Function
        ``fn(x, u)`` returning one column (the dynamics, a path constraint's ``g``).
    lb, ub : ndarray, shape (nx + nu,)
        The box.
    nx : int
        State dimension (the rest of the box is u).
    splits : int
        Sub-intervals per coordinate.

    Returns
    -------
    (ndarray, ndarray)
        Lower and upper ends, shape ``(m · (nx + nu), cells)`` for an output of m rows.
    """
    nv = lb.size
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nv - nx)
    v = ca.vertcat(x, u)
    f = fn(x, u)
    J = ca.vertcat(ca.vec(ca.densify(ca.jacobian(f, x))), ca.vec(ca.densify(ca.jacobian(f, u))))
    dep = np.array([ca.depends_on(J, v[i]) for i in range(nv)], bool)
    n_dep = int(dep.sum())
    per = np.ones(nv, int)
    if n_dep:
        per[dep] = max(1, min(int(splits), int(np.floor(4096 ** (1.0 / n_dep) + 1e-9))))
    edges = [np.linspace(lb[i], ub[i], per[i] + 1) for i in range(nv)]
    # itertools, not meshgrid: numpy arrays have at most 32 axes (a chain has nx + nu 36).
    idx = np.array(list(itertools.product(*[range(p) for p in per])), int).reshape(-1, nv)
    blo = np.array([[edges[i][k[i]] for i in range(nv)] for k in idx]).T
    bhi = np.array([[edges[i][k[i] + 1] for i in range(nv)] for k in idx]).T
    (clo, chi), = interval_eval(ca.Function("J", [x, u], [J]), [blo[:nx], blo[nx:]],
                                [bhi[:nx], bhi[nx:]])
    return clo, chi


def jacobian_hull(plant: Plant, X: Box, U: Box, *, splits: int = 8,
                  max_vertices: int = MAX_VERTICES, cover: str = "cells",
                  interval: bool = False) -> JacobianHull:
    """Certified enclosure of ``∂f/∂x``, ``∂f/∂u`` (nominal model) over ``X × U``, and its
    vertices.

    Parameters
    ----------
    plant : Plant
    X, U : Box
        The region of states and inputs.
    splits : int
        Sub-intervals per coordinate the Jacobian depends on (at most 4096 sub-boxes).
    max_vertices : int
        Refuse hulls with more vertices.
    cover : {"cells", "box"}
        ``"cells"`` (default): the convex hull of the union of the sub-boxes' entrywise
        boxes (its extreme points by Qhull; tighter where the entries vary together, as
        functions of a few states: a subset of the box), falling back to ``"box"`` when
        Qhull fails or it has more than ``max_vertices``; ``"box"``: the corners of the
        one entrywise box (``2^m``).
    interval : bool
        With more than ``max_vertices`` vertices return the entrywise box in the
        interval form (:func:`interval_hull`) instead of raising.

    Returns
    -------
    JacobianHull

    Raises
    ------
    ContractionInfeasibleError
        When the hull has more than ``max_vertices`` vertices.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.sets import Box
    >>> p = pendulum()
    >>> hull = jacobian_hull(p, Box(np.array([-2.5, -3.0]), np.array([2.5, 3.0])), p.U)
    >>> hull.n_vertices, hull.label.startswith("certified")
    (2, True)
    """
    nx, nu = plant.nx, plant.nu
    clo, chi = jacobian_cells(plant.f_nominal, np.concatenate([X.lb, U.lb]),
                              np.concatenate([X.ub, U.ub]), nx, splits=splits)
    jlo, jhi = clo.min(axis=1), chi.max(axis=1)
    if not (np.all(np.isfinite(jlo)) and np.all(np.isfinite(jhi))):
        raise ContractionInfeasibleError("the Jacobian is unbounded over the region "
                                         "(a division by a range containing 0?)")
    # vec([∂f/∂x, ∂f/∂u]) column-major: the entries of A, then those of B
    na = nx * nx
    A_lo, A_hi = jlo[:na].reshape(nx, nx, order="F"), jhi[:na].reshape(nx, nx, order="F")
    B_lo, B_hi = jlo[na:].reshape(nx, nu, order="F"), jhi[na:].reshape(nx, nu, order="F")
    cells = clo.shape[1]
    n_var = int(np.count_nonzero(jhi > jlo))
    if 2 ** n_var > max_vertices and n_var > CELL_COVER_MAX_ENTRIES and not interval:
        raise ContractionInfeasibleError(
            f"the Jacobian hull has 2^{n_var} vertices (more than {max_vertices}): "
            f"{n_var} entries vary over the region; shrink the region or raise "
            f"max_vertices")
    if cover == "cells" and cells > 1:
        hull = _cell_cover(clo, chi, A_lo, A_hi, B_lo, B_hi, max_vertices,
                           f"certified (interval enclosure of each entry on {cells} "
                           f"sub-boxes; the convex hull of their union, {{n}} vertices)")
        if hull is not None:
            return hull
    if interval and 2 ** n_var > max_vertices:
        return interval_hull(A_lo, A_hi, B_lo, B_hi,
                             f"certified (interval enclosure of each entry over {cells} "
                             f"sub-boxes; the box of its {{varying}} varying entries)")
    return hull_from_bounds(A_lo, A_hi, B_lo, B_hi,
                            f"certified (interval enclosure of each entry over "
                            f"{cells} sub-boxes; 2^{{varying}} vertices)",
                            max_vertices=max_vertices)


def _cell_cover(clo, chi, A_lo, A_hi, B_lo, B_hi, max_vertices, label):
    """The extreme points of the union of the sub-boxes' Jacobian boxes (their convex
    hull contains every Jacobian of the region, since each lies in its sub-box's box).
    None when Qhull cannot (a degenerate cloud) or the cover has too many vertices: the
    caller falls back to the entrywise box."""
    from scipy.spatial import ConvexHull, QhullError

    nx, nu = A_lo.shape[0], B_lo.shape[1]
    na = nx * nx
    var = np.flatnonzero(chi.max(axis=1) > clo.min(axis=1))
    m = var.size
    # Qhull's cost grows steeply with the dimension: the cover is for a few varying
    # entries (the CSTR's 4), the box beyond.
    if m == 0 or m > CELL_COVER_MAX_ENTRIES or 2 ** m * clo.shape[1] > 2 ** 16:
        return None
    corners = np.array(list(itertools.product((0, 1), repeat=m)), bool)
    lo_c, hi_c = clo[var].T, chi[var].T                  # (cells, m)
    pts = np.where(corners[None, :, :], hi_c[:, None, :], lo_c[:, None, :]).reshape(-1, m)
    pts = np.unique(pts, axis=0)
    if m == 1:
        keep = pts[[int(np.argmin(pts[:, 0])), int(np.argmax(pts[:, 0]))]]
    else:
        try:
            keep = pts[ConvexHull(pts).vertices]
        except (QhullError, ValueError):
            return None
    if keep.shape[0] > max_vertices:
        return None
    base = 0.5 * (np.concatenate([A_lo.ravel(order="F"), B_lo.ravel(order="F")])
                  + np.concatenate([A_hi.ravel(order="F"), B_hi.ravel(order="F")]))
    As, Bs = [], []
    for point in keep:
        e = base.copy()
        e[var] = point
        As.append(e[:na].reshape(nx, nx, order="F"))
        Bs.append(e[na:].reshape(nx, nu, order="F"))
    return JacobianHull(np.array(As), np.array(Bs), A_lo, A_hi, B_lo, B_hi, int(m),
                        label.replace("{n}", str(keep.shape[0])))


def hull_from_bounds(A_lo: NDArray[np.float64], A_hi: NDArray[np.float64],
                     B_lo: NDArray[np.float64], B_hi: NDArray[np.float64], label: str, *,
                     max_vertices: int = MAX_VERTICES) -> JacobianHull:
    """The :class:`JacobianHull` of entrywise bounds: its vertices are the corners of the
    interval box of the entries that vary (the others at their value).

    Parameters
    ----------
    A_lo, A_hi : ndarray, shape (nx, nx)
    B_lo, B_hi : ndarray, shape (nx, nu)
    label : str
        How the bounds are established; ``{varying}`` is replaced by the number of
        varying entries.
    max_vertices : int
        Refuse hulls with more vertices.

    Returns
    -------
    JacobianHull

    Raises
    ------
    ContractionInfeasibleError
        When the hull has more than ``max_vertices`` vertices.

    Examples
    --------
    >>> import numpy as np
    >>> h = hull_from_bounds(np.array([[0.9]]), np.array([[1.1]]), np.array([[1.0]]),
    ...                      np.array([[1.0]]), "given")
    >>> h.n_vertices, h.A[:, 0, 0].tolist()
    (2, [0.9, 1.1])
    """
    nx, nu = A_lo.shape[0], B_lo.shape[1]
    na = nx * nx
    jlo = np.concatenate([A_lo.ravel(order="F"), B_lo.ravel(order="F")])
    jhi = np.concatenate([A_hi.ravel(order="F"), B_hi.ravel(order="F")])
    var = np.flatnonzero(jhi > jlo)
    if 2 ** var.size > max_vertices:
        raise ContractionInfeasibleError(
            f"the Jacobian hull has 2^{var.size} vertices (more than {max_vertices}): "
            f"{var.size} entries vary over the region; shrink the region or raise "
            f"max_vertices")
    mid = 0.5 * (jlo + jhi)
    As, Bs = [], []
    for corner in itertools.product((0, 1), repeat=var.size):
        e = mid.copy()
        e[var] = np.where(np.array(corner, bool), jhi[var], jlo[var])
        As.append(e[:na].reshape(nx, nx, order="F"))
        Bs.append(e[na:].reshape(nx, nu, order="F"))
    return JacobianHull(np.array(As), np.array(Bs), A_lo, A_hi, B_lo, B_hi, int(var.size),
                        label.replace("{varying}", str(var.size)))


def interval_hull(A_lo: NDArray[np.float64], A_hi: NDArray[np.float64],
                  B_lo: NDArray[np.float64], B_hi: NDArray[np.float64],
                  label: str) -> JacobianHull:
    """The :class:`JacobianHull` of entrywise bounds in the interval form: no vertices
    enumerated (any number of varying entries); the contraction LMI over it is the
    S-procedure of :mod:`lbnmpc.tubes.contraction_lmi`.

    Parameters
    ----------
    A_lo, A_hi : ndarray, shape (nx, nx)
    B_lo, B_hi : ndarray, shape (nx, nu)
    label : str
        How the bounds are established; ``{varying}`` is replaced by the number of
        varying entries.

    Returns
    -------
    JacobianHull

    Examples
    --------
    >>> import numpy as np
    >>> h = interval_hull(np.array([[0.9]]), np.array([[1.1]]), np.ones((1, 1)),
    ...                   np.ones((1, 1)), "given")
    >>> h.form, h.n_vertices, h.varying
    ('interval', 0, 1)
    """
    nx, nu = A_lo.shape[0], B_lo.shape[1]
    n_var = int(np.count_nonzero(A_hi > A_lo) + np.count_nonzero(B_hi > B_lo))
    return JacobianHull(np.zeros((0, nx, nx)), np.zeros((0, nx, nu)), A_lo, A_hi, B_lo,
                        B_hi, n_var, label.replace("{varying}", str(n_var)), "interval")
