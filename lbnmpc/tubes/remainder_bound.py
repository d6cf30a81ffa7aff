"""The bound of the linearization remainder ``r`` of the error dynamics over a region.

``r(x̄, ū, e) = f(x̄ + e, ū + K_tube e) − f(x̄, ū) − A_K e`` (f the nominal model,
``A_K = A + B K_tube`` at the equilibrium) is the term the linear error dynamics leave
out; :mod:`lbnmpc.tubes.remainder` explains why the sound tube needs a box ``R ∋ r`` and
iterates this bound to its fixed point over the gaps ``E_j``. Here: a box enclosing r over
``x̄ ∈ X, ū ∈ U, e ∈ E`` for one gap box E (:func:`bound_remainder`), the search that
computes it (``RemainderSearch``, reused across the fixed-point iterations), and
fresh samples of r alone (:func:`sample_remainder`).

Methods for the bound of r (per component and side):

* ``"optimize"``: dense sampling (the gaps at vertices of their hull) plus multistart
  IPOPT — a sampled/optimized bound, evidence and not a certificate;
* ``"sample"``: sampling only;
* ``"interval"``: certified, by the mean-value form
  ``r = (∫_0^1 J(x̄ + s e, ū + s K_tube e) ds − A_K) e`` with ``J = ∂f/∂x + ∂f/∂u K_tube``:
  the interval enclosure of J over each sub-box of ``X × U`` (widened by the gap box)
  minus ``A_K``, times the gap box, with branch and bound over ``X × U``. This is the
  linear-differential-inclusion bound; it is outer (conservative) and sound with the
  outward-rounded interval arithmetic of :mod:`lbnmpc.tubes.interval`.

Components of f that are affine in ``(x, u)`` (e.g. ``q+ = q + Ts q̇``) have r ≡ 0 and
get exactly 0 (detected structurally).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._batch import BatchEval
from .._validate import as_matrix, positive
from ..plant import Plant
from ..sets import Box

_EPS = np.finfo(float).eps
_CHUNK = 8192


def deprecated_remainder(obj: Any, cls: str) -> Box:
    """``obj.remainder``, warning that ``cls.R`` is its deprecated name."""
    warnings.warn(f"{cls}.R is deprecated: use {cls}.remainder (R is the input weight "
                  f"everywhere else in lbnmpc)", DeprecationWarning, stacklevel=3)
    return obj.remainder


@dataclass(frozen=True, eq=False)
class RemainderBound:
    """A box enclosing ``r(x̄, ū, e)`` over ``X × U × E`` (see the module docstring).

    Attributes
    ----------
    remainder : Box
        The bound (without margin). Formerly ``R`` (deprecated: R is the input weight
        everywhere else).
    method : {"optimize", "sample", "interval"}
    certified : bool
        True for ``"interval"``: R provably encloses r (outward-rounded interval
        arithmetic, mean-value form); otherwise sampled/optimized evidence.
    sampled_lo, sampled_hi : ndarray
        Componentwise extremes over the samples (attained values).
    n_samples : int
    n_boxes : int
        Sub-boxes of ``X × U`` in the final interval enclosure (0 otherwise).
    affine_rows : tuple of int
        Components where f is affine in ``(x, u)``: r ≡ 0 there.
    seconds : float
    """

    remainder: Box
    method: str
    certified: bool
    sampled_lo: NDArray[np.float64]
    sampled_hi: NDArray[np.float64]
    n_samples: int
    n_boxes: int
    affine_rows: tuple[int, ...]
    seconds: float

    @property
    def R(self) -> Box:
        """Deprecated alias of :attr:`remainder`."""
        return deprecated_remainder(self, "RemainderBound")


def remainder_function(plant: Plant, A_K: ArrayLike, K_tube: ArrayLike) -> ca.Function:
    """``r(x̄, ū, e) = f(x̄ + e, ū + K_tube e) − f(x̄, ū) − A_K e`` as a CasADi Function
    (f the nominal model).

    Parameters
    ----------
    plant : Plant
        The nominal model.
    A_K, K_tube : array_like
        The closed-loop error matrix and the tube gain.

    Returns
    -------
    casadi.Function
    """
    nx, nu = plant.nx, plant.nu
    A_K = as_matrix(A_K, "A_K", (nx, nx))
    K_tube = as_matrix(K_tube, "K_tube", (nu, nx))
    xb, ub, e = ca.SX.sym("xbar", nx), ca.SX.sym("ubar", nu), ca.SX.sym("e", nx)
    r = (plant.f_nominal(xb + e, ub + ca.mtimes(ca.DM(K_tube), e)) - plant.f_nominal(xb, ub)
         - ca.mtimes(ca.DM(A_K), e))
    return ca.Function("remainder", [xb, ub, e], [r], ["xbar", "ubar", "e"], ["r"])


def _closed_loop_jacobian(plant: Plant, K_tube: NDArray[np.float64]
                          ) -> tuple[ca.Function, list[int]]:
    """``J(x, u) = ∂f/∂x + ∂f/∂u K_tube`` as an SX function, and the rows of f that are
    affine in ``(x, u)`` (J constant there, so r ≡ 0)."""
    x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u", plant.nu)
    fx = plant.f_nominal(x, u)
    J = ca.jacobian(fx, x) + ca.mtimes(ca.jacobian(fx, u), ca.DM(K_tube))
    v = ca.vertcat(x, u)
    affine = [i for i in range(plant.nx) if not ca.depends_on(J[i, :], v)]
    return ca.Function("J_cl", [x, u], [ca.densify(J)]), affine



class RemainderSearch:
    """The bound of r over ``X × U × E`` for any gap box E; the sampler's points in
    ``X × U``, the NLP and the Jacobian function are built once and reused across the
    fixed-point iterations."""

    def __init__(self, plant: Plant, A_K, K_tube, X: Box, U: Box, n_samples: int,
                 n_starts: int, seed: int, max_boxes: int) -> None:
        self.plant, self.X, self.U = plant, X, U
        self.A_K = np.asarray(A_K, float)
        self.K = np.asarray(K_tube, float)
        self.rfun = remainder_function(plant, self.A_K, self.K)
        self.J, self.affine = _closed_loop_jacobian(plant, self.K)
        self.live = [i for i in range(plant.nx) if i not in self.affine]
        self.rng = np.random.default_rng(seed)
        nx, nu = plant.nx, plant.nu
        n = int(n_samples)
        self.xs = self.rng.uniform(X.lb, X.ub, (n, nx))
        self.us = self.rng.uniform(U.lb, U.ub, (n, nu))
        n_corner = min(n // 4, 2 ** (nx + nu))
        if n_corner:
            bits = self.rng.random((n_corner, nx + nu)) < 0.5
            self.xs[:n_corner] = np.where(bits[:, :nx], X.lb, X.ub)
            self.us[:n_corner] = np.where(bits[:, nx:], U.lb, U.ub)
        self.signs = self.rng.random((n, nx))
        self.n_starts = int(n_starts)
        self.max_boxes = int(max_boxes)
        self._nlp = None
        # One mapped function on numpy buffers for every batch of every iteration (the DM
        # conversion of 20000 x 24 samples per iteration cost more than evaluating r).
        # The linear parts K_tube e and A_K e are dense products: written out in SX they
        # are nx (nx + nu) scalar operations a point, nine tenths of r at nx = 48, so
        # the batch evaluates f's difference only and numpy's matmul does them.
        xb, ub = ca.SX.sym("xbar", nx), ca.SX.sym("ubar", nu)
        e, v = ca.SX.sym("e", nx), ca.SX.sym("v", nu)
        df = ca.Function("f_difference", [xb, ub, e, v],
                         [plant.f_nominal(xb + e, ub + v) - plant.f_nominal(xb, ub)])
        self._batch = BatchEval(df, min(_CHUNK, max(n, 1)))

    def _eval(self, xs, us, es) -> NDArray[np.float64]:
        es = np.asarray(es, float)
        return self._batch(xs, us, es, es @ self.K.T)[0] - es @ self.A_K.T

    def sample(self, E: Box) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Extremes of r over the samples; the gaps at vertices of E (where the
        first-order term peaks) for half the points, uniform in E for the rest."""
        n = self.xs.shape[0]
        es = np.where(self.signs < 0.5, E.lb, E.ub)
        half = n // 2
        es[half:] = E.lb + self.signs[half:] * (E.ub - E.lb)
        r = self._eval(self.xs, self.us, es)
        r[:, self.affine] = 0.0
        ilo, ihi = np.argmin(r, axis=0), np.argmax(r, axis=0)
        self._last = (es, ilo, ihi)
        return r.min(axis=0), r.max(axis=0)

    def optimize(self, E: Box, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
        """Multistart IPOPT on each live component and side, from the best samples."""
        plant = self.plant
        nx, nu = plant.nx, plant.nu
        if self._nlp is None:
            v = ca.SX.sym("v", 2 * nx + nu)
            d = ca.SX.sym("d", nx)
            r = self.rfun(v[:nx], v[nx:nx + nu], v[nx + nu:])
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                    "ipopt.max_iter": 100, "ipopt.tol": 1e-10}
            self._nlp = ca.nlpsol("remainder_bound", "ipopt",
                                  {"x": v, "p": d, "f": -ca.dot(d, r)}, opts)
        es, ilo, ihi = self._last
        lbv = np.concatenate([self.X.lb, self.U.lb, E.lb])
        ubv = np.concatenate([self.X.ub, self.U.ub, E.ub])
        lo, hi = lo.copy(), hi.copy()
        for i in self.live:
            for sign, k0 in ((1.0, ihi[i]), (-1.0, ilo[i])):
                d = np.zeros(nx)
                d[i] = sign
                starts = [np.concatenate([self.xs[k0], self.us[k0], es[k0]])]
                for _ in range(self.n_starts - 1):
                    starts.append(self.rng.uniform(lbv, ubv))
                for v0 in starts:
                    try:
                        sol = self._nlp(x0=v0, lbx=lbv, ubx=ubv, p=d)
                    except RuntimeError:
                        continue
                    v = np.clip(np.asarray(sol["x"]).ravel(), lbv, ubv)
                    rv = self.rfun(v[:nx], v[nx:nx + nu], v[nx + nu:])
                    val = float(np.asarray(rv).ravel()[i])
                    if sign > 0:
                        hi[i] = max(hi[i], val)
                    else:
                        lo[i] = min(lo[i], val)
        return lo, hi

    def interval(self, E: Box, lo_att: NDArray, hi_att: NDArray, rtol: float
                 ) -> tuple[NDArray, NDArray, int]:
        """Certified enclosure of r over ``X × U × E`` (mean-value form, branch and
        bound over ``X × U``); ``lo_att``, ``hi_att`` are attained values for pruning."""
        from .interval import interval_eval

        plant = self.plant
        nx = plant.nx
        # ξ = x̄ + s e, s ∈ [0, 1]: the segment from x̄ lies in x̄ ⊕ conv({0}, E).
        elo, ehi = np.minimum(E.lb, 0.0), np.maximum(E.ub, 0.0)
        # K_tube e over the box: each term at its extreme end, summed; then a cushion of
        # nu ulps of the summed magnitudes for the rounding of the products and the sum.
        ka, kb = self.K * elo, self.K * ehi
        kmag = np.maximum(np.abs(ka), np.abs(kb)).sum(axis=1)
        kelo = np.nextafter(np.minimum(ka, kb).sum(axis=1) - nx * _EPS * kmag, -np.inf)
        kehi = np.nextafter(np.maximum(ka, kb).sum(axis=1) + nx * _EPS * kmag, np.inf)
        lb0 = np.concatenate([self.X.lb, self.U.lb])
        ub0 = np.concatenate([self.X.ub, self.U.ub])
        full = np.where(ub0 > lb0, ub0 - lb0, 1.0)
        lo, hi = lb0[:, None].copy(), ub0[:, None].copy()
        live = np.array(self.live, int)
        out_lo, out_hi = np.zeros(nx), np.zeros(nx)
        if live.size == 0:
            return out_lo, out_hi, 0
        dims = np.flatnonzero(ub0 > lb0)
        a_lo, a_hi = lo_att.copy(), hi_att.copy()
        # The enclosures of the boxes pruned so far (within rtol of the attained values):
        # r may still reach them there, so they stay part of the result.
        d_lo, d_hi = np.full(nx, np.inf), np.full(nx, -np.inf)
        while True:
            xl = np.nextafter(lo[:nx] + elo[:, None], -np.inf)
            xh = np.nextafter(hi[:nx] + ehi[:, None], np.inf)
            ul = np.nextafter(lo[nx:] + kelo[:, None], -np.inf)
            uh = np.nextafter(hi[nx:] + kehi[:, None], np.inf)
            with np.errstate(all="ignore"):
                (jl, jh), = interval_eval(self.J, [xl, ul], [xh, uh])
            # Dense column-major (nx*nx, B) -> (B, nx, nx) entries of J − A_K.
            B = lo.shape[1]
            jl = np.nextafter(jl.reshape(nx, nx, B).transpose(2, 1, 0) - self.A_K, -np.inf)
            jh = np.nextafter(jh.reshape(nx, nx, B).transpose(2, 1, 0) - self.A_K, np.inf)
            # Interval product with the gap box, per entry, then summed over columns; the
            # cushion covers one rounding per product and nx − 1 per sum (IEEE ops).
            p = np.stack([jl * E.lb, jl * E.ub, jh * E.lb, jh * E.ub])
            p = np.where(np.isnan(p), np.inf, p)
            mag = np.abs(p).max(axis=0).sum(axis=2)
            cushion = (nx + 1) * _EPS * mag
            plo = p.min(axis=0).sum(axis=2) - cushion
            phi = p.max(axis=0).sum(axis=2) + cushion
            blo, bhi = plo.min(axis=0), phi.max(axis=0)
            keep = np.zeros(B, bool)
            gap = 0.0
            for i in live:
                tol_i = rtol * max(abs(a_lo[i]), abs(a_hi[i]), 1e-300)
                keep |= (phi[:, i] > a_hi[i] + tol_i) | (plo[:, i] < a_lo[i] - tol_i)
                gap = max(gap, (bhi[i] - a_hi[i]) / max(tol_i, 1e-300),
                          (a_lo[i] - blo[i]) / max(tol_i, 1e-300))
            done = gap <= 1.0 or not keep.any() or dims.size == 0
            if done or 2 * int(keep.sum()) > self.max_boxes:
                out_lo[live] = np.minimum(np.minimum(blo[live], a_lo[live]), d_lo[live])
                out_hi[live] = np.maximum(np.maximum(bhi[live], a_hi[live]), d_hi[live])
                return out_lo, out_hi, B
            if not keep.all():
                d_lo = np.minimum(d_lo, plo[~keep].min(axis=0))
                d_hi = np.maximum(d_hi, phi[~keep].max(axis=0))
            # Attained values at the box centres (the gap at random vertices of E) raise
            # the pruning thresholds as the boxes shrink.
            self._tighten_attained(0.5 * (lo + hi), E, a_lo, a_hi)
            lo, hi = lo[:, keep], hi[:, keep]
            cols = np.arange(lo.shape[1])
            split = dims[np.argmax((hi[dims] - lo[dims]) / full[dims, None], axis=0)]
            cut = 0.5 * (lo[split, cols] + hi[split, cols])
            lo2, hi2 = lo.copy(), hi.copy()
            hi[split, cols] = cut
            lo2[split, cols] = cut
            lo, hi = np.hstack([lo, lo2]), np.hstack([hi, hi2])

    def _tighten_attained(self, mid, E: Box, a_lo, a_hi) -> None:
        """Raise the attained extremes ``a_lo``, ``a_hi`` (in place) with r at ``mid``."""
        nx = self.plant.nx
        es = np.where(self.rng.random((mid.shape[1], nx)) < 0.5, E.lb, E.ub)
        r = self._eval(mid[:nx].T, mid[nx:].T, es)
        live = self.live
        a_hi[live] = np.maximum(a_hi[live], r[:, live].max(axis=0))
        a_lo[live] = np.minimum(a_lo[live], r[:, live].min(axis=0))

    def bound(self, E: Box, method: str, rtol: float) -> RemainderBound:
        """The bound of r over ``X × U × E`` by ``method`` (see the module docstring)."""
        t0 = time.perf_counter()
        lo, hi = self.sample(E)
        s_lo, s_hi = lo.copy(), hi.copy()
        n_boxes = 0
        if method == "optimize":
            lo, hi = self.optimize(E, lo, hi)
        elif method == "interval":
            lo, hi, n_boxes = self.interval(E, lo, hi, rtol)
        lo[self.affine] = 0.0
        hi[self.affine] = 0.0
        return RemainderBound(remainder=Box(np.minimum(lo, 0.0), np.maximum(hi, 0.0)),
                              method=method,
                              certified=method == "interval", sampled_lo=s_lo, sampled_hi=s_hi,
                              n_samples=int(self.xs.shape[0]), n_boxes=int(n_boxes),
                              affine_rows=tuple(self.affine),
                              seconds=time.perf_counter() - t0)


def bound_remainder(plant: Plant, A_K: ArrayLike, K_tube: ArrayLike, X: Box, U: Box,
                    E: Box, *, method: str = "optimize", n_samples: int = 20000,
                    n_starts: int = 4, seed: int = 0, rtol: float = 0.05,
                    max_boxes: int = 20000) -> RemainderBound:
    """A box enclosing the remainder ``r(x̄, ū, e)`` over ``x̄ ∈ X, ū ∈ U, e ∈ E``.

    Parameters
    ----------
    plant : Plant
        Supplies the nominal model f.
    A_K : array_like, shape (nx, nx)
        ``A + B K_tube`` at the equilibrium.
    K_tube : array_like, shape (nu, nx)
        The tube (ancillary) gain.
    X, U : Box
        Where the nominal state and input may be.
    E : Box
        Where the gap e may be.
    method : {"optimize", "sample", "interval"}
        See the module docstring; only "interval" is certified.
    n_samples, n_starts, seed
        Sampling and IPOPT starts per component and side.
    rtol : float
        "interval": branch and bound stops when the enclosure is within ``rtol`` of the
        attained extremes (relative).
    max_boxes : int
        "interval": cap on live sub-boxes; the enclosure stays valid, only looser.

    Returns
    -------
    RemainderBound

    Raises
    ------
    ValueError
        If ``method`` is unknown.
    """
    if method not in ("optimize", "sample", "interval"):
        raise ValueError(f"method must be 'optimize', 'sample' or 'interval', got {method!r}")
    search = RemainderSearch(plant, A_K, K_tube, X, U, n_samples, n_starts, seed, max_boxes)
    return search.bound(E, method, positive(rtol, "rtol"))


def sample_remainder(plant: Plant, A_K: ArrayLike, K_tube: ArrayLike, X: Box, U: Box,
                     E: Box, n: int, seed: int = 0) -> NDArray[np.float64]:
    """Fresh samples of the remainder alone, ``r(x̄, ū, e)``, shape ``(n, nx)``: ``x̄`` in
    X, ``ū`` in U (a quarter at their corners), ``e`` in the box E (half at its vertices).

    A sound bound R has every sample in it — checked on its own, since the proof uses
    ``r ∈ R`` and W's margin would hide a too-small R in ``w + r ∈ W ⊕ R``.

    Parameters
    ----------
    plant : Plant
        The nominal model.
    A_K, K_tube : array_like
        The closed-loop error matrix and the tube gain.
    X, U, E : Box
        State, input and error boxes.
    n, seed : int
        Samples and random seed.

    Returns
    -------
    ndarray

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> from lbnmpc.sets import Box
    >>> p = pendulum()
    >>> A, B = p.jacobians()
    >>> K = np.array([[-1.0, -1.0]])
    >>> r = sample_remainder(p, A + B @ K, K, p.X.interval_hull(), p.U.interval_hull(),
    ...                      Box([-0.1, -0.1], [0.1, 0.1]), 100)
    >>> r.shape
    (100, 2)
    """
    rng = np.random.default_rng(seed)
    nx, nu = plant.nx, plant.nu
    xs = rng.uniform(X.lb, X.ub, (n, nx))
    us = rng.uniform(U.lb, U.ub, (n, nu))
    k = n // 4
    xs[:k] = np.where(rng.random((k, nx)) < 0.5, X.lb, X.ub)
    us[:k] = np.where(rng.random((k, nu)) < 0.5, U.lb, U.ub)
    es = rng.uniform(E.lb, E.ub, (n, nx))
    es[: n // 2] = np.where(rng.random((n // 2, nx)) < 0.5, E.lb, E.ub)
    F = remainder_function(plant, A_K, K_tube).map(n)
    return np.asarray(F(xs.T, us.T, es.T)).T


__all__ = ["RemainderBound", "bound_remainder", "remainder_function", "sample_remainder"]
