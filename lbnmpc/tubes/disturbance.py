"""The uncertainty bound ``W ⊇ {z(x, u)(θ - θ0) : x ∈ X, u ∈ U, θ ∈ Θ} ⊕ D``.

For component ``i`` the model error is ``w_i = Σ_j z_ij(x, u) Δθ_j`` with ``Δθ`` in a
box, so for fixed ``(x, u)`` its extremes are closed-form (each term at the end of its
interval chosen by the sign of ``z_ij``). What remains is a nonconvex maximization over
the box ``X × U``: dense sampling plus multistart IPOPT (the default), then a stated
relative safety margin. That is a *sampled/optimized* bound, not a certificate: a narrow peak
missed by every start and sample would be missed by W too. ``validate`` re-checks it
on fresh samples. ``method="interval"`` instead certifies the bound by interval
arithmetic on the CasADi graph of ``z`` with branch and bound over ``X × U``.

On request (``zonotope=True``) the same bounds along the principal axes of the sampled
errors give a parallelotope ``W_zonotope``: when the components of w are correlated (the
manipulator's velocity errors both come from one column of ``M(q)^-1``) it is far
smaller where it matters, e.g. in the directions of the tube gain's rows.

W here covers the parametric error and the plant's additive D; the linearization
remainder of the error dynamics is bounded on top of it by
:func:`lbnmpc.tubes.error_tube` (a fixed point over the tube), which ``design()`` runs
by default.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._batch import BatchEval
from .._validate import positive
from ..plant import Plant
from ..sets import Box, HPolytope, Zonotope, as_set

_CHUNK = 4096
_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True, eq=False)
class DisturbanceValidation:
    """Result of :meth:`DisturbanceBound.validate` on fresh samples.

    Attributes
    ----------
    n : int
        Samples drawn (half of the θ samples at vertices of Θ, where extremes lie).
    all_inside : bool
        Every sampled ``w`` lies in W.
    n_outside : int
        How many did not.
    worst_excess : float
        Largest distance outside W over all components (0 if all inside).
    sampled_lo, sampled_hi : ndarray
        Componentwise extremes of the samples.
    utilization : ndarray
        ``max |sampled extreme| / |W bound|`` per component (NaN where W is flat at 0):
        how much of W the samples use.
    all_inside_zonotope : bool or None
        Every sampled ``w`` lies in ``W_zonotope`` (None when there is none).
    """

    n: int
    all_inside: bool
    n_outside: int
    worst_excess: float
    sampled_lo: NDArray[np.float64]
    sampled_hi: NDArray[np.float64]
    utilization: NDArray[np.float64]
    all_inside_zonotope: bool | None = None


@dataclass(frozen=True, eq=False)
class DisturbanceBound:
    """Result of :func:`bound_disturbance`.

    Attributes
    ----------
    W : Box
        The bound to use: ``raw_bound`` widened by the margin, plus the plant's D.
    raw_bound : Box
        Best bound found for ``z(x,u)(θ-θ0)`` (max of samples and optimization),
        before margin and D.
    margin : float
        Relative safety margin: each side of ``raw_bound`` moved outward by
        ``margin * max(|lo_i|, |hi_i|)``.
    sampled_max : ndarray
        Largest sampled ``|w_i|`` per component (dense sampling only, no optimization).
    sampled_lo, sampled_hi : ndarray
        Componentwise extremes of the samples.
    n_samples, n_starts : int
        Samples of ``(x, u)`` and IPOPT starts per component and side.
    method : str
        "optimize" (sampling + multistart IPOPT), "sample" or "interval".
    X, U, theta_box : Box
        The regions the bound is over.
    D : Box or None
        The additive disturbance set added.
    seconds : float
        Wall time.
    """

    W: Box
    raw_bound: Box
    margin: float
    sampled_lo: NDArray[np.float64]
    sampled_hi: NDArray[np.float64]
    n_samples: int
    n_starts: int
    method: str
    X: Box
    U: Box
    theta_box: Box
    D: Box | None
    seconds: float
    gap: NDArray[np.float64] | None = None
    """For ``method="interval"``: certified bound minus the best value attained, per
    component and side (shape (2, nx): lower side, upper side)."""
    W_zonotope: Zonotope | None = None
    """A parallelotope bound (plus D) in the principal axes of the sampled errors, each
    axis bounded like the box; only with ``zonotope=True``. Much tighter than ``W`` when
    the components of w are correlated (the manipulator's two velocity errors are, at
    -0.99); use either."""
    zonotope_directions: NDArray[np.float64] | None = None
    """Orthonormal rows ``d_k`` of the parallelotope's axes."""
    zonotope_raw: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    """``(lo_k, hi_k)`` bounds of ``d_k'w`` before the margin."""

    @property
    def sampled_max(self) -> NDArray[np.float64]:
        """Largest sampled ``|w_i|`` per component: ``max(|sampled_lo|, |sampled_hi|)``."""
        return np.maximum(np.abs(self.sampled_lo), np.abs(self.sampled_hi))

    @property
    def certified(self) -> bool:
        """True for ``method="interval"``: ``raw_bound`` provably encloses the model error
        (interval arithmetic with outward rounding, :mod:`lbnmpc.tubes.interval`);
        otherwise it is sampled/optimized."""
        return self.method == "interval"

    def validate(self, plant: Plant, n: int = 10000, seed: int = 1) -> DisturbanceValidation:
        """Sample ``x ∈ X``, ``u ∈ U``, ``θ ∈ Θ``, ``d ∈ D`` afresh and check every
        ``w = z(x,u)(θ-θ0) + d`` lies in W (and in ``W_zonotope``).

        Parameters
        ----------
        plant : Plant
            The plant the bound is for.
        n, seed : int
            Samples and random seed.

        Returns
        -------
        DisturbanceValidation
        """
        n = int(n)
        w = sample_model_errors(plant, self.X, self.U, self.theta_box, self.D, n, seed)
        excess = np.maximum(w - self.W.ub, self.W.lb - w).max(axis=1)
        lo, hi = w.min(axis=0), w.max(axis=0)
        ref = np.maximum(np.abs(self.W.lb), np.abs(self.W.ub))
        with np.errstate(invalid="ignore", divide="ignore"):
            util = np.where(ref > 0, np.maximum(np.abs(lo), np.abs(hi)) / ref, np.nan)
        in_z = None
        if self.W_zonotope is not None:
            scale = float(np.abs(self.W_zonotope.G).sum(axis=1).max())
            in_z = bool(np.all(self.W_zonotope.contains(w, tol=1e-12 * max(scale, 1e-300))))
        return DisturbanceValidation(n=n, all_inside=bool(np.all(excess <= 0)),
                                     n_outside=int(np.sum(excess > 0)),
                                     worst_excess=float(max(excess.max(), 0.0)),
                                     sampled_lo=lo, sampled_hi=hi, utilization=util,
                                     all_inside_zonotope=in_z)


def sample_model_errors(plant: Plant, X: Box, U: Box, theta_box: Box, D: Box | None,
                        n: int, seed: int = 1) -> NDArray[np.float64]:
    """Fresh samples of the model error ``w = z(x,u)(θ − θ0) + d``, shape ``(n, nx)``.

    ``x``, ``u``, ``d`` uniform in their boxes; θ uniform in Θ for half the samples and
    at random corners of Θ (where the affine error is extreme) for the other half.

    Parameters
    ----------
    plant : Plant
        The model.
    X, U, theta_box : Box
        Where x, u and θ are drawn.
    D : Box or None
        Where d is drawn (None: d = 0).
    n, seed : int
        Samples and random seed.

    Returns
    -------
    ndarray
    """
    rng = np.random.default_rng(seed)
    xs = rng.uniform(X.lb, X.ub, (n, plant.nx))
    us = rng.uniform(U.lb, U.ub, (n, plant.nu))
    th = rng.uniform(theta_box.lb, theta_box.ub, (n, plant.ntheta))
    corner = rng.random((n // 2, plant.ntheta)) < 0.5
    th[: n // 2] = np.where(corner, theta_box.lb, theta_box.ub)
    w = np.einsum("kij,kj->ki", _regressor_batch(plant, xs, us), th - plant.theta_nominal)
    if D is not None:
        w = w + rng.uniform(D.lb, D.ub, (n, plant.nx))
    return w


def _as_region(value, default, name: str, dim: int) -> Box:
    value = default if value is None else value
    if value is None:
        raise ValueError(f"bound_disturbance needs {name}: the plant has none, pass one")
    S = as_set(value, name, dim)
    if isinstance(S, HPolytope):
        # Bounding over the interval hull only enlarges the region: still a valid W.
        try:
            S = S.interval_hull()
        except ValueError as exc:
            raise ValueError(f"{name} must be bounded to bound the model error over it: "
                             f"{exc}") from exc
    return S


class _Regressor:
    """``z(x, u)`` on many samples, kept as its structural nonzeros.

    ``z`` is mostly zero (the chain's row ``q̇_i`` depends on ``θ_i`` only: 12 nonzeros
    of 288 at nx = 24), so the samples keep only the ``nnz`` entries that can be nonzero,
    one :class:`~lbnmpc._batch.BatchEval` call for all of them; :meth:`row` rebuilds one
    row of ``z`` densely, so per-row arithmetic is that of the dense ``(n, nx, ntheta)``
    array, bit for bit, at ``1/nx`` of its memory and cost.
    """

    def __init__(self, plant: Plant) -> None:
        sp = plant.z.sparsity_out(0)
        self.nx, self.p = plant.nx, plant.ntheta
        self.rows = np.array(sp.row(), int)
        self.cols = np.array(sp.get_col(), int)
        self.live_rows = sorted(set(self.rows.tolist()))
        self._eval = BatchEval(plant.z, _CHUNK) if plant.ntheta else None

    def nonzeros(self, xs: NDArray[np.float64], us: NDArray[np.float64]
                 ) -> NDArray[np.float64]:
        """The nonzeros of ``z(x_k, u_k)``, shape ``(n, nnz)`` (column-major order)."""
        if self._eval is None:
            return np.zeros((xs.shape[0], 0))
        return self._eval(xs, us)[0]

    def dense(self, nz: NDArray[np.float64]) -> NDArray[np.float64]:
        """The full ``(n, nx, ntheta)`` array of the nonzeros ``nz``."""
        out = np.zeros((nz.shape[0], self.nx, self.p))
        out[:, self.rows, self.cols] = nz
        return out

    def row(self, nz: NDArray[np.float64], i: int) -> NDArray[np.float64]:
        """Row ``i`` of ``z`` at every sample, shape ``(n, ntheta)``."""
        out = np.zeros((nz.shape[0], self.p))
        q = np.flatnonzero(self.rows == i)
        out[:, self.cols[q]] = nz[:, q]
        return out

    def along(self, nz: NDArray[np.float64], d: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d' z`` at every sample, shape ``(n, ntheta)``. For ``d = ±e_i`` this is
        ``±`` :meth:`row` exactly (as the dense ``einsum`` with the unit vector was)."""
        live = np.flatnonzero(d)
        if live.size == 1 and abs(d[live[0]]) == 1.0:
            return d[live[0]] * self.row(nz, int(live[0]))
        out = np.zeros((nz.shape[0], self.p))
        for q in np.flatnonzero(d[self.rows]):
            out[:, self.cols[q]] += d[self.rows[q]] * nz[:, q]
        return out


def _regressor_batch(plant: Plant, xs: NDArray[np.float64], us: NDArray[np.float64],
                     reg: _Regressor | None = None) -> NDArray[np.float64]:
    """``z(x_k, u_k)`` for many samples, shape ``(n, nx, ntheta)``, one batched call (CasADi
    evaluates the whole batch in C, on numpy buffers)."""
    reg = _Regressor(plant) if reg is None else reg
    return reg.dense(reg.nonzeros(xs, us))


def _extremes(Z: NDArray[np.float64], dlo: NDArray[np.float64], dhi: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closed-form min and max of ``Z Δθ`` over the box ``Δθ ∈ [dlo, dhi]`` per sample."""
    a, b = Z * dlo, Z * dhi
    return np.minimum(a, b).sum(axis=-1), np.maximum(a, b).sum(axis=-1)


def _best_value(Zd: NDArray[np.float64], dlo: NDArray[np.float64], dhi: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """``max_{Δθ ∈ [dlo, dhi]} Zd Δθ`` per row of ``Zd`` (rows of ``d'z``): each term at
    its better end."""
    return np.maximum(Zd * dlo, Zd * dhi).sum(axis=-1)


def bound_disturbance(plant: Plant, X=None, U=None, theta_box=None, margin: float = 0.05,
                      method: str = "auto", n_samples: int = 20000, n_starts: int = 8,
                      seed: int = 0, interval_rtol: float = 1e-3,
                      interval_max_boxes: int = 20000, zonotope: bool = False
                      ) -> DisturbanceBound:
    """A box ``W ⊇ {z(x,u)(θ - θ0) : x ∈ X, u ∈ U, θ ∈ Θ} ⊕ D`` (and a parallelotope).

    Parameters
    ----------
    plant : Plant
        Supplies ``z``, θ0 and the defaults below.
    X, U : Box, HPolytope or (lower, upper), optional
        Regions the loop visits (default ``plant.X``, ``plant.U``). Smaller regions give
        a smaller W — this is the main design knob. An HPolytope is replaced by its
        interval hull (a larger region, so W stays valid).
    theta_box : Box or (lower, upper), optional
        Where θ may be (default ``plant.theta_box``).
    margin : float
        Relative safety margin (>= 0): each side moved outward by ``margin`` times the
        component's largest magnitude.
    method : {"auto", "optimize", "sample", "interval"}
        "optimize" (= "auto"): dense sampling, then multistart IPOPT per component and
        side over ``X × U × Θ`` (one NLP built once, the direction a parameter), starting
        from the best sample and ``n_starts - 1`` random points. "sample": sampling only.
        "interval": a certificate — interval arithmetic on the CasADi graph of ``z``
        over sub-boxes of ``X × U``, bisected (only along the variables the component
        depends on) until the enclosure is within ``interval_rtol`` of the best sampled
        value or ``interval_max_boxes`` is reached; the bound is the enclosure.
    n_samples : int
        Uniform samples of ``(x, u)``; the θ-extremes are exact for each sample.
    n_starts : int
        IPOPT starts per component and side.
    seed : int
        Random seed.
    interval_rtol : float
        Relative gap at which branch and bound stops (method="interval").
    interval_max_boxes : int
        Cap on live boxes per component and side (method="interval"); the enclosure is
        valid whenever it stops, only less tight.
    zonotope : bool
        Also compute :attr:`DisturbanceBound.W_zonotope` (same method, one more bound per
        principal axis and side: about as costly again as the box). Off by default
        because :func:`~lbnmpc.design.design` uses the box W only; ask for it to build
        tubes by hand (:func:`~lbnmpc.tubes.reachable_tube` accepts a zonotope).

    Returns
    -------
    DisturbanceBound
        W, W_zonotope and the diagnostics. With "optimize"/"sample" the bound is
        sampled/optimized, not a certificate (see :meth:`DisturbanceBound.validate`);
        with "interval" it is certified (``certified=True``), margin on top.

    Raises
    ------
    ValueError, TypeError
        A bad ``method``, ``n_samples``, ``n_starts`` or ``theta_box`` (none, or not a box).

    Notes
    -----
    Components whose row of ``z`` is structurally zero (no dependence on θ, e.g.
    the position rows of an Euler-discretized mechanical model) get exactly 0.
    """
    t0 = time.perf_counter()
    margin = positive(margin, "margin", allow_zero=True)
    if method not in ("auto", "optimize", "sample", "interval"):
        raise ValueError(f"method must be 'auto', 'optimize', 'sample' or 'interval', got "
                         f"{method!r}")
    method = "optimize" if method == "auto" else method
    n_samples = int(n_samples)
    n_starts = int(n_starts)
    if n_samples < 1 or n_starts < 1:
        raise ValueError("n_samples and n_starts must be >= 1")
    nx, nu, p = plant.nx, plant.nu, plant.ntheta
    Xb = _as_region(X, plant.X, "X", nx)
    Ub = _as_region(U, plant.U, "U", nu)
    if theta_box is None and plant.theta_box is None:
        raise ValueError("bound_disturbance needs theta_box: the plant has none, pass one")
    Tb = as_set(plant.theta_box if theta_box is None else theta_box, "theta_box", p)
    if not isinstance(Tb, Box):
        raise TypeError("theta_box must be a Box or a (lower, upper) pair")
    dlo, dhi = Tb.lb - plant.theta_nominal, Tb.ub - plant.theta_nominal

    rng = np.random.default_rng(seed)
    xs = rng.uniform(Xb.lb, Xb.ub, (n_samples, nx))
    us = rng.uniform(Ub.lb, Ub.ub, (n_samples, nu))
    # Corners of X × U often carry the extremes of polynomial-like regressors.
    n_corner = min(n_samples // 4, 2 ** (nx + nu))
    if n_corner:
        bits = rng.random((n_corner, nx + nu)) < 0.5
        xs[:n_corner] = np.where(bits[:, :nx], Xb.lb, Xb.ub)
        us[:n_corner] = np.where(bits[:, nx:], Ub.lb, Ub.ub)
    reg = _Regressor(plant)
    Znz = reg.nonzeros(xs, us)
    live_rows = reg.live_rows if p else []
    # Rows of z that are structurally zero have w_i ≡ 0: only the live rows are sampled.
    sampled_lo, sampled_hi = np.zeros(nx), np.zeros(nx)
    for i in live_rows:
        lo_i, hi_i = _extremes(reg.row(Znz, i), dlo, dhi)
        sampled_lo[i], sampled_hi[i] = lo_i.min(), hi_i.max()

    search = _Search(plant, Xb, Ub, dlo, dhi, xs, us, reg, Znz, method, n_starts, rng,
                     interval_rtol, int(interval_max_boxes))
    lo, hi = np.zeros(nx), np.zeros(nx)
    gap = np.zeros((2, nx)) if method == "interval" else None
    for i in live_rows:
        e = np.zeros(nx)
        e[i] = 1.0
        hi[i], g_hi = search.max_along(e)
        m, g_lo = search.max_along(-e)
        lo[i] = -m
        if gap is not None:
            gap[:, i] = (g_lo, g_hi)
    raw = Box(lo, hi)
    pad = margin * np.maximum(np.abs(lo), np.abs(hi))
    wl, wh = lo - pad, hi + pad
    D = plant.D
    if D is not None:
        wl, wh = wl + D.lb, wh + D.ub
    Wz, dirs, zlo, zhi = None, None, None, None
    if zonotope and live_rows:
        dirs = _principal_directions(reg, Znz, dlo, dhi, live_rows, nx, rng)
        zlo, zhi = np.empty(len(dirs)), np.empty(len(dirs))
        for k, d in enumerate(dirs):
            zhi[k] = search.max_along(d)[0]
            zlo[k] = -search.max_along(-d)[0]
        zpad = margin * np.maximum(np.abs(zlo), np.abs(zhi))
        a, b = zlo - zpad, zhi + zpad
        # {w ∈ span(dirs) : a_k <= d_k'w <= b_k} with orthonormal d_k is this parallelotope.
        Wz = Zonotope(dirs.T @ (0.5 * (a + b)), dirs.T * (0.5 * (b - a)))
        if D is not None:
            Wz = Wz + D
    return DisturbanceBound(
        W=Box(wl, wh), raw_bound=raw, margin=margin, sampled_lo=sampled_lo,
        sampled_hi=sampled_hi, n_samples=n_samples,
        n_starts=n_starts if method == "optimize" else 0, method=method, X=Xb, U=Ub,
        theta_box=Tb, D=D, seconds=time.perf_counter() - t0,
        gap=gap, W_zonotope=Wz,
        zonotope_directions=dirs, zonotope_raw=None if dirs is None else (zlo, zhi))


def _principal_directions(reg, Znz, dlo, dhi, live_rows, nx, rng) -> NDArray[np.float64]:
    """Orthonormal directions (rows) spanning the live rows, along the principal axes of
    sampled model errors (Δθ at random vertices of its box, where the extremes are)."""
    corner = rng.random((Znz.shape[0], reg.p)) < 0.5
    th = np.where(corner, dlo, dhi)
    w = np.stack([np.einsum("kj,kj->k", reg.row(Znz, i), th) for i in live_rows], axis=1)
    w = w - w.mean(axis=0)
    _, vecs = np.linalg.eigh(w.T @ w)
    dirs = np.zeros((len(live_rows), nx))
    dirs[:, live_rows] = vecs[:, ::-1].T
    return dirs


class _Search:
    """``max_{x ∈ X, u ∈ U, Δθ} d' z(x, u) Δθ`` for any direction ``d``, by the chosen
    method; the NLP is built once and reused for every direction and start."""

    def __init__(self, plant, Xb, Ub, dlo, dhi, xs, us, reg, Znz, method, n_starts, rng,
                 rtol, max_boxes):
        self.plant, self.Xb, self.Ub, self.dlo, self.dhi = plant, Xb, Ub, dlo, dhi
        self.xs, self.us, self.reg, self.Znz = xs, us, reg, Znz
        self.method, self.n_starts, self.rng = method, n_starts, rng
        self.rtol, self.max_boxes = rtol, max_boxes
        self._nlp = None
        self._deps = None

    def _value(self, Zd: NDArray[np.float64]) -> NDArray[np.float64]:
        return _best_value(Zd, self.dlo, self.dhi)

    def max_along(self, d: NDArray[np.float64]) -> tuple[float, float]:
        """Bound of ``max d'w`` and (interval only) its gap to the best attained value."""
        plant = self.plant
        nx, nu, p = plant.nx, plant.nu, plant.ntheta
        vals = self._value(self.reg.along(self.Znz, d))
        best = float(vals.max())
        if self.method == "interval":
            if self._deps is None:
                self._deps = _dependencies(plant)
            dims = np.unique(np.concatenate(
                [self._deps[i] for i in np.flatnonzero(d)] + [np.zeros(0, int)]))
            bound, attained = _branch_and_bound(plant, d, self.Xb, self.Ub, self.dlo,
                                                self.dhi, dims, best, self.rtol,
                                                self.max_boxes, self.reg)
            return bound, bound - attained
        if self.method != "optimize":
            return best, 0.0
        if self._nlp is None:
            self._nlp = _build_nlp(plant, self.Xb, self.Ub, self.dlo, self.dhi)
        solver, lbv, ubv = self._nlp
        k = int(np.argmax(vals))
        starts = [np.concatenate([self.xs[k], self.us[k]])]
        for _ in range(self.n_starts - 1):
            starts.append(np.concatenate([self.rng.uniform(self.Xb.lb, self.Xb.ub),
                                          self.rng.uniform(self.Ub.lb, self.Ub.ub)]))
        for xu in starts:
            dz = d @ plant.regressor(xu[:nx], xu[nx:])
            v = _solve(solver, np.concatenate([xu, np.where(dz >= 0, self.dhi, self.dlo)]),
                       lbv, ubv, d)
            if v is None:
                continue
            xv = np.clip(v[:nx], self.Xb.lb, self.Xb.ub)
            uv = np.clip(v[nx:nx + nu], self.Ub.lb, self.Ub.ub)
            # Re-evaluate at the solver's (x, u) with the exact best Δθ: never below it.
            best = max(best, float(self._value((d @ plant.regressor(xv, uv)).reshape(1, p))[0]))
        return best, 0.0


def _build_nlp(plant: Plant, Xb: Box, Ub: Box, dlo, dhi):
    """One NLP ``max d' z(x,u) Δθ`` over the box, the direction ``d`` a parameter, so the
    same solver serves every component, side and start."""
    nx, nu, p = plant.nx, plant.nu, plant.ntheta
    v = ca.SX.sym("v", nx + nu + p)
    d = ca.SX.sym("d", nx)
    zx = plant.z(v[:nx], v[nx:nx + nu])
    obj = -ca.dot(d, ca.mtimes(zx, v[nx + nu:]))
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.max_iter": 200, "ipopt.tol": 1e-10}
    solver = ca.nlpsol("w_bound", "ipopt", {"x": v, "p": d, "f": obj}, opts)
    lbv = np.concatenate([Xb.lb, Ub.lb, dlo])
    ubv = np.concatenate([Xb.ub, Ub.ub, dhi])
    return solver, lbv, ubv


def _solve(solver, v0, lbv, ubv, direction):
    try:
        sol = solver(x0=v0, lbx=lbv, ubx=ubv, p=direction)
    except RuntimeError:
        return None
    return np.asarray(sol["x"], dtype=float).ravel()


def _dependencies(plant: Plant) -> list[NDArray[np.int_]]:
    """Per row of ``z``, the indices of ``(x, u)`` it depends on structurally — the only
    directions worth bisecting."""
    x = ca.SX.sym("x", plant.nx)
    u = ca.SX.sym("u", plant.nu)
    zx = plant.z(x, u)
    v = ca.vertcat(x, u)
    return [np.array([j for j in range(v.shape[0]) if ca.depends_on(zx[i, :], v[j])], int)
            for i in range(plant.nx)]


def _branch_and_bound(plant: Plant, d: NDArray[np.float64], Xb: Box, Ub: Box, dlo, dhi,
                      dims: NDArray[np.int_], attained: float, rtol: float,
                      max_boxes: int, reg: _Regressor | None = None) -> tuple[float, float]:
    """Certified ``max d'w`` over ``X × U × Θ``, and the best value attained.

    On each box, the enclosures of the entries of ``z`` combine into an enclosure of
    ``d'z`` per column, whose interval product with the Δθ box bounds ``d'z Δθ``;
    midpoints give attained values. Boxes whose bound cannot beat the best attained
    value are dropped; the rest are bisected along their widest relevant coordinate
    (relative to the full region).
    """
    from .interval import interval_eval

    nx = plant.nx
    lb0 = np.concatenate([Xb.lb, Ub.lb])
    ub0 = np.concatenate([Xb.ub, Ub.ub])
    full = np.where(ub0 > lb0, ub0 - lb0, 1.0)
    lo = lb0[:, None].copy()
    hi = ub0[:, None].copy()
    sp = plant.z.sparsity_out(0)
    rows, cols = np.array(sp.row()), np.array(sp.get_col())
    coef = d[rows][:, None]
    best = attained
    while True:
        with np.errstate(all="ignore"):
            (zlo, zhi), = interval_eval(plant.z, [lo[:nx], lo[nx:]], [hi[:nx], hi[nx:]])
            a, b = coef * zlo, coef * zhi
            # Interval of d'z per column j: the sum of the scaled entries of column j.
            cl = np.zeros((plant.ntheta, lo.shape[1]))
            ch = np.zeros_like(cl)
            np.add.at(cl, cols, np.minimum(a, b))
            np.add.at(ch, cols, np.maximum(a, b))
            ta, tb = dlo[:, None], dhi[:, None]
            prods = np.stack([cl * ta, cl * tb, ch * ta, ch * tb])
            prods = np.where(np.isnan(prods), np.inf, prods)  # 0·inf: be conservative
            upper = prods.max(axis=0).sum(axis=0)
            # Outward rounding of this step's own arithmetic (the scaling by d, the column
            # sums, the products with Δθ and their sum): one ulp per operation, bounded by
            # (terms + 2) ulps of the magnitudes involved.
            mag = (np.abs(prods).max(axis=0).sum(axis=0)
                   + np.maximum(np.abs(dlo), np.abs(dhi)).max(initial=0.0)
                   * np.maximum(np.abs(cl), np.abs(ch)).sum(axis=0))
            upper = np.nextafter(upper + (rows.size + plant.ntheta + 2) * _EPS * mag, np.inf)
        mid = 0.5 * (lo + hi)
        Zm = _regressor_batch(plant, mid[:nx].T, mid[nx:].T, reg)
        Zd = np.einsum("i,kij->kj", d, Zm)
        best = max(best, float(_best_value(Zd, dlo, dhi).max()))
        keep = upper > best
        bound = float(upper.max())
        tol = rtol * max(abs(best), 1e-12)
        if bound - best <= tol or not np.any(keep) or dims.size == 0:
            return max(bound, best), best
        if 2 * int(keep.sum()) > max_boxes:
            return bound, best
        lo, hi = lo[:, keep], hi[:, keep]
        cols_ = np.arange(lo.shape[1])
        split = dims[np.argmax((hi[dims] - lo[dims]) / full[dims, None], axis=0)]
        cut = 0.5 * (lo[split, cols_] + hi[split, cols_])
        lo2, hi2 = lo.copy(), hi.copy()
        hi[split, cols_] = cut
        lo2[split, cols_] = cut
        lo, hi = np.hstack([lo, lo2]), np.hstack([hi, hi2])
