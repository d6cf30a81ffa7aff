"""Tightening of nonlinear path constraints ``g(x, u) <= 0`` over the tube.

The true state and input of stage k lie in ``(x̄_k, ū_k) + M T_k`` with ``M = [I; K_tube]``
(the tube's sections ``T_k``). For a row ``g_i``, the mean-value theorem on the segment
from ``(x̄, ū)`` to ``(x̄ + e, ū + K_tube e)`` gives

``g_i(x̄ + e, ū + K e) − g_i(x̄, ū) = J_i(ξ) M e``,  ``J_i(ξ) ∈ [J_lo, J_hi]``,

where ``[J_lo, J_hi]`` is a certified interval enclosure of ``∂g_i/∂(x, u)`` over the box
``B = hull(X) × hull(U)`` (both ends of the segment lie in the convex constraint sets, so
ξ does). With ``J_c`` the enclosure's center and ``r`` its radius, the increment over a
set ``S = c + G [−1, 1]^q`` is at most

``β_i(S) = J_c M c + ‖J_c M G‖_1 + r · |M S|_max``   (``|M S|_max`` per coordinate),

rounded upward (certified). The tightening of stage k is cumulative over the tube's gaps
``E_j`` (where Lemma 1's candidate may deviate from the shifted plan):
``c_k = Σ_{j<k} β(E_j)``, so ``c_{k+1} = c_k + β(E_k)`` and the shifted plan meets the
rows of the stage before — recursive feasibility holds for these rows as for the linear
ones, whose support offsets are additive the same way. For the tube-MPC initial
constraint (``tube="rpi"``) every stage, stage 0 included, is tightened by ``β(E)``.

Terminal step: with the terminal controller ``κ_f``, Ω must lie where
``g(x, κ_f(x)) + c_N <= 0`` (and, for the candidate's last step,
``g + c_{N−1} <= 0`` on ``Ω ⊕ E_{N−1}``). Both are implied by linear rows,
:meth:`PathTightening.terminal_rows`: with ``b = −g(x_e, u_e) − c_k − r · D`` (``D`` the
box's largest deviation from ``(x_e, u_e)`` per coordinate),

``J_c,x (x − x_e) <= λ b``  and  ``J_c,u (u − u_e) <= (1 − λ) b``,

valid for every point of B; added to the stage-N and stage-(N−1) tightened state and
input sets the terminal design sees, they make condition (i) and Lemma 1's terminal step
cover the path constraints too, for any terminal gain. Exact for a row linear in x alone
(its Jacobian constant), conservative otherwise by the Jacobian's spread and the split λ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..plant import Plant
from ..sets import Box, HPolytope, Zonotope
from .interval import round_up
from .jacobian_hull import jacobian_cells

#: Machine epsilon; the dot products' rounding error is bounded by Higham's γ_n.
_EPS = float(np.finfo(float).eps)


class PathTighteningError(ValueError):
    """A nonlinear path constraint leaves no room at some stage: the tube's bound of g's
    increment exceeds ``−g(x_e, u_e)``. The message names the row, its room at the
    equilibrium and what the tube takes at stage N.

    Parameters
    ----------
    message : str
    row : str
    shortfall : float

    Attributes
    ----------
    row : str
        The constraint's name.
    shortfall : float
        How much room is missing.
    """

    def __init__(self, message: str, row: str, shortfall: float):
        super().__init__(message)
        self.row = row
        self.shortfall = shortfall


@dataclass(frozen=True, eq=False)
class PathTightening:
    """The tightening of a plant's path constraints ``g(x, u) <= 0`` (:func:`path_tightening`).

    Attributes
    ----------
    names : tuple of str
        The rows.
    offsets : ndarray, shape (N + 1, m)
        ``c_k``: stage k's plan must meet ``g(x̄_k, ū_k) + c_k <= 0``. Certified.
    J_lo, J_hi : ndarray, shape (m, nx + nu)
        The certified enclosure of ``∂g/∂(x, u)`` over the box B.
    box_lb, box_ub : ndarray, shape (nx + nu,)
        The box B = hull(X) × hull(U) the enclosure holds on.
    g_e : ndarray, shape (m,)
        ``g(x_e, u_e)`` (negative: the room at the equilibrium).
    constant : bool
        True for the tube-MPC initial constraint (every stage by the invariant set).
    label : str
        How the offsets were found (certified, with the number of sub-boxes).
    terminal_scale : float
        The terminal box ``v_e + s (B − v_e)`` the terminal rows hold on
        (:meth:`terminal_rows`; chosen by :func:`choose_terminal_scale`).
    """

    names: tuple[str, ...]
    offsets: NDArray[np.float64]
    J_lo: NDArray[np.float64]
    J_hi: NDArray[np.float64]
    box_lb: NDArray[np.float64]
    box_ub: NDArray[np.float64]
    g_e: NDArray[np.float64]
    constant: bool = False
    label: str = ""
    terminal_scale: float = 1.0

    @property
    def m(self) -> int:
        """The number of rows."""
        return len(self.names)

    def left_share(self) -> NDArray[np.float64]:
        """Per row, the share of the equilibrium's room ``−g(x_e, u_e)`` left at stage N.

        Returns
        -------
        ndarray, shape (m,)
            ``1 − c_N / (−g_e)``; negative when the tube takes more than there is.
        """
        return 1.0 - self.offsets[-1] / (-self.g_e)

    def terminal_rows(self, g: ca.Function, nx: int, x_e: NDArray[np.float64],
                      u_e: NDArray[np.float64], stage: int, scale: float | None = None
                      ) -> tuple[HPolytope, HPolytope]:
        """Linear state rows and input rows that together imply ``g(x, u) + c_stage <= 0``
        on the terminal box ``B_s = v_e + s (B − v_e)`` (sound, not exact); the box's own
        bounds are among the rows, so a set inside them stays where they hold.

        With ``b = −g(x_e, u_e) − c_stage − r · D`` the room left after the Jacobian's
        spread, ``J_c (v − v_e) <= b`` implies the row; it is split into a state row
        ``J_c,x (x − x_e) <= λ b`` and an input row ``J_c,u (u − u_e) <= (1 − λ) b`` with
        λ = 1 for a row of x alone, 0 for a row of u alone and ½ for a mixed one — linear
        rows the terminal design knows how to keep (condition (i) for X and U, the robust
        step, the polytope's recursion), without knowing the terminal gain.

        Parameters
        ----------
        g : casadi.Function
            The plant's ``constraints.g`` (its Jacobian is enclosed over ``B_s``).
        nx : int
            State dimension.
        x_e, u_e : ndarray
            The equilibrium.
        stage : int
            Which offset ``c_stage``.
        scale : float, optional
            ``s`` in (0, 1]; default :attr:`terminal_scale`.

        Returns
        -------
        (HPolytope, HPolytope)
            The state rows ``H x <= h`` and the input rows ``G u <= g``, each without
            rows whose normal is zero.

        Raises
        ------
        PathTighteningError
            When ``b < 0`` for a row: no state and input meet it there.
        """
        s = self.terminal_scale if scale is None else float(scale)
        Jc, b, spread, lb, ub = self._terminal_room(g, nx, x_e, u_e, stage, s)
        Hx, Hu = Jc[:, :nx], Jc[:, nx:]
        bad = np.flatnonzero(b < 0)
        if bad.size:
            i = int(bad[0])
            raise PathTighteningError(
                f"the path constraint {self.names[i]!r} cannot be kept on a terminal set at "
                f"stage {stage}: after the tube's offset {self.offsets[stage, i]:.6g} and the "
                f"Jacobian's spread over the constraint box ({spread[i]:.6g}) it lacks "
                f"{-b[i]:.6g} of its room {-self.g_e[i]:.6g} at the equilibrium (a smaller "
                f"X/U or W region, a shorter N)", self.names[i], float(-b[i]))
        has_x, has_u = np.any(Hx != 0, axis=1), np.any(Hu != 0, axis=1)
        lam = np.where(has_x & has_u, 0.5, np.where(has_x, 1.0, 0.0))
        # λ b and (1 − λ) b are exact for λ in {0, ½, 1}
        rows_x = HPolytope(Hx[has_x], (lam * b)[has_x] + Hx[has_x] @ x_e) if has_x.any() \
            else HPolytope(np.zeros((0, nx)), np.zeros(0))
        nu = Hu.shape[1]
        rows_u = HPolytope(Hu[has_u], ((1 - lam) * b)[has_u] + Hu[has_u] @ u_e) \
            if has_u.any() else HPolytope(np.zeros((0, nu)), np.zeros(0))
        if s < 1.0:  # the box B_s itself: the rows hold only inside it
            Ix, Iu = np.eye(nx), np.eye(nu)
            rows_x = HPolytope(np.vstack([rows_x.H, Ix, -Ix]),
                               np.concatenate([rows_x.h, ub[:nx], -lb[:nx]]))
            rows_u = HPolytope(np.vstack([rows_u.H, Iu, -Iu]),
                               np.concatenate([rows_u.h, ub[nx:], -lb[nx:]]))
        return rows_x, rows_u

    def _terminal_room(self, g: ca.Function, nx: int, x_e: NDArray[np.float64],
                       u_e: NDArray[np.float64], stage: int, s: float) -> tuple:
        """``(J_c, b, spread, lb, ub)`` on the terminal box of scale ``s``: the center
        Jacobian, the room ``b`` left after the offset and the spread (rounded down),
        the spread ``r · D`` (rounded up) and the box."""
        ctr = np.concatenate([x_e, u_e])
        lb, ub = self.terminal_box(ctr, s)
        J_lo, J_hi = (self.J_lo, self.J_hi) if s == 1.0 else \
            jacobian_enclosure(g, lb, ub, nx)[:2]
        Jc = 0.5 * (J_lo + J_hi)
        rad = round_up(np.maximum(J_hi - Jc, Jc - J_lo))
        D = np.maximum(np.abs(ub - ctr), np.abs(lb - ctr))
        spread = _up_sum(rad * D)
        b = -self.g_e - self.offsets[stage] - spread
        # Rounding of the sums above and of H v_e: pulled in by γ_n of their magnitudes.
        n = D.size + 2
        b = b - 2 * n * _EPS * (np.abs(self.g_e) + np.abs(self.offsets[stage]) + spread
                                + np.abs(Jc) @ np.abs(ctr))
        return Jc, b, spread, lb, ub

    def terminal_box(self, v_e: NDArray[np.float64], scale: float
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``v_e + s (B − v_e)``: the box B shrunk toward ``v_e = (x_e, u_e)``.

        Parameters
        ----------
        v_e : ndarray, shape (nx + nu,)
            ``(x_e, u_e)``.
        scale : float
            ``s`` in (0, 1].

        Returns
        -------
        (ndarray, ndarray)
            Its lower and upper ends (inside B, rounded inward).

        Raises
        ------
        ValueError
            For a scale outside (0, 1].
        """
        if not 0 < scale <= 1:
            raise ValueError(f"scale must be in (0, 1], got {scale!r}")
        if scale == 1.0:
            return self.box_lb.copy(), self.box_ub.copy()
        lb = v_e + scale * (self.box_lb - v_e)
        ub = v_e + scale * (self.box_ub - v_e)
        return np.maximum(round_up(lb), self.box_lb), np.minimum(-round_up(-ub), self.box_ub)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-compatible document (numbers in shortest round-trip repr).

        Returns
        -------
        dict
            Inverted by :func:`path_tightening_from_dict`.
        """
        return {"names": list(self.names), "offsets": self.offsets.tolist(),
                "J_lo": self.J_lo.tolist(), "J_hi": self.J_hi.tolist(),
                "box_lb": self.box_lb.tolist(), "box_ub": self.box_ub.tolist(),
                "g_e": self.g_e.tolist(), "constant": bool(self.constant),
                "label": self.label, "terminal_scale": self.terminal_scale}


def _as_zonotope(S: Any) -> Zonotope:
    """A Box (or Zonotope) as a Zonotope (exact)."""
    if isinstance(S, Zonotope):
        return S
    if isinstance(S, Box):
        r = 0.5 * (S.ub - S.lb)
        keep = r > 0
        return Zonotope(0.5 * (S.ub + S.lb), np.diag(r)[:, keep])
    raise TypeError(f"a tube gap must be a Zonotope or a Box, got {type(S).__name__}")


def _up_sum(terms: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row sums of non-negative ``terms`` rounded upward (Higham's γ_n bound)."""
    terms = np.asarray(terms, float)
    n = terms.shape[-1]
    s = terms.sum(axis=-1)
    return s + 2 * n * _EPS * s + 1e-300


def jacobian_enclosure(g: ca.Function, lb: NDArray[np.float64], ub: NDArray[np.float64],
                       nx: int, *, splits: int = 4) -> tuple[NDArray, NDArray, int]:
    """Certified ``[J_lo, J_hi]`` of ``∂g/∂(x, u)`` over the box ``[lb, ub]``: the hull of
    the sub-boxes' enclosures of :func:`~lbnmpc.tubes.jacobian_hull.jacobian_cells`.

    Parameters
    ----------
    g : casadi.Function
        ``g(x, u)``.
    lb, ub : ndarray, shape (nx + nu,)
        The box.
    nx : int
        State dimension (the rest of the box is u).
    splits : int
        Sub-intervals per coordinate.

    Returns
    -------
    J_lo, J_hi : ndarray, shape (m, nx + nu)
    cells : int
        The number of sub-boxes.

    Raises
    ------
    ValueError
        When the enclosure is unbounded (a division by a range containing 0).
    """
    nv = lb.size
    m = g.size1_out(0)
    clo, chi = jacobian_cells(g, lb, ub, nx, splits=splits)
    jlo, jhi = clo.min(axis=1), chi.max(axis=1)
    if not (np.all(np.isfinite(jlo)) and np.all(np.isfinite(jhi))):
        raise ValueError("the path constraints' Jacobian is unbounded over the constraint "
                         "box (a division by a range containing 0?): bound X and U")
    return (jlo.reshape(m, nv, order="F"), jhi.reshape(m, nv, order="F"), int(clo.shape[1]))


def increment_bound(J_lo: NDArray, J_hi: NDArray, M: NDArray, S: Any) -> NDArray[np.float64]:
    """``β(S)``: a certified upper bound of ``J M e`` over ``J ∈ [J_lo, J_hi]`` (per row)
    and ``e ∈ S`` (a Zonotope or Box), rounded upward.

    Parameters
    ----------
    J_lo, J_hi : ndarray, shape (m, nv)
    M : ndarray, shape (nv, nx)
        ``[I; K_tube]``.
    S : Zonotope or Box

    Returns
    -------
    ndarray, shape (m,)
    """
    Z = _as_zonotope(S)
    c = M @ Z.c
    G = M @ Z.G
    Jc = 0.5 * (J_lo + J_hi)
    rad = round_up(np.maximum(J_hi - Jc, Jc - J_lo))
    span = np.abs(c) + np.abs(G).sum(axis=1)
    span = span + 2 * (G.shape[1] + M.shape[1] + 1) * _EPS * span  # rounding of M, sums
    lin = Jc @ c + np.abs(Jc @ G).sum(axis=1)
    mag = np.abs(Jc) @ span
    return lin + _up_sum(rad * span) + 4 * (span.size + 2) * _EPS * mag + 1e-300


def path_tightening(plant: Plant, K_tube: NDArray[np.float64], gaps: Sequence[Any],
                    X: Box, U: Box, *, constant: bool = False, splits: int = 4
                    ) -> PathTightening:
    """The certified tightening of ``plant.constraints`` over a tube.

    Parameters
    ----------
    plant : Plant
        With ``constraints`` (:class:`~lbnmpc.plant.path.PathConstraints`).
    K_tube : ndarray, shape (nu, nx)
        The tube gain.
    gaps : sequence of Zonotope or Box
        ``E_0 .. E_{N−1}`` of the tube (``TubeResult.gaps``).
    X, U : Box
        The hulls of the constraint sets the plan and the true state lie in.
    constant : bool
        The tube-MPC initial constraint: every stage by ``β(E_0)``.
    splits : int
        Sub-intervals per coordinate for the Jacobian enclosure.

    Returns
    -------
    PathTightening
        With its terminal box scale chosen (:func:`choose_terminal_scale`).

    Raises
    ------
    PathTighteningError
        When a row has no room left at stage N.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import cart_pole
    >>> from lbnmpc.sets import Box
    >>> p = cart_pole(load_limit=0.5)
    >>> E = Box(-0.001 * np.ones(4), 0.001 * np.ones(4))
    >>> pt = path_tightening(p, np.zeros((1, 4)), [E, E], p.X, p.U)
    >>> pt.offsets.shape, bool(np.all(pt.offsets[0] == 0))
    ((3, 2), True)
    >>> bool(np.all(pt.offsets[2] > pt.offsets[1]))
    True
    """
    pc = plant.constraints
    if pc is None:
        raise ValueError("the plant has no path constraints")
    nx = plant.nx
    lb = np.concatenate([X.lb, U.lb])
    ub = np.concatenate([X.ub, U.ub])
    if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
        raise ValueError("path constraints need bounded X and U (the Jacobian of g is "
                         "enclosed over their box)")
    J_lo, J_hi, cells = jacobian_enclosure(pc.g, lb, ub, nx, splits=splits)
    M = np.vstack([np.eye(nx), np.asarray(K_tube, float)])
    N = len(gaps)
    if constant:
        b = increment_bound(J_lo, J_hi, M, gaps[0])
        offsets = np.tile(b, (N + 1, 1))
    else:
        offsets = np.zeros((N + 1, pc.m))
        for k, E in enumerate(gaps):
            offsets[k + 1] = round_up(offsets[k] + increment_bound(J_lo, J_hi, M, E))
    g_e = pc.evaluate(plant.x_e, plant.u_e)
    pt = PathTightening(
        names=pc.names, offsets=offsets, J_lo=J_lo, J_hi=J_hi, box_lb=lb, box_ub=ub,
        g_e=g_e, constant=constant,
        label=f"certified (interval enclosure of ∂g over {cells} sub-boxes, mean-value "
              f"bound over each gap, outward rounding)")
    share = pt.left_share()
    i = int(np.argmin(share))
    if not share[i] > 0:
        raise PathTighteningError(
            f"the path constraint {pc.names[i]!r} has room {-g_e[i]:.6g} at the "
            f"equilibrium (g(x_e, u_e) = {g_e[i]:.6g}) but the tube takes {offsets[-1, i]:.6g} "
            f"off it by stage N = {N}: no plan fits. Knobs: a shorter N, a smaller W "
            f"(W_region_x / W_region_u, theta_box), a gentler tube gain, or relax the "
            f"constraint", pc.names[i], float(offsets[-1, i] + g_e[i]))
    return replace(pt, terminal_scale=choose_terminal_scale(pt, pc.g, nx, plant.x_e,
                                                            plant.u_e))


#: Terminal box scales tried by :func:`choose_terminal_scale`, largest first.
TERMINAL_SCALES = (1.0, 0.5, 0.25, 0.125, 0.0625)


def choose_terminal_scale(pt: PathTightening, g: ca.Function, nx: int,
                          x_e: NDArray[np.float64], u_e: NDArray[np.float64]) -> float:
    """The terminal box scale s: the largest of :data:`TERMINAL_SCALES` maximizing
    ``min(s, min_i b_i(s) / room_i)`` at stage N — the terminal set is limited by the box
    (∝ s) or by the rows' room b(s) after the Jacobian's spread over the box, whichever
    is smaller (a heuristic balance; every choice is sound). 1.0 when no scale leaves
    room (:meth:`PathTightening.terminal_rows` then names the row).

    Parameters
    ----------
    pt : PathTightening
    g : casadi.Function
        The plant's ``constraints.g``.
    nx : int
    x_e, u_e : ndarray
        The equilibrium.

    Returns
    -------
    float
    """
    N = pt.offsets.shape[0] - 1
    best, best_s = -np.inf, 1.0
    for s in TERMINAL_SCALES:
        b = pt._terminal_room(g, nx, x_e, u_e, N, s)[1]
        if np.any(b < 0):
            continue  # no room at this scale (terminal_rows would refuse it)
        score = min(s, float(np.min(b / (-pt.g_e))))
        if score > best:
            best, best_s = score, s
    return best_s


def path_tightening_from_dict(v: Any, N: int, m: int, nv: int) -> PathTightening:
    """Inverse of :meth:`PathTightening.to_dict`, every field checked.

    Parameters
    ----------
    v : dict
        The document.
    N : int
        Horizon (offsets have N + 1 rows).
    m : int
        Rows of g.
    nv : int
        ``nx + nu``.

    Returns
    -------
    PathTightening

    Raises
    ------
    ValueError
        (:class:`~lbnmpc._fields.FieldError`) naming the entry that is missing, of the
        wrong type or shape.
    """
    from .._fields import read_array, read_mapping, read_string, read_strings

    d = read_mapping(v, "path_tightening")
    keys = {"names", "offsets", "J_lo", "J_hi", "box_lb", "box_ub", "g_e", "constant",
            "label", "terminal_scale"}
    if set(d) != keys:
        from .._fields import FieldError

        raise FieldError(f"path_tightening: expected the entries {sorted(keys)}, got "
                         f"{sorted(d)}")
    if not isinstance(d["constant"], bool):
        from .._fields import FieldError

        raise FieldError("path_tightening.constant: expected true or false")
    return PathTightening(
        names=read_strings(d["names"], "path_tightening.names", m),
        offsets=read_array(d["offsets"], "path_tightening.offsets", (N + 1, m)),
        J_lo=read_array(d["J_lo"], "path_tightening.J_lo", (m, nv)),
        J_hi=read_array(d["J_hi"], "path_tightening.J_hi", (m, nv)),
        box_lb=read_array(d["box_lb"], "path_tightening.box_lb", (nv,)),
        box_ub=read_array(d["box_ub"], "path_tightening.box_ub", (nv,)),
        g_e=read_array(d["g_e"], "path_tightening.g_e", (m,)),
        constant=d["constant"], label=read_string(d["label"], "path_tightening.label"),
        terminal_scale=_scale(d["terminal_scale"]))


def _scale(v: Any) -> float:
    """A terminal box scale from a document: one of :data:`TERMINAL_SCALES`."""
    from .._fields import FieldError

    if isinstance(v, bool) or v not in TERMINAL_SCALES:
        raise FieldError(f"path_tightening.terminal_scale: expected one of "
                         f"{list(TERMINAL_SCALES)}, got {v!r}")
    return float(v)


def sample_path_increments(plant: Plant, pt: PathTightening, K_tube: NDArray[np.float64],
                           gaps: Sequence[Any], n: int, seed: int) -> float:
    """The largest excess of a sampled increment ``g(x̄ + e, ū + K e) − g(x̄, ū)`` over
    its bound (``β(E_k)`` = ``c_{k+1} − c_k``, or ``c`` for a constant tightening), with
    ``(x̄, ū)`` uniform in the box B, ``e`` at random vertices of a random gap, pairs with
    an end outside B skipped (the bound is claimed on B). Sampled, for the design's
    checks.

    Parameters
    ----------
    plant : Plant
    pt : PathTightening
    K_tube : ndarray
    gaps : sequence of Zonotope or Box
    n : int
        Samples.
    seed : int

    Returns
    -------
    float
        The largest excess (<= 0: the bound holds on every sample; −inf without one).
    """
    rng = np.random.default_rng(seed)
    pc = plant.constraints
    nx = plant.nx
    K = np.asarray(K_tube, float)
    lb, ub = pt.box_lb, pt.box_ub
    v = lb + (ub - lb) * rng.random((n, lb.size))
    k = rng.integers(0, len(gaps), n)
    e = np.zeros((n, nx))
    for j, E in enumerate(gaps):
        Z = _as_zonotope(E)
        sel = np.flatnonzero(k == j)
        if sel.size:
            s = rng.choice([-1.0, 1.0], size=(sel.size, Z.G.shape[1]))
            e[sel] = Z.c + s @ Z.G.T
    v2 = v + np.hstack([e, e @ K.T])
    ok = np.all((v2 >= lb) & (v2 <= ub), axis=1)
    v, v2, k = v[ok], v2[ok], k[ok]
    if not v.shape[0]:
        return -np.inf
    inc = pc.evaluate(v2[:, :nx], v2[:, nx:]) - pc.evaluate(v[:, :nx], v[:, nx:])
    bound = pt.offsets[0][None, :] if pt.constant else (pt.offsets[k + 1] - pt.offsets[k])
    return float(np.max(inc - bound))


__all__ = ["TERMINAL_SCALES", "PathTightening", "PathTighteningError", "choose_terminal_scale",
           "increment_bound", "jacobian_enclosure",
           "path_tightening", "path_tightening_from_dict", "sample_path_increments"]
