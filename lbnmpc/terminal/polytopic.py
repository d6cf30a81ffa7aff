"""A polytopic terminal set that is robustly invariant for Lemma 1's terminal step.

Lemma 1's candidate puts the shifted plan's last state ``y = x̄*_N ∈ O`` at
``x = y + e``, ``e ∈ E_{N−1}`` (the gap set of :mod:`lbnmpc.tubes.remainder`), and applies
``κ_f(x) = u_e + K (x − x_e)``. In deviation coordinates (``x_e`` the origin)

    x+ − x_e = A_K (y − x_e) + d,     d = A_K e + φ(x) ∈ D = A_K E_{N−1} ⊕ Φ,

with ``A_K = A + B K`` and ``φ(x) = f(x, κ_f(x)) − x_e − A_K (x − x_e)`` the closed loop's
remainder, bounded by ``Φ`` over a box ``B ⊕ E_{N−1}``. The candidate is feasible when
``O`` is robust positively invariant for ``y+ = A_K y + d, d ∈ D`` inside

    Z = B ∩ (X ⊖ T_N) ∩ {y : y ⊕ E_{N−1} ⊆ X ⊖ T_{N−1}, κ_f(y ⊕ E_{N−1}) ⊆ U ⊖ K_tube T_{N−1}},

which is conditions (iii) and (iv) of :mod:`lbnmpc.terminal.robust` by construction,
without the contraction bound. ``O`` is the maximal such set (Kolmanovsky & Gilbert
1998, "Theory and computation of disturbance invariant sets for discrete-time linear
systems", Math. Probl. Eng. 4; Gilbert & Tan 1991, IEEE TAC 36(9)):

    O_∞ = ∩_{j>=0} {y : H_Z A_K^j y <= h_Z − Σ_{i<j} h_D(A_K^i' H_Z')},

finitely determined when ``A_K`` is Schur and ``D``'s minimal invariant set lies in the
interior of ``Z``: the recursion stops at the first ``j`` whose rows are all redundant
(each decided by a linear program); ``k* = j − 1`` is the *finite-determination index*
(``O_∞ = O_{k*}``).

What is certified
-----------------
* ``Φ``: the mean-value form ``φ(x) ∈ φ(c) + (J(b) − A_K)(x − c)`` on sub-boxes ``b`` of
  ``B ⊕ E_{N−1}`` (``J(b)`` the interval enclosure of the closed-loop Jacobian, ``φ(c)``
  of the value at the sub-box centre), outward rounded (:mod:`lbnmpc.tubes.interval`).
* Invariance ``A_K O ⊕ D ⊆ O``: per facet, the LP's dual multipliers ``λ >= 0`` give
  ``max_{y ∈ O} a'y <= λ'h + Σ_j |r_j| max|B_j|`` with the residual ``r = H'λ − a`` and
  ``O ⊆ B`` — a bound that holds whatever the LP solver's accuracy (it is only as tight
  as its answer). Row ``j`` of the recursion is tightened by ``j PAD`` (relative), so
  every row keeps a room of ``PAD`` against its successor; a row is redundant within
  ``PAD / 2``, and ``Z``'s own rows are tightened by ``PAD / 2``, so the set keeps at
  least ``PAD / 2`` in every condition for the rounding of the check.
* The decrease (ii) of the terminal cost on ``O`` is *sampled* (hit-and-run points).

The set is given up ("fails: …") when ``O`` is empty, when ``j`` exceeds
``max_index``, or when the rows exceed ``max_rows``; the box ``B`` is the constraint
set's own box hull, shrunk (``scales``) while it fails, since ``Φ`` shrinks with it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from ..sets import Box, HPolytope, Zonotope
from ..tubes.interval import interval_eval, interval_mul, round_down, round_up
from .decrease import decrease_function

#: Relative padding of the rows' right-hand sides against rounding of the recursion.
PAD = 1e-9
#: Box scales tried (largest first): the first whose set is invariant and on which (ii)
#: held on every sample wins; failing that, the largest invariant one.
SCALES = (1.0, 0.7, 0.5, 0.35, 0.25, 0.125, 0.0625)
#: Sub-boxes of the remainder's mean-value form, at most.
MAX_BOXES = 4096


@dataclass(frozen=True, eq=False)
class PolytopicTerminal:
    """Outcome of :func:`robust_terminal_polytope`.

    Attributes
    ----------
    holds : bool
        ``O`` was found, is non-empty, and its invariance margin is ``>= 0``: Lemma 1's
        terminal step holds for every model error in ``E_{N−1}`` (certified, see the
        module docstring).
    label : str
        ``"certified (…)"`` or ``"fails: …"`` with the reason.
    H, h : ndarray
        ``O = {x : H x <= h}`` in the plant's coordinates (empty arrays when it failed).
    index : int
        Finite-determination index (steps of the recursion), or the step it stopped at.
    margin : float
        ``min_i (h_i − bound_i) / (1 + |h_i|)`` of the invariance check (``>= 0`` iff it
        holds; ``-inf`` when there is no set).
    scale : float
        Scale of the box ``B`` (relative to the constraint set's box hull).
    box : Box
        ``B`` (``O ⊆ B``), in the plant's coordinates.
    remainder : Box
        ``Φ``, the certified bound of the closed loop's remainder over ``B ⊕ E_{N−1}``.
    decrease_worst : float
        Largest value of the decrease function (ii) over the samples of ``O``.
    decrease_samples : int
        Points sampled (hit-and-run).
    seconds : float
        Time of the computation.
    attempts : list of dict
        One entry per box scale tried: scale, outcome, index, rows.
    """

    holds: bool
    label: str
    H: NDArray[np.float64]
    h: NDArray[np.float64]
    index: int
    margin: float
    scale: float
    box: Box
    remainder: Box
    decrease_worst: float = float("nan")
    decrease_samples: int = 0
    seconds: float = 0.0
    attempts: list[dict[str, Any]] = field(default_factory=list)

    @property
    def n_rows(self) -> int:
        """Rows of ``O``'s description."""
        return int(self.h.size)

    @property
    def decrease_holds(self) -> bool:
        """(ii) held on every sample of ``O`` (sampled, not certified)."""
        return bool(self.decrease_samples > 0 and self.decrease_worst <= 0.0)

    def polytope(self) -> HPolytope:
        """``O`` as an :class:`~lbnmpc.sets.HPolytope`.

        Returns
        -------
        HPolytope

        Raises
        ------
        ValueError
            If no terminal polytope was found.
        """
        if not self.holds:
            raise ValueError(f"no terminal polytope: {self.label}")
        return HPolytope(self.H, self.h)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary (the rows are stored by the design file, not here).

        Returns
        -------
        dict
        """
        def num(v: float) -> float | None:  # JSON has no inf or NaN (None: no number)
            return float(v) if np.isfinite(v) else None

        return {"holds": self.holds, "label": self.label, "index": self.index,
                "n_rows": self.n_rows, "margin": num(self.margin), "scale": self.scale,
                "box": {"lower": self.box.lb.tolist(), "upper": self.box.ub.tolist()},
                "remainder": {"lower": self.remainder.lb.tolist(),
                              "upper": self.remainder.ub.tolist()},
                "decrease_worst": num(self.decrease_worst),
                "decrease_samples": self.decrease_samples,
                "decrease_label": f"sampled ({self.decrease_samples} hit-and-run points)",
                "seconds": self.seconds, "attempts": self.attempts}


# --------------------------------------------------------------------------- remainder
def _closed_loop(plant, K: NDArray, x_e: NDArray, u_e: NDArray, A_K: NDArray
                 ) -> tuple[ca.Function, ca.Function, NDArray[np.bool_]]:
    x = ca.SX.sym("x", plant.nx)
    dx = x - ca.DM(x_e)
    xn = plant.f_nominal(x, ca.DM(u_e) + ca.mtimes(ca.DM(K), dx))
    phi = xn - ca.DM(x_e) - ca.mtimes(ca.DM(A_K), dx)
    J = ca.jacobian(xn, x)
    nonlinear = np.array([ca.depends_on(J, x[j]) for j in range(plant.nx)], bool)
    return (ca.Function("phi", [x], [phi]), ca.Function("J", [x], [ca.densify(J)]),
            nonlinear)


def terminal_remainder(plant, K: NDArray, x_e: NDArray, u_e: NDArray, A_K: NDArray,
                       region: Box, max_boxes: int = MAX_BOXES) -> Box:
    """Certified bound ``Φ`` of ``φ(x) = f(x, κ_f(x)) − x_e − A_K (x − x_e)`` over a box.

    Parameters
    ----------
    plant : Plant
    K : ndarray, shape (nu, nx)
        Terminal gain (``κ_f(x) = u_e + K (x − x_e)``).
    x_e, u_e : ndarray
        The equilibrium.
    A_K : ndarray, shape (nx, nx)
        ``A + B K``.
    region : Box
        Where ``x`` ranges.
    max_boxes : int
        Sub-boxes of the mean-value form (split only along the coordinates the Jacobian
        depends on).

    Returns
    -------
    Box
        ``Φ ⊇ {φ(x) : x ∈ region}`` (certified: interval arithmetic, outward rounding).
    """
    phi, J, nonlinear = _closed_loop(plant, K, x_e, u_e, A_K)
    n = plant.nx
    n_nl = int(nonlinear.sum())
    splits = np.ones(n, int)
    if n_nl:
        splits[nonlinear] = max(1, int(np.floor(max_boxes ** (1.0 / n_nl) + 1e-9)))
    edges = [np.linspace(region.lb[j], region.ub[j], splits[j] + 1) for j in range(n)]
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in splits], indexing="ij"),
                   -1).reshape(-1, n)
    lo = np.array([[edges[j][i[j]] for j in range(n)] for i in idx]).T  # (n, B)
    hi = np.array([[edges[j][i[j] + 1] for j in range(n)] for i in idx]).T
    c = 0.5 * (lo + hi)
    (Jlo, Jhi), = interval_eval(J, [lo], [hi])       # column-major (n*n, B)
    (plo, phi_hi), = interval_eval(phi, [c], [c])
    nb = lo.shape[1]
    Jlo = Jlo.reshape(n, n, nb, order="F")
    Jhi = Jhi.reshape(n, n, nb, order="F")
    Mlo = round_down(Jlo - A_K[:, :, None])
    Mhi = round_up(Jhi - A_K[:, :, None])
    dlo, dhi = round_down(lo - c), round_up(hi - c)  # (n, B)
    tlo, thi = interval_mul((Mlo, Mhi), (np.broadcast_to(dlo[None], Mlo.shape),
                                         np.broadcast_to(dhi[None], Mhi.shape)))
    # Σ over n terms (and φ(c)): the float sum is within (n+1) ε Σ|terms| of the real one.
    slack = (n + 2) * np.finfo(float).eps
    s_lo = tlo.sum(1) + plo
    s_hi = thi.sum(1) + phi_hi
    s_lo = round_down(s_lo - slack * (np.abs(tlo).sum(1) + np.abs(plo)))
    s_hi = round_up(s_hi + slack * (np.abs(thi).sum(1) + np.abs(phi_hi)))
    return Box(s_lo.min(1), s_hi.max(1))


# --------------------------------------------------------------------------- LP tools
def _support(Z: Zonotope, A: NDArray) -> NDArray[np.float64]:
    return A @ Z.c + np.abs(A @ Z.G).sum(1)


def _lp_max(a: NDArray, H: NDArray, h: NDArray) -> tuple[int, float, NDArray | None]:
    r = linprog(-a, A_ub=H, b_ub=h, bounds=[(None, None)] * a.size, method="highs")
    if r.status != 0:
        return r.status, np.nan, None
    return 0, -float(r.fun), -np.asarray(r.ineqlin.marginals, float)


def _certified_max(a: NDArray, H: NDArray, h: NDArray, bound: NDArray
                   ) -> tuple[int, float]:
    """An upper bound of ``max a'y`` over ``{H y <= h}`` ⊆ ``{|y| <= bound}`` from the
    LP's dual: weak duality with the residual bounded on the box (see the module)."""
    status, _, lam = _lp_max(a, H, h)
    if status != 0 or lam is None:
        return status, np.inf
    lam = np.maximum(lam, 0.0)
    resid = H.T @ lam - a
    val = lam @ h + np.abs(resid) @ bound
    err = 4 * np.finfo(float).eps * (np.abs(lam) @ np.abs(h) + np.abs(resid) @ bound
                                    + (np.abs(lam) @ np.abs(H)) @ bound)
    return 0, float(round_up(np.array([val + err]))[0])


def _box_hull(H: NDArray, h: NDArray) -> tuple[NDArray, NDArray] | None:
    n = H.shape[1]
    lo, hi = np.empty(n), np.empty(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0
        s1, v1, _ = _lp_max(e, H, h)
        s2, v2, _ = _lp_max(-e, H, h)
        if s1 or s2:
            return None
        lo[j], hi[j] = -v2, v1
    return lo, hi


def _constraint_rows(terminal, E_last: Zonotope, X_N: HPolytope, X_prev: HPolytope,
                     U_prev: HPolytope) -> tuple[NDArray, NDArray]:
    """``Z`` without the box, in deviation coordinates: ``X ⊖ T_N``, then
    ``y ⊕ E_{N−1} ⊆ X ⊖ T_{N−1}`` and ``κ_f(y ⊕ E_{N−1}) ⊆ U ⊖ K_tube T_{N−1}``."""
    x_e, u_e = np.asarray(terminal.x_e, float), np.asarray(terminal.u_e, float)
    Hu = U_prev.H @ terminal.K
    return (np.vstack([X_N.H, X_prev.H, Hu]),
            np.concatenate([X_N.h - X_N.H @ x_e,
                            X_prev.h - X_prev.H @ x_e - _support(E_last, X_prev.H),
                            U_prev.h - U_prev.H @ u_e - _support(E_last, Hu)]))


# --------------------------------------------------------------------------- O_inf
def maximal_rpi(Hz: NDArray, hz: NDArray, A_K: NDArray, D: Zonotope, max_index: int = 200,
                max_rows: int = 2000, deadline: float = np.inf
                ) -> tuple[str, NDArray, NDArray, int]:
    """The maximal RPI set of ``y+ = A_K y + d, d ∈ D`` in ``{Hz y <= hz}`` (recursion).

    Parameters
    ----------
    Hz, hz : ndarray
        The constraint set (deviation coordinates).
    A_K : ndarray
        The closed loop.
    D : Zonotope
        The disturbance set.
    max_index, max_rows : int
        Limits: the recursion gives up beyond them.
    deadline : float
        ``time.perf_counter()`` value after which it gives up.

    Returns
    -------
    status : str
        ``"ok"`` (finitely determined), ``"empty"`` or why it stopped.
    H, h : ndarray
        The rows found so far (the set ``O_j`` at the step it stopped).
    index : int
        The finite-determination index ``k*`` (the set is ``O_{k*}``, the rows of steps
        ``0..k*``; ``O_{k*+1} = O_{k*}``), or the step it stopped at.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Zonotope
    >>> H = np.vstack([np.eye(2), -np.eye(2)])
    >>> status, Ho, ho, k = maximal_rpi(H, np.ones(4), np.diag([0.5, 0.8]),
    ...                                 Zonotope(np.zeros(2), 0.1 * np.eye(2)))
    >>> status, k
    ('ok', 0)
    """
    # Z's own rows with PAD / 2 of room too, so that O ⊆ Z is decided with room to spare.
    H, h = Hz.copy(), hz - 0.5 * PAD * (1.0 + np.abs(hz))
    Hj, slack = Hz.copy(), np.zeros_like(hz)
    hull = _box_hull(H, h)
    if hull is None:
        return "empty", H, h, 0
    for j in range(1, max_index + 1):
        slack = slack + _support(D, Hj)
        Hj = Hj @ A_K
        # Padded by j PAD: row j's successor is row j + 1, so each row keeps PAD of room.
        hj = hz - slack - j * PAD * (1.0 + np.abs(hz))
        lo, hi = hull
        # Redundant within half the padding (the final set keeps PAD / 2 of room): a row
        # whose largest value over the box hull is below that needs no LP.
        tol = 0.5 * PAD * (1.0 + np.abs(hz))
        cheap = np.maximum(Hj * lo, Hj * hi).sum(1) <= hj + tol
        new = []
        for a, b, t in zip(Hj[~cheap], hj[~cheap], tol[~cheap], strict=True):
            status, val, _ = _lp_max(a, H, h)
            if status == 2:
                return "empty", H, h, j
            if status != 0:
                return f"LP status {status}", H, h, j
            if val > b + t:
                new.append((a, b))
        if not new:  # O_j = O_(j−1): finitely determined at j − 1
            return "ok", H, h, j - 1
        H = np.vstack([H, np.array([a for a, _ in new])])
        h = np.concatenate([h, [b for _, b in new]])
        if h.size > max_rows:
            return f"more than {max_rows} rows", H, h, j
        if time.perf_counter() > deadline:
            return "time budget spent", H, h, j
        hull = _box_hull(H, h)
        if hull is None:
            return "empty", H, h, j
    return f"not determined within {max_index} steps", H, h, max_index


def invariance_margin(H: NDArray, h: NDArray, A_K: NDArray, D: Zonotope,
                      bound: NDArray) -> float:
    """Certified room of ``A_K O ⊕ D ⊆ O``, ``O = {H y <= h} ⊆ {|y| <= bound}``.

    Parameters
    ----------
    H, h : ndarray
        ``O`` in deviation coordinates.
    A_K : ndarray
    D : Zonotope
    bound : ndarray
        A box ``O`` lies in (the residual of each LP's dual is bounded on it).

    Returns
    -------
    float
        ``min_i (h_i − ub_i − h_D(H_i')) / (1 + |h_i|)`` with ``ub_i >= max_{y ∈ O}
        H_i A_K y`` from LP duality: ``>= 0`` certifies the invariance; ``-inf`` when an
        LP failed.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Zonotope
    >>> H = np.vstack([np.eye(2), -np.eye(2)])
    >>> D = Zonotope(np.zeros(2), 0.1 * np.eye(2))
    >>> m = invariance_margin(H, np.ones(4), 0.5 * np.eye(2), D, np.ones(2))
    >>> bool(m > 0.19)
    True
    """
    worst = np.inf
    hd = _support(D, H)
    for a, b, s in zip(H @ A_K, h, hd, strict=True):
        status, val = _certified_max(a, H, h, bound)
        if status != 0:
            return -np.inf
        worst = min(worst, (b - float(round_up(np.array([val + s]))[0])) / (1 + abs(b)))
    return float(worst)


def _hit_and_run(H: NDArray, h: NDArray, start: NDArray, n: int,
                 rng: np.random.Generator) -> NDArray[np.float64]:
    y = start.copy()
    out = np.empty((n, y.size))
    for i in range(n):
        d = rng.standard_normal(y.size)
        d /= np.linalg.norm(d)
        Hd, slack = H @ d, h - H @ y
        with np.errstate(divide="ignore"):
            t = slack / Hd
        t_hi = np.min(t[Hd > 0]) if np.any(Hd > 0) else 0.0
        t_lo = np.max(t[Hd < 0]) if np.any(Hd < 0) else 0.0
        y = y + rng.uniform(t_lo, t_hi) * d
        out[i] = y
    return out


def robust_terminal_polytope(plant, terminal, E_last: Zonotope, X_N: HPolytope,
                             X_prev: HPolytope, U_prev: HPolytope, *,
                             scales: tuple[float, ...] = SCALES, max_index: int = 200,
                             max_rows: int = 2000, n_decrease: int = 2000,
                             seed: int = 0, max_seconds: float = 5.0) -> PolytopicTerminal:
    """The maximal robust positively invariant terminal set of Lemma 1's terminal step.

    Parameters
    ----------
    plant : Plant
    terminal : TerminalSet
        ``A, B, K, P, Q, R, x_e, u_e`` (``κ_f``, and ``V_f`` for the decrease samples).
    E_last : Zonotope
        The gap set ``E_{N−1}``.
    X_N, X_prev, U_prev : HPolytope
        ``X ⊖ T_N``, ``X ⊖ T_{N−1}`` and ``U ⊖ K_tube T_{N−1}``.
    scales : tuple of float
        Box scales to try, largest first.
    max_index, max_rows : int
        Limits of the recursion (the set is given up beyond them).
    n_decrease : int
        Hit-and-run samples of (ii) on ``O``.
    seed : int
        Seed of the samples.
    max_seconds : float
        Time budget of the whole search (it gives up, saying so, beyond it).

    Returns
    -------
    PolytopicTerminal

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import Plant, design
    >>> plant = Plant.from_continuous(
    ...     lambda x, u, th: [x[1], -np.sin(x[0]) - th[0] * x[1] + u[0]], nx=2, nu=1,
    ...     Ts=0.05, ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]),
    ...     X=([-1, -2], [1, 2]), U=([-2], [2]))
    >>> from lbnmpc.design_options import TerminalOptions, WOptions
    >>> d = design(plant, Q=np.eye(2), R=0.1, N=10, W=WOptions(region_x=([-1, -1], [1, 1])),
    ...            tube="remainder", terminal=TerminalOptions(set="polytope"))
    >>> O = robust_terminal_polytope(plant, d.terminal, d.gaps[-1], d.X_tight[10],
    ...                              d.X_tight[9], d.U_tight[9])
    >>> O.holds, O.index >= 1
    (True, True)
    """
    t0 = time.perf_counter()
    A_K = terminal.A + terminal.B @ terminal.K
    x_e, u_e, K = np.asarray(terminal.x_e, float), np.asarray(terminal.u_e, float), terminal.K
    Hs, hs = _constraint_rows(terminal, E_last, X_N, X_prev, U_prev)
    n = plant.nx
    empty = (np.zeros((0, n)), np.zeros(0))
    hull = _box_hull(Hs, hs)
    attempts: list[dict[str, Any]] = []
    e_hull = E_last.interval_hull()
    last = ("no constraint set (the tightened constraints and E_(N−1) leave no room)",
            Box(x_e, x_e), Box(np.zeros(n), np.zeros(n)), 0)
    best: PolytopicTerminal | None = None
    deadline = t0 + float(max_seconds)
    for s in scales if hull is not None else ():
        if time.perf_counter() > deadline:
            last = ("time budget spent", *last[1:])
            break
        blo, bhi = s * hull[0], s * hull[1]
        region = Box(x_e + blo + e_hull.lb, x_e + bhi + e_hull.ub)
        Phi = terminal_remainder(plant, K, x_e, u_e, A_K, region)
        D = Zonotope(A_K @ E_last.c + 0.5 * (Phi.lb + Phi.ub),
                     np.hstack([A_K @ E_last.G, np.diag(0.5 * (Phi.ub - Phi.lb))]))
        eye = np.eye(n)
        Hz = np.vstack([Hs, eye, -eye])
        hz = np.concatenate([hs, bhi, -blo])
        status, H, h, j = maximal_rpi(Hz, hz, A_K, D, max_index, max_rows, deadline)
        width = float(np.max(Phi.ub - Phi.lb))
        attempts.append({"scale": s, "outcome": status, "index": j, "rows": int(h.size),
                         "remainder_width": width if np.isfinite(width) else None})
        box = Box(x_e + blo, x_e + bhi)
        if status != "ok":
            last = (status, box, Phi, j)
            continue
        bound = np.maximum(np.abs(blo), np.abs(bhi))
        margin = invariance_margin(H, h, A_K, D, bound)
        attempts[-1]["margin"] = margin if np.isfinite(margin) else None
        if margin < 0:
            last = (f"invariance margin {margin:.3g} < 0", box, Phi, j)
            continue
        Hx, hx = H, h + H @ x_e
        # (ii) on O, sampled from the Chebyshev centre by hit-and-run.
        F = decrease_function(plant, terminal.P, K, terminal.Q, terminal.R, x_e, u_e)
        start = HPolytope(Hx, hx).chebyshev_center()[0]
        pts = _hit_and_run(Hx, hx, start, n_decrease, np.random.default_rng(seed))
        vals = np.asarray(F(pts.T)).ravel() if n_decrease else np.zeros(0)
        worst = float(np.max(vals)) if vals.size else float("nan")
        attempts[-1]["decrease_worst"] = worst if np.isfinite(worst) else None
        label = (f"certified (maximal RPI polytope, {hx.size} rows, finitely determined "
                 f"at index {j}; box scale {s:g}; remainder by interval mean-value form; "
                 f"invariance by LP duality, margin {margin:.3g})")
        found = PolytopicTerminal(True, label, Hx, hx, j, margin, s, box, Phi, worst,
                                  int(vals.size), 0.0, attempts)
        best = best or found
        if found.decrease_holds:
            best = found
            break
    if best is not None:
        return replace(best, seconds=time.perf_counter() - t0, attempts=attempts)
    why, box, Phi, j = last
    if why == "time budget spent":
        why += f" ({max_seconds:g} s; more: TerminalOptions(polytope_seconds=...))"
    tried = ", ".join(f"{a['scale']:g}" for a in attempts) or "none"
    return PolytopicTerminal(False, f"fails: {why} (box scales tried: {tried})",
                             *empty, j, -np.inf, scales[-1], box, Phi,
                             seconds=time.perf_counter() - t0, attempts=attempts)


def check_terminal_polytope(plant, terminal, E_last: Zonotope, X_N: HPolytope,
                            X_prev: HPolytope, U_prev: HPolytope, O: HPolytope,
                            box: Box) -> tuple[float, str]:
    """Re-establish, for a given polytope, what :func:`robust_terminal_polytope` certified.

    For a stored terminal set (a design file): ``O ⊆ box``, ``O ⊆ Z`` (the rows of the
    module docstring) and ``A_K O ⊕ D ⊆ O`` with ``Φ`` recomputed over ``box ⊕ E_{N−1}``,
    each by LP duality — nothing taken from the file but the rows and the box.

    Parameters
    ----------
    plant, terminal, E_last, X_N, X_prev, U_prev
        As for :func:`robust_terminal_polytope`.
    O : HPolytope
        The set to check (plant coordinates).
    box : Box
        The box its remainder bound is taken over.

    Returns
    -------
    margin : float
        The smallest normalized room of the three conditions (``>= 0``: all hold).
    what : str
        The condition with the smallest room.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import Plant, design
    >>> plant = Plant.from_continuous(
    ...     lambda x, u, th: [x[1], -np.sin(x[0]) - th[0] * x[1] + u[0]], nx=2, nu=1,
    ...     Ts=0.05, ntheta=1, theta_nominal=[0.2], theta_box=([0.1], [0.5]),
    ...     X=([-1, -2], [1, 2]), U=([-2], [2]))
    >>> from lbnmpc.design_options import TerminalOptions, WOptions
    >>> d = design(plant, Q=np.eye(2), R=0.1, N=10, W=WOptions(region_x=([-1, -1], [1, 1])),
    ...            tube="remainder", terminal=TerminalOptions(set="polytope"))
    >>> box = Box(*[np.array(d.diagnostics["terminal_polytope"]["box"][k])
    ...             for k in ("lower", "upper")])
    >>> m, _ = check_terminal_polytope(plant, d.terminal, d.gaps[-1], d.X_tight[10],
    ...                                d.X_tight[9], d.U_tight[9], d.terminal_polytope, box)
    >>> bool(m >= 0)
    True
    """
    A_K = terminal.A + terminal.B @ terminal.K
    x_e, u_e, K = np.asarray(terminal.x_e, float), np.asarray(terminal.u_e, float), terminal.K
    H, h = O.H, O.h - O.H @ x_e
    blo, bhi = box.lb - x_e, box.ub - x_e
    bound = np.maximum(np.abs(blo), np.abs(bhi))
    Hs, hs = _constraint_rows(terminal, E_last, X_N, X_prev, U_prev)
    eye = np.eye(plant.nx)
    Hz, hz = np.vstack([Hs, eye, -eye]), np.concatenate([hs, bhi, -blo])
    worst, what = np.inf, "O inside its box and the constraint set"
    for a, b in zip(Hz, hz, strict=True):
        status, val = _certified_max(a, H, h, bound)
        room = -np.inf if status else (b - val) / (1 + abs(b))
        worst = min(worst, room)
    e_hull = E_last.interval_hull()
    Phi = terminal_remainder(plant, K, x_e, u_e, A_K,
                             Box(box.lb + e_hull.lb, box.ub + e_hull.ub))
    D = Zonotope(A_K @ E_last.c + 0.5 * (Phi.lb + Phi.ub),
                 np.hstack([A_K @ E_last.G, np.diag(0.5 * (Phi.ub - Phi.lb))]))
    m_inv = invariance_margin(H, h, A_K, D, bound)
    if m_inv < worst:
        worst, what = m_inv, "A_K O ⊕ D inside O"
    return float(worst), what
