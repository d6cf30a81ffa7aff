"""A certificate of the nonlinear decrease condition (ii) on the terminal set.

:func:`~lbnmpc.terminal.terminal_level` only *searches* for violations of (ii)
(samples + multistart IPOPT). This module proves (ii) by branch and bound on interval
arithmetic (:func:`lbnmpc.tubes.interval.interval_eval`): it certifies

    ``F(x) = V_f(f(x, κ_f(x))) − V_f(x) + l(x, κ_f(x)) <= tol``   for all x in ``Ω_β``,

``Ω_β = {(x − x_e)' P (x − x_e) <= β}``, or returns a point of ``Ω_β`` where ``F > tol``.

Whitened coordinates. With ``P = L L'`` and ``M ≈ L⁻ᵀ`` (computed in floating point),
``x = x_e + s M y`` maps the unit ball ``|y| <= 1`` onto an ellipsoid that *contains*
``Ω_β``: for ``x − x_e = M z``, ``(x − x_e)' P (x − x_e) = z' (M'PM) z >= λ_min(M'PM) |z|²``,
so ``s = sqrt(β / λ_min(M'PM))`` (λ_min rounded down, s rounded up) makes every point of
``Ω_β`` the image of some ``|y| <= 1``, whatever rounding M carries. The search box is
``[−1, 1]^n`` and ``G(y) = F(x_e + s M y)`` is a CasADi SX expression, so its gradient and
Hessian come from algorithmic differentiation.

Per box B (bisected along its widest side):

(a) discard B when ``min_B |y|² > 1`` (it misses the ball);
(b) certified "by value" when the natural interval enclosure of ``G`` over B has upper end
    ``<= tol``;
(c) certified "by Hessian" via the mean-value (Lagrange remainder) form around a point p::

        G(y) = G(p) + ∇G(p)'(y − p) + ½ (y − p)' H(ξ) (y − p),   ξ ∈ [p, y] ⊆ hull(B ∪ {p}),

    hence ``G(y) <= G(p)⁺ + max_B ∇G(p)'(y − p) + ½ λ̄ · (min_B |y − p|² if λ̄ <= 0 else
    max_B |y − p|²)``, with ``λ̄ >= λ_max(H(ξ))`` for every ξ of the hull. ``G(p)`` and
    ``∇G(p)`` are interval enclosures on the point box. Two expansion points are used:

    * ``p = 0``, the centre of Ω, where ``G(0) = 0`` and ``∇G(0) = 0`` (up to the rounding of
      x_e as an equilibrium). It is the only form that can certify a box containing 0: there
      ``G ≈ −c |y|²``, so any enclosure of G itself has an upper end >= 0. Tried on the boxes
      whose hull with 0 is at most 4 times B along every side (on all boxes with
      ``taylor=False``): farther out the hull spans most of the ball and λ̄ is useless.
    * ``p = centre of B`` ("Taylor"), with H over B itself: its overestimation shrinks like
      ``width³`` where the natural extension's shrinks like ``width``, and F is a small
      difference ``V_f(x+) − V_f(x)`` of large terms, so without it the boxes between the
      centre and the boundary are split for very long (``taylor=False`` leaves the
      Chen–Allgöwer set uncertified after 2e5 boxes; with it, about 1e3 suffice).

    The mean-value forms need G twice differentiable; if its graph has a kink or jump
    (``fabs``, ``fmin``, comparisons, ...) they are switched off (``settings["mean_value"]``).
(d) otherwise ``F`` is evaluated (floating point) at a point of ``B ∩ Ω`` — B's centre if
    it lies in the ball, else B's point nearest 0, mapped to x (and pulled into Ω if
    rounding left it a hair outside): a value ``> tol`` is a counterexample and the run
    stops; else B is bisected. Boxes are processed in batches (one :func:`interval_eval`
    call per test for all of them), highest sampled F first, so a violation is met early.

λ̄ for the symmetric interval matrix ``[H_mid − H_rad, H_mid + H_rad]`` (Weyl / Rohn)::

    λ_max(H) <= λ_max(H_mid) + ||H_rad||_2 + 8 n ε (||H_mid||_F + ||H_rad||_F),

the last term a cushion for the floating-point eigenvalue computations (LAPACK's symmetric
eigensolver is backward stable with error of order ``n ε ||H||``). The enclosures of
``H_ij`` and ``H_ji`` are intersected (the true Hessian is symmetric).

Soundness rests on the enclosures of :func:`interval_eval`; the few products and sums
done here (the bound of (c), ``min |y|²`` in (a), the offsets ``y − p`` from a box centre)
use its outward-rounded operations. The tolerance: (ii) evaluated in floating
point is only meaningful up to the rounding of ``V_f(x+) − V_f(x)``, of order ``1e-16 β``
(the search in :func:`terminal_level` counts ``F > vtol · α``, ``vtol = 1e-14``, as a
violation); the default ``tol = 1e-12 β`` sits above that. What is certified is exactly
``F <= tol`` on ``Ω_β``, not ``F <= 0``: the boxes around x_e are certified with a bound
``G(0)⁺ + max ∇G(0)'y ≈ 0``, and where the margin ``τ |x − x_e|²`` of eq. (8) is below tol
the sign of F is not resolved.
"""

from __future__ import annotations

import time as _time
from dataclasses import asdict, dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import as_matrix, as_vector, as_weight, positive
from ..tubes.interval import (
    interval_eval,
    interval_mul,
    interval_square,
    round_down,
    round_up,
)
from .decrease import decrease_function
from .linearization import Time, check_time

_EPS = float(np.finfo(float).eps)
_NONSMOOTH = {getattr(ca, op) for op in (
    "OP_FABS", "OP_FMIN", "OP_FMAX", "OP_SIGN", "OP_FLOOR", "OP_CEIL", "OP_FMOD",
    "OP_IF_ELSE_ZERO", "OP_LT", "OP_LE", "OP_EQ", "OP_NE", "OP_NOT", "OP_AND", "OP_OR",
    "OP_COPYSIGN") if hasattr(ca, op)}


@dataclass(frozen=True, eq=False)
class DecreaseCertificate:
    """Outcome of :func:`certify_decrease`.

    Attributes
    ----------
    certified : bool
        True only when every box of ``[−1, 1]^n`` meeting the unit ball was discarded or
        certified: then ``F(x) <= tol`` holds for all ``x ∈ Ω_level`` (up to the soundness of
        the interval enclosures).
    level : float
        The level β of ``Ω_β`` checked.
    tol : float
        The certified bound: ``F <= tol`` (absolute).
    n_boxes_processed : int
        Boxes examined (each one either discarded, certified, bisected or left open).
    n_boxes_certified_by_value : int
        Certified by the natural interval enclosure of F, test (b).
    n_boxes_certified_by_hessian : int
        Certified by the mean-value form around the centre of Ω (``p = 0``), test (c).
    n_boxes_certified_by_taylor : int
        Certified by the mean-value form around the box centre, test (c).
    n_discarded : int
        Boxes outside the unit ball, test (a).
    n_bisected : int
        Boxes split in two, step (d).
    open_boxes : int
        Boxes neither certified nor refuted when the run stopped (budget, depth limit or a
        counterexample). 0 when certified.
    n_depth_limited : int
        Of the open boxes, those that reached ``max_depth`` (they are never bisected).
    worst_upper_bound : float
        Largest certified upper bound of F over the certified boxes (``-inf`` if none).
    worst_open_bound : float or None
        Largest upper bound of F known for an open box (None if no box is open): how far
        the run was from certifying.
    counterexample : ndarray or None
        A point of ``Ω_level`` (x coordinates, ``V_f <= level`` in floating point) with
        ``F > tol``.
    counterexample_value : float or None
        F at the counterexample (floating point, :func:`decrease_function`).
    max_depth_reached : int
        Deepest bisection level processed.
    seconds : float
        Wall time.
    settings : dict
        The budget and options used.
    """

    certified: bool
    level: float
    tol: float
    n_boxes_processed: int
    n_boxes_certified_by_value: int
    n_boxes_certified_by_hessian: int
    n_boxes_certified_by_taylor: int
    n_discarded: int
    n_bisected: int
    open_boxes: int
    n_depth_limited: int
    worst_upper_bound: float
    worst_open_bound: float | None
    counterexample: NDArray[np.float64] | None
    counterexample_value: float | None
    max_depth_reached: int
    seconds: float
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def margin(self) -> float:
        """``tol`` minus the largest bound of F known anywhere (certified boxes, open
        boxes, a counterexample): ``>= 0`` exactly when :attr:`certified`."""
        worst = max([self.worst_upper_bound]
                    + [v for v in (self.worst_open_bound, self.counterexample_value)
                       if v is not None])
        m = float(self.tol - worst) if np.isfinite(worst) else float(self.tol)
        if self.certified:
            return max(m, 0.0)
        return min(m, -np.finfo(float).tiny)

    @property
    def n_boxes_certified(self) -> int:
        """Boxes certified by any of the three tests."""
        return (self.n_boxes_certified_by_value + self.n_boxes_certified_by_hessian
                + self.n_boxes_certified_by_taylor)

    @property
    def label(self) -> str:
        """``"certified"``, ``"not certified (counterexample at ...)"`` or
        ``"not certified (budget: n boxes open)"``."""
        if self.certified:
            return "certified"
        if self.counterexample is not None:
            pt = np.array2string(np.asarray(self.counterexample), precision=6, separator=", ")
            return (f"not certified (counterexample at x = {pt}, "
                    f"F = {self.counterexample_value:.6g} > tol = {self.tol:.3g})")
        return f"not certified (budget: {self.open_boxes} boxes open)"

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and floats (JSON-compatible).

        Returns
        -------
        dict
        """
        d = asdict(self)
        if self.counterexample is not None:
            d["counterexample"] = np.asarray(self.counterexample).tolist()
        d["label"] = self.label
        return d


# ---------------------------------------------------------------------------- helpers
def _lambda_max_upper(Hlo: NDArray[np.float64], Hhi: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
    """Upper bounds of ``λ_max`` over symmetric interval matrices, shape ``(k, n, n)``.

    ``λ_max(H_mid + E) <= λ_max(H_mid) + ||E||_2`` (Weyl) and ``||E||_2 <= ||H_rad||_2`` for
    ``|E| <= H_rad`` (Rohn: a nonnegative matrix dominates in spectral norm), plus a cushion
    ``8 n ε (||H_mid||_F + ||H_rad||_F)`` for the rounding of the two eigenvalue problems.
    """
    k, n, _ = Hlo.shape
    # The true Hessian is symmetric: both enclosures of H_ij = H_ji hold, so intersect them.
    lo = np.maximum(Hlo, np.swapaxes(Hlo, 1, 2))
    hi = np.minimum(Hhi, np.swapaxes(Hhi, 1, 2))
    with np.errstate(over="ignore", invalid="ignore"):
        mid = 0.5 * lo + 0.5 * hi
        # rounded up so that [mid − rad, mid + rad] ⊇ [lo, hi] despite the rounding of mid
        rad = np.nextafter(np.maximum(hi - mid, mid - lo), np.inf)
    # unbounded or empty enclosures (and overflow) give no bound: λ̄ = inf
    bad = (~(np.isfinite(mid) & np.isfinite(rad)).all(axis=(1, 2))) | (lo > hi).any(axis=(1, 2))
    mid = np.where(bad[:, None, None], 0.0, mid)
    rad = np.where(bad[:, None, None], 0.0, rad)
    lam_mid = np.linalg.eigvalsh(mid)[:, -1]
    lam_rad = np.linalg.eigvalsh(rad)[:, -1]
    cushion = 8 * n * _EPS * (np.linalg.norm(mid, axis=(1, 2)) + np.linalg.norm(rad, axis=(1, 2)))
    out = lam_mid + lam_rad + cushion
    return np.where(bad, np.inf, out)


def _sum_up(*terms: NDArray[np.float64]) -> NDArray[np.float64]:
    """``Σ terms`` rounded upward: each partial sum moved up as :func:`interval_eval`'s ``+``."""
    s = terms[0]
    for t in terms[1:]:
        s = round_up(s + t)
    return s


def _dist2(lo: NDArray[np.float64], hi: NDArray[np.float64]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(min, max)`` of ``|y|²`` over boxes (rows), rounded outward."""
    qlo, qhi = interval_square((lo, hi))  # the range of y_i², outward-rounded, per side
    dmin, dmax = qlo[:, 0], qhi[:, 0]
    for i in range(1, lo.shape[1]):
        dmin, dmax = round_down(dmin + qlo[:, i]), round_up(dmax + qhi[:, i])
    return dmin, dmax


def _mean_value_bound(Ghi, glo, ghi, lam, dlo, dhi) -> NDArray[np.float64]:
    """Upper bound of ``G(p) + ∇G(p)'d + ½ d' H d`` for ``d ∈ [dlo, dhi]`` (rows) and
    ``λ_max(H) <= lam``: the linear part by interval products, the quadratic part by
    ``½ lam min|d|²`` (``lam <= 0``) or ``½ lam max|d|²`` (``lam > 0``)."""
    with np.errstate(invalid="ignore", over="ignore"):
        lin = interval_mul((glo, ghi), (dlo, dhi))[1]  # max of each g_i d_i, rounded up
        dmin, dmax = _dist2(dlo, dhi)
        quad = round_up(0.5 * lam * np.where(lam <= 0, dmin, dmax))
        quad = np.where(np.isnan(quad), np.inf, quad)
        return _sum_up(np.broadcast_to(Ghi, quad.shape), *lin.T, quad)


# ---------------------------------------------------------------------------- certificate
def certify_decrease(plant, P: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike,
                     level: float, x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
                     *, tol: float | None = None, max_boxes: int = 200_000,
                     max_depth: int = 80, time_limit: float = 60.0, batch_size: int = 2048,
                     taylor: bool = True, time: Time = "discrete",
                     kappa: float | None = None) -> DecreaseCertificate:
    """Prove ``F(x) <= tol`` on ``Ω_level`` by branch and bound, or find ``x`` with ``F > tol``.

    ``F(x) = V_f(f(x, κ_f(x))) − V_f(x) + l(x, κ_f(x))`` is condition (ii) of eq. (9)
    (:func:`decrease_function`, nominal model), ``κ_f(x) = u_e + K (x − x_e)``,
    ``V_f = (x − x_e)' P (x − x_e)``, ``l = ||x − x_e||²_Q + ||κ_f(x) − u_e||²_R`` and
    ``Ω_β = {V_f(x) <= β}``. See the module docstring for the tests applied to each box.

    Parameters
    ----------
    plant : Plant
        Supplies the nominal model ``f`` and the default ``x_e``, ``u_e``.
    P, K, Q, R : array_like
        Terminal weight, local gain and stage weights.
    level : float
        β > 0: the level of ``Ω_β`` to certify (usually the designed α).
    x_e, u_e : array_like, optional
        Equilibrium; default the plant's.
    tol : float, optional
        The certified bound, ``F <= tol`` (absolute, >= 0). Default ``1e-12 · level``: the
        floating-point value of F carries rounding of order ``1e-16 · level`` (the search
        in :func:`terminal_level` uses ``vtol · α`` with ``vtol = 1e-14``).
    max_boxes : int
        Budget: boxes processed before giving up (then not certified, boxes open).
    max_depth : int
        Bisection depth after which a box is left open instead of split.
    time_limit : float
        Budget in seconds (checked between batches).
    batch_size : int
        Boxes evaluated per vectorized call of :func:`interval_eval`.
    taylor : bool
        Also try the mean-value form around each box's centre (test (c), ``p = centre``);
        without it the form around 0 is tried on every box.
    time : {"discrete", "continuous"}
        Passed to :func:`decrease_function` (continuous: ``(x − x_e)' P φ(x) − κ V_f``).
    kappa : float, optional
        Continuous time only.

    Returns
    -------
    DecreaseCertificate
        ``certified`` is True only if every box meeting the unit ball was certified.

    Raises
    ------
    ValueError
        For a non-positive level, negative tol or a bad budget.
    """
    t0 = _time.perf_counter()
    check_time(time)
    n, m = plant.nx, plant.nu
    P = as_weight(P, "P", n, definite=True)
    K = as_matrix(K, "K", (m, n))
    x_e = np.asarray(plant.x_e if x_e is None else as_vector(x_e, "x_e", n), float)
    u_e = np.asarray(plant.u_e if u_e is None else as_vector(u_e, "u_e", m), float)
    level = positive(level, "level")
    tol = 1e-12 * level if tol is None else float(tol)
    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol must be finite and >= 0, got {tol!r}")
    for name, v in (("max_boxes", max_boxes), ("max_depth", max_depth),
                    ("batch_size", batch_size)):
        if int(v) < 1:
            raise ValueError(f"{name} must be >= 1, got {v!r}")
    max_boxes, max_depth, batch_size = int(max_boxes), int(max_depth), int(batch_size)
    time_limit = positive(time_limit, "time_limit")
    settings = {"max_boxes": max_boxes, "max_depth": max_depth, "time_limit": time_limit,
                "batch_size": batch_size, "taylor": bool(taylor), "time": time}

    F = decrease_function(plant, P, K, Q, R, x_e, u_e, time, kappa)
    M = np.linalg.inv(np.linalg.cholesky(P)).T
    W = M.T @ P @ M
    # W ≈ I; its computed entries err by about 2n ε (|M|'|P||M|), the eigenvalue by n ε ||W||
    absW = np.abs(M).T @ np.abs(P) @ np.abs(M)
    lam_w = np.linalg.eigvalsh(0.5 * (W + W.T))[0] - 8 * n * _EPS * (
        np.linalg.norm(W) + np.linalg.norm(absW))
    if lam_w <= 0:
        raise ValueError("P is too ill-conditioned to whiten reliably (λ_min(M'PM) <= 0)")
    s = float(np.sqrt(level / lam_w)) * (1 + 4 * _EPS)

    y = ca.SX.sym("y", n)
    G = F(ca.DM(x_e) + s * ca.mtimes(ca.DM(M), y))
    G_fn = ca.Function("G", [y], [G])
    # The mean-value forms need G twice differentiable: off for graphs with kinks or jumps.
    smooth = not any(G_fn.instruction_id(i) in _NONSMOOTH for i in range(G_fn.n_instructions()))
    taylor = bool(taylor) and smooth
    settings["mean_value"] = smooth
    H, g = ca.hessian(G, y)
    Gg_fn = ca.Function("G_grad", [y], [G, g])
    H_fn = ca.Function("G_hess", [y], [ca.densify(H)])

    def value_and_grad(pts):  # sound enclosures of G and ∇G at points (rows)
        (Glo, Ghi), (glo, ghi) = interval_eval(Gg_fn, [pts.T], [pts.T])
        return Glo[0], Ghi[0], glo.T, ghi.T

    def hessian_bound(lo, hi):
        Hlo, Hhi = interval_eval(H_fn, [lo.T], [hi.T])[0]
        k = lo.shape[0]
        # densify(H) nonzeros are column-major; symmetric intersection makes order moot
        return _lambda_max_upper(Hlo.T.reshape(k, n, n), Hhi.T.reshape(k, n, n))

    if smooth:
        _, G0hi, g0lo, g0hi = value_and_grad(np.zeros((1, n)))

    def mean_value_bounds(blo, bhi, cen):
        """Bounds of test (c) around 0 and around ``cen`` (``inf`` where not tried)."""
        nb = blo.shape[0]
        b0, bc = np.full(nb, np.inf), np.full(nb, np.inf)
        if not smooth:
            return b0, bc
        hlo, hhi = np.minimum(blo, 0.0), np.maximum(bhi, 0.0)
        # The form around 0 pays only where hull(B ∪ {0}) is not much larger than B; with
        # the Taylor form on, the far boxes are left to it (their hull spans most of the ball).
        near0 = ((hhi - hlo) <= 4 * (bhi - blo)).all(axis=1) if taylor else np.ones(nb, bool)
        i0 = np.flatnonzero(near0)
        ic = np.arange(nb) if taylor else np.zeros(0, int)
        # one interval sweep of the Hessian graph for both forms
        lam = hessian_bound(np.vstack([hlo[i0], blo[ic]]), np.vstack([hhi[i0], bhi[ic]]))
        b0[i0] = _mean_value_bound(G0hi, np.broadcast_to(g0lo, (i0.size, n)),
                                   np.broadcast_to(g0hi, (i0.size, n)), lam[:i0.size],
                                   blo[i0], bhi[i0])
        if taylor:
            _, Gchi, gclo, gchi = value_and_grad(cen)
            # y − cen rounded outward: exact while a side has been halved < 53 times, but
            # max_depth allows more (a point of B all the same, so the hull B still holds ξ)
            bc = _mean_value_bound(Gchi, gclo, gchi, lam[i0.size:], round_down(blo - cen),
                                   round_up(bhi - cen))
        return b0, bc

    def in_omega(Y):
        """Points of Ω_level (rows, x coordinates) from y candidates of the unit ball."""
        D = s * (Y @ M.T)
        V = np.einsum("ij,jk,ik->i", D, P, D)
        shrink = np.where(V > level, np.sqrt(level / np.maximum(V, 1e-300)) * (1 - 1e-12), 1.0)
        X = x_e + D * shrink[:, None]
        return X

    lo = -np.ones((1, n))
    hi = np.ones((1, n))
    prio = np.array([np.inf])
    depth = np.zeros(1, int)
    counts = {"processed": 0, "value": 0, "hessian": 0, "taylor": 0, "discarded": 0,
              "bisected": 0}
    worst_cert = -np.inf
    dead_ub = []  # upper bounds of the boxes at max_depth: open for good
    open_ub = np.array([np.inf])  # best known upper bound of each open box
    cex, cex_val, max_depth_seen = None, None, 0

    while lo.shape[0] and counts["processed"] < max_boxes:
        if _time.perf_counter() - t0 > time_limit:
            break
        k = min(batch_size, max_boxes - counts["processed"], lo.shape[0])
        # highest sampled F first: a counterexample, if any, is met early
        sel = np.argpartition(-prio, k - 1)[:k] if k < lo.shape[0] else np.arange(lo.shape[0])
        rest = np.ones(lo.shape[0], bool)
        rest[sel] = False
        blo, bhi, bd = lo[sel], hi[sel], depth[sel]
        lo, hi, prio, depth, open_ub = lo[rest], hi[rest], prio[rest], depth[rest], open_ub[rest]
        counts["processed"] += k
        max_depth_seen = max(max_depth_seen, int(bd.max()))

        # (a) boxes missing the unit ball
        dmin, _ = _dist2(blo, bhi)
        keep = dmin <= 1.0
        counts["discarded"] += int(np.count_nonzero(~keep))
        blo, bhi, bd = blo[keep], bhi[keep], bd[keep]
        if not blo.shape[0]:
            continue

        # (b) natural interval extension
        ub = interval_eval(G_fn, [blo.T], [bhi.T])[0][1][0]
        ub = np.where(np.isnan(ub), np.inf, ub)
        by_value = ub <= tol
        counts["value"] += int(np.count_nonzero(by_value))
        if by_value.any():
            worst_cert = max(worst_cert, float(ub[by_value].max()))
        todo = ~by_value
        blo, bhi, bd, ub = blo[todo], bhi[todo], bd[todo], ub[todo]
        if not blo.shape[0]:
            continue

        # (c) mean-value forms around 0 and around the box centre
        cen = 0.5 * (blo + bhi)  # a point of B (exact until a side is halved 53 times)
        b0, bc = mean_value_bounds(blo, bhi, cen)
        by_h = b0 <= tol
        by_t = (bc <= tol) & ~by_h
        bound = np.minimum(ub, np.minimum(b0, bc))
        cert = by_h | by_t
        counts["hessian"] += int(np.count_nonzero(by_h))
        counts["taylor"] += int(np.count_nonzero(by_t))
        if cert.any():
            worst_cert = max(worst_cert, float(bound[cert].max()))
        todo = ~cert
        blo, bhi, bd, bound, cen = blo[todo], bhi[todo], bd[todo], bound[todo], cen[todo]
        if not blo.shape[0]:
            continue

        # (d) a point of B ∩ Ω: the centre if it lies in the ball, else B's point nearest 0
        near = np.clip(0.0, blo, bhi)
        cand = np.where((np.einsum("ij,ij->i", cen, cen) <= 1.0)[:, None], cen, near)
        X = in_omega(cand)
        vals = np.asarray(F(X.T)).ravel()
        j = int(np.argmax(vals))
        if vals[j] > tol:
            cex, cex_val = X[j].copy(), float(vals[j])
            lo, hi = np.vstack([lo, blo]), np.vstack([hi, bhi])
            open_ub = np.concatenate([open_ub, bound])
            break
        deep = bd >= max_depth
        if deep.any():
            dead_ub.append(bound[deep])
            blo, bhi, bd, bound, vals = (blo[~deep], bhi[~deep], bd[~deep], bound[~deep],
                                         vals[~deep])
        # bisect along the widest side
        counts["bisected"] += blo.shape[0]
        ax = np.argmax(bhi - blo, axis=1)
        rows = np.arange(blo.shape[0])
        split = 0.5 * (blo[rows, ax] + bhi[rows, ax])
        lhi, rlo = bhi.copy(), blo.copy()
        lhi[rows, ax] = split
        rlo[rows, ax] = split
        lo = np.vstack([lo, blo, rlo])
        hi = np.vstack([hi, lhi, bhi])
        prio = np.concatenate([prio, vals, vals])
        depth = np.concatenate([depth, bd + 1, bd + 1])
        open_ub = np.concatenate([open_ub, bound, bound])

    n_dead = sum(a.shape[0] for a in dead_ub)
    n_open = int(lo.shape[0]) + n_dead
    all_ub = np.concatenate([open_ub] + dead_ub) if n_open else np.zeros(0)
    certified = n_open == 0 and cex is None
    settings["whitening_scale"] = s
    return DecreaseCertificate(
        certified=bool(certified), level=float(level), tol=float(tol),
        n_boxes_processed=counts["processed"], n_boxes_certified_by_value=counts["value"],
        n_boxes_certified_by_hessian=counts["hessian"],
        n_boxes_certified_by_taylor=counts["taylor"], n_discarded=counts["discarded"],
        n_bisected=counts["bisected"],
        open_boxes=n_open, n_depth_limited=n_dead, worst_upper_bound=float(worst_cert),
        worst_open_bound=float(all_ub.max()) if n_open else None,
        counterexample=cex, counterexample_value=cex_val,
        max_depth_reached=max_depth_seen, seconds=_time.perf_counter() - t0,
        settings=settings)


def certify_terminal(terminal_set, plant, level: float | None = None,
                     **options: Any) -> DecreaseCertificate:
    """:func:`certify_decrease` for the ingredients of a :class:`TerminalSet`.

    Parameters
    ----------
    terminal_set : TerminalSet
        Supplies P, K, Q, R, x_e, u_e, time and κ.
    plant : Plant
        The plant it was designed for (its nominal model enters F).
    level : float, optional
        Level to certify; default the set's α.
    **options
        tol, max_boxes, max_depth, time_limit, batch_size, taylor.

    Returns
    -------
    DecreaseCertificate
    """
    T = terminal_set
    return certify_decrease(plant, T.P, T.K, T.Q, T.R, T.alpha if level is None else level,
                            T.x_e, T.u_e, time=T.time, kappa=T.kappa, **options)


__all__ = ["DecreaseCertificate", "certify_decrease", "certify_terminal"]
