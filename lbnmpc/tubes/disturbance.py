"""The uncertainty bound ``W ⊇ {z(x, u)(θ - θ0) : x ∈ X, u ∈ U, θ ∈ Θ} ⊕ D``.

For component ``i`` the model error is ``w_i = Σ_j z_ij(x, u) Δθ_j`` with ``Δθ`` in a
box, so for fixed ``(x, u)`` its extremes are closed-form (each term at the end of its
interval chosen by the sign of ``z_ij``). What remains is a nonconvex maximization over
the box ``X × U``: dense sampling plus multistart IPOPT, then a stated relative
safety margin. That is a *sampled/optimized* bound, not a certificate: a narrow peak
missed by every start and sample would be missed by W too. ``validate`` re-checks it
on fresh samples. ``method="interval"`` instead certifies the bound by interval
arithmetic on the CasADi graph of ``z`` with branch and bound over ``X × U``.

Not done: the Taylor (linearization-remainder) term of the error dynamics; W here
covers the parametric error and the plant's additive D only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._validate import positive
from .box import Box
from .hpolytope import HPolytope, as_set

if TYPE_CHECKING:  # the Plant module imports this package
    from ..plant import Plant

_CHUNK = 4096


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
    """

    n: int
    all_inside: bool
    n_outside: int
    worst_excess: float
    sampled_lo: NDArray[np.float64]
    sampled_hi: NDArray[np.float64]
    utilization: NDArray[np.float64]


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
    sampled_max: NDArray[np.float64]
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
    certified: bool = False
    """True for ``method="interval"``: ``raw_bound`` provably encloses the model error
    (up to floating-point rounding); otherwise it is sampled/optimized."""
    gap: NDArray[np.float64] | None = None
    """For ``method="interval"``: certified bound minus the best value attained, per
    component and side (shape (2, nx): lower side, upper side)."""

    def validate(self, plant: Plant, n: int = 10000, seed: int = 1) -> DisturbanceValidation:
        """Sample ``x ∈ X``, ``u ∈ U``, ``θ ∈ Θ``, ``d ∈ D`` afresh and check every
        ``w = z(x,u)(θ-θ0) + d`` lies in W."""
        rng = np.random.default_rng(seed)
        n = int(n)
        xs = rng.uniform(self.X.lb, self.X.ub, (n, plant.nx))
        us = rng.uniform(self.U.lb, self.U.ub, (n, plant.nu))
        tb = self.theta_box
        th = rng.uniform(tb.lb, tb.ub, (n, plant.ntheta))
        corner = rng.random((n // 2, plant.ntheta)) < 0.5
        th[: n // 2] = np.where(corner, tb.lb, tb.ub)
        Z = _regressor_batch(plant, xs, us)
        w = np.einsum("kij,kj->ki", Z, th - plant.theta_nominal)
        if self.D is not None:
            w = w + rng.uniform(self.D.lb, self.D.ub, (n, plant.nx))
        excess = np.maximum(w - self.W.ub, self.W.lb - w).max(axis=1)
        lo, hi = w.min(axis=0), w.max(axis=0)
        ref = np.maximum(np.abs(self.W.lb), np.abs(self.W.ub))
        with np.errstate(invalid="ignore", divide="ignore"):
            util = np.where(ref > 0, np.maximum(np.abs(lo), np.abs(hi)) / ref, np.nan)
        return DisturbanceValidation(n=n, all_inside=bool(np.all(excess <= 0)),
                                     n_outside=int(np.sum(excess > 0)),
                                     worst_excess=float(max(excess.max(), 0.0)),
                                     sampled_lo=lo, sampled_hi=hi, utilization=util)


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


def _regressor_batch(plant: Plant, xs: NDArray[np.float64], us: NDArray[np.float64]
                     ) -> NDArray[np.float64]:
    """``z(x_k, u_k)`` for many samples, shape ``(n, nx, ntheta)``, one mapped call per
    chunk (CasADi evaluates the whole batch in C)."""
    n = xs.shape[0]
    out = np.empty((n, plant.nx, plant.ntheta))
    fmap = None
    for a in range(0, n, _CHUNK):
        b = min(n, a + _CHUNK)
        if fmap is None or b - a != _CHUNK:
            fmap = plant.z.map(b - a)
        Zc = np.asarray(fmap(xs[a:b].T, us[a:b].T), dtype=float)
        out[a:b] = Zc.reshape(plant.nx, b - a, plant.ntheta).transpose(1, 0, 2)
    return out


def _extremes(Z: NDArray[np.float64], dlo: NDArray[np.float64], dhi: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closed-form min and max of ``Z Δθ`` over the box ``Δθ ∈ [dlo, dhi]`` per sample."""
    a, b = Z * dlo, Z * dhi
    return np.minimum(a, b).sum(axis=-1), np.maximum(a, b).sum(axis=-1)


def bound_disturbance(plant: Plant, X=None, U=None, theta_box=None, margin: float = 0.05,
                      method: str = "auto", n_samples: int = 20000, n_starts: int = 8,
                      seed: int = 0, interval_rtol: float = 1e-3,
                      interval_max_boxes: int = 20000) -> DisturbanceBound:
    """A box ``W ⊇ {z(x,u)(θ - θ0) : x ∈ X, u ∈ U, θ ∈ Θ} ⊕ D``.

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

    Returns
    -------
    DisturbanceBound
        W and the diagnostics. It is a sampled/optimized bound, not a certificate; see
        :meth:`DisturbanceBound.validate`.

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
    Z = _regressor_batch(plant, xs, us) if p else np.zeros((n_samples, nx, 0))
    lo_s, hi_s = _extremes(Z, dlo, dhi)
    sampled_lo, sampled_hi = lo_s.min(axis=0), hi_s.max(axis=0)
    lo, hi = sampled_lo.copy(), sampled_hi.copy()

    sp = plant.z.sparsity_out(0)
    live_rows = sorted(set(sp.row())) if p else []
    lo[[i for i in range(nx) if i not in live_rows]] = 0.0
    hi[[i for i in range(nx) if i not in live_rows]] = 0.0

    if method == "optimize" and live_rows:
        solver, lbv, ubv = _build_nlp(plant, Xb, Ub, dlo, dhi)
        for i in live_rows:
            for sign in (1.0, -1.0):
                score = hi_s[:, i] if sign > 0 else -lo_s[:, i]
                best = int(np.argmax(score))
                starts = [np.concatenate([xs[best], us[best]])]
                for _ in range(n_starts - 1):
                    starts.append(np.concatenate([rng.uniform(Xb.lb, Xb.ub),
                                                  rng.uniform(Ub.lb, Ub.ub)]))
                direction = np.zeros(nx)
                direction[i] = sign
                for xu in starts:
                    zi = np.asarray(plant.z(xu[:nx], xu[nx:])).reshape(nx, p, order="F")[i]
                    th0 = np.where(sign * zi >= 0, dhi, dlo)
                    v = _solve(solver, np.concatenate([xu, th0]), lbv, ubv, direction)
                    if v is None:
                        continue
                    xv, uv = np.clip(v[:nx], Xb.lb, Xb.ub), np.clip(v[nx:nx + nu], Ub.lb, Ub.ub)
                    zl, zh = _extremes(plant.regressor(xv, uv), dlo, dhi)
                    if sign > 0:
                        hi[i] = max(hi[i], zh[i])
                    else:
                        lo[i] = min(lo[i], zl[i])
    gap = None
    if method == "interval":
        gap = np.zeros((2, nx))
        deps = _dependencies(plant)
        for i in live_rows:
            for side, sign in enumerate((-1.0, 1.0)):
                bound, attained = _branch_and_bound(
                    plant, i, sign, Xb, Ub, dlo, dhi, deps[i],
                    float(sign * (sampled_hi[i] if sign > 0 else sampled_lo[i])),
                    interval_rtol, int(interval_max_boxes))
                if sign > 0:
                    hi[i] = bound
                else:
                    lo[i] = -bound
                gap[side, i] = bound - attained
    raw = Box(lo, hi)
    pad = margin * np.maximum(np.abs(lo), np.abs(hi))
    wl, wh = lo - pad, hi + pad
    D = plant.D
    if D is not None:
        wl, wh = wl + D.lb, wh + D.ub
    return DisturbanceBound(
        W=Box(wl, wh), raw_bound=raw, margin=margin,
        sampled_max=np.maximum(np.abs(sampled_lo), np.abs(sampled_hi)),
        sampled_lo=sampled_lo, sampled_hi=sampled_hi, n_samples=n_samples,
        n_starts=n_starts if method == "optimize" else 0, method=method, X=Xb, U=Ub,
        theta_box=Tb, D=D, seconds=time.perf_counter() - t0,
        certified=method == "interval", gap=gap)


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


def _branch_and_bound(plant: Plant, i: int, sign: float, Xb: Box, Ub: Box, dlo, dhi,
                      dims: NDArray[np.int_], attained: float, rtol: float,
                      max_boxes: int) -> tuple[float, float]:
    """Certified ``max sign·w_i`` over ``X × U × Θ``, and the best value attained.

    Each box's enclosure of ``sign·z_i`` gives an upper bound of ``sign·z_i Δθ`` (the
    interval product with the Δθ box); midpoints give attained values. Boxes whose
    bound cannot beat the best attained value are dropped; the rest are bisected along
    their widest relevant coordinate (relative to the full region).
    """
    from .interval import interval_eval

    nx = plant.nx
    lb0 = np.concatenate([Xb.lb, Ub.lb])
    ub0 = np.concatenate([Xb.ub, Ub.ub])
    full = np.where(ub0 > lb0, ub0 - lb0, 1.0)
    lo = lb0[:, None].copy()
    hi = ub0[:, None].copy()
    # z's output nonzeros that belong to row i, and their columns j.
    sp = plant.z.sparsity_out(0)
    rows, cols = np.array(sp.row()), np.array(sp.get_col())
    nz = np.flatnonzero(rows == i)
    cj = cols[nz]
    best = attained
    while True:
        with np.errstate(all="ignore"):
            (zlo, zhi), = interval_eval(plant.z, [lo[:nx], lo[nx:]], [hi[:nx], hi[nx:]])
        zl, zh = zlo[nz], zhi[nz]
        if sign < 0:
            zl, zh = -zh, -zl
        a, b = dlo[cj][:, None], dhi[cj][:, None]
        prods = np.stack([zl * a, zl * b, zh * a, zh * b])
        prods = np.where(np.isnan(prods), np.inf, prods)  # 0·inf: be conservative
        upper = prods.max(axis=0).sum(axis=0)
        mid = 0.5 * (lo + hi)
        Zm = _regressor_batch(plant, mid[:nx].T, mid[nx:].T)
        ml, mh = _extremes(Zm, dlo, dhi)
        vals = mh[:, i] if sign > 0 else -ml[:, i]
        best = max(best, float(vals.max()))
        keep = upper > best
        bound = float(upper.max())
        tol = rtol * max(abs(best), 1e-12)
        if bound - best <= tol or not np.any(keep) or dims.size == 0:
            return max(bound, best), best
        n_live = int(keep.sum())
        if 2 * n_live > max_boxes:
            return bound, best
        lo, hi = lo[:, keep], hi[:, keep]
        rel = (hi[dims] - lo[dims]) / full[dims, None]
        split = dims[np.argmax(rel, axis=0)]
        cut = 0.5 * (lo[split, np.arange(lo.shape[1])] + hi[split, np.arange(lo.shape[1])])
        lo2, hi2 = lo.copy(), hi.copy()
        hi[split, np.arange(lo.shape[1])] = cut
        lo2[split, np.arange(lo.shape[1])] = cut
        lo, hi = np.hstack([lo, lo2]), np.hstack([hi, hi2])
