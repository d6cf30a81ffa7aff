"""The discretization error of a plant's model as an additive disturbance box D.

A plant built with :meth:`~lbnmpc.Plant.from_continuous` is modelled by one Euler step
``x+ = x + Ts·rhs(x, u, θ)``; the true plant integrates ``rhs`` exactly. W covers the
parametric error ``z(x, u)(θ − θ0)`` only, so when the loop is closed with an accurate
integration (``simulate(..., integrator="rk4")``) the model error leaves W on almost
every step (the position rows of a mechanical model have no θ, so W is 0 there, while the
Euler step misses ``Ts²/2 · q̈``). This module bounds

    e(x, u, θ) = Φ(x, u, θ) − f_θ(x, u),    x ∈ X, u ∈ U, θ ∈ Θ,

``Φ`` the sub-stepped RK4 (or Euler) integration over ``Ts`` with the input held, ``f_θ``
the model at the same θ. Because the true one-step error splits as
``Φ(θ) − f(θ0) = e(θ) + z(θ − θ0)``, a box ``D ⊇ e`` added to the plant's D makes
:func:`~lbnmpc.tubes.bound_disturbance`'s ``W ⊇ z(θ − θ0) ⊕ D`` cover the integrated
plant too. ``design(..., discretization="rk4")`` does exactly that.

The bound is sampled and optimized (dense samples, then multistart IPOPT per component
and side, as :func:`~lbnmpc.tubes.bound_disturbance` does), with a relative safety
margin: evidence, labelled ``sampled/optimized``, not a certificate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._validate import positive
from ..plant import Plant
from ..sets import Box, as_set

INTEGRATORS = ("rk4", "euler")


@dataclass(frozen=True, eq=False)
class DiscretizationBound:
    """Result of :func:`bound_discretization`.

    Attributes
    ----------
    D : Box
        The bound to add to the plant's D: ``raw`` widened by the margin.
    raw : Box
        The largest and smallest error found (samples and optimization), per component.
    sampled_lo, sampled_hi : ndarray
        The extremes over the samples alone (how much the optimization added).
    integrator : str
        The integration the model is compared with ("rk4" or "euler").
    substeps : int
        Its sub-steps over ``Ts``.
    margin : float
        Relative margin (each side moved out by ``margin`` times the component's largest
        magnitude).
    X, U, theta_box : Box
        The region the bound holds on.
    n_samples, n_starts : int
    seconds : float
    label : str
        ``"sampled/optimized (n samples, s starts)"``.
    """

    D: Box
    raw: Box
    sampled_lo: NDArray[np.float64]
    sampled_hi: NDArray[np.float64]
    integrator: str
    substeps: int
    margin: float
    X: Box
    U: Box
    theta_box: Box
    n_samples: int
    n_starts: int
    seconds: float
    label: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible summary (stored in ``Design.diagnostics["discretization"]``).

        Returns
        -------
        dict
        """
        return {"integrator": self.integrator, "substeps": self.substeps,
                "margin": self.margin, "D_lb": self.D.lb.tolist(),
                "D_ub": self.D.ub.tolist(), "raw_lb": self.raw.lb.tolist(),
                "raw_ub": self.raw.ub.tolist(), "sampled_lo": self.sampled_lo.tolist(),
                "sampled_hi": self.sampled_hi.tolist(), "n_samples": self.n_samples,
                "n_starts": self.n_starts, "seconds": self.seconds, "label": self.label}


def integration_error(plant: Plant, integrator: str = "rk4", substeps: int = 10
                      ) -> ca.Function:
    """``e(x, u, θ) = Φ(x, u, θ) − f_θ(x, u)`` as a CasADi function.

    Parameters
    ----------
    plant : Plant
        Built with :meth:`~lbnmpc.Plant.from_continuous` (needs ``rhs`` and ``Ts``).
    integrator : {"rk4", "euler"}
        How ``Φ`` integrates ``rhs`` over ``Ts`` (as :meth:`~lbnmpc.Plant.simulate_step`).
    substeps : int
        Sub-steps, >= 1.

    Returns
    -------
    casadi.Function
        ``(x, u, θ) -> e``.

    Raises
    ------
    ValueError
        If ``integrator`` or ``substeps`` is invalid, or the plant has no ``rhs``.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if plant.rhs is None or plant.Ts is None:
        raise ValueError("the discretization error needs a plant built with "
                         "Plant.from_continuous (its rhs and Ts); a discrete model has no "
                         "continuous dynamics to compare with")
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) \
            or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    x = ca.SX.sym("x", plant.nx)
    u = ca.SX.sym("u", plant.nu)
    th = ca.SX.sym("theta", plant.ntheta)
    h = plant.Ts / int(substeps)
    f = plant.rhs
    xi = x
    for _ in range(int(substeps)):
        if integrator == "euler":
            xi = xi + h * f(xi, u, th)
            continue
        k1 = f(xi, u, th)
        k2 = f(xi + 0.5 * h * k1, u, th)
        k3 = f(xi + 0.5 * h * k2, u, th)
        k4 = f(xi + h * k3, u, th)
        xi = xi + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("discretization_error", [x, u, th], [xi - plant.f_learned(x, u, th)])


def _region(value: Any, default: Any, name: str, dim: int) -> Box:
    S = as_set(default if value is None else value, name, dim)
    return S if isinstance(S, Box) else S.interval_hull()


def bound_discretization(plant: Plant, X: Any = None, U: Any = None, theta_box: Any = None,
                         *, integrator: str = "rk4", substeps: int = 10,
                         margin: float = 0.05, n_samples: int = 4000, n_starts: int = 4,
                         seed: int = 0) -> DiscretizationBound:
    """A box ``D ⊇ {Φ(x, u, θ) − f_θ(x, u) : x ∈ X, u ∈ U, θ ∈ Θ}`` (see the module
    docstring).

    Parameters
    ----------
    plant : Plant
        Built with :meth:`~lbnmpc.Plant.from_continuous`.
    X, U : Box, HPolytope or (lower, upper), optional
        The region (default ``plant.X``, ``plant.U``; a polytope by its interval hull).
        Give the W region the design uses.
    theta_box : Box or (lower, upper), optional
        Default ``plant.theta_box`` (θ0 alone when the plant has none).
    integrator : {"rk4", "euler"}
        The integration of the true plant (``simulate``'s ``integrator``).
    substeps : int
        Its sub-steps (``simulate``'s ``substeps``, default 10 there too).
    margin : float
        Relative safety margin, >= 0.
    n_samples : int
        Uniform samples of ``(x, u, θ)`` (a quarter at corners of the region).
    n_starts : int
        IPOPT starts per component and side (the best sample and random points).
    seed : int
        Random seed.

    Returns
    -------
    DiscretizationBound
        Sampled/optimized evidence, not a certificate; validate with fresh samples if in
        doubt.

    Raises
    ------
    ValueError
        If ``n_samples`` or ``n_starts`` is below 1.
    """
    t0 = time.perf_counter()
    margin = positive(margin, "margin", allow_zero=True)
    if int(n_samples) < 1 or int(n_starts) < 1:
        raise ValueError("n_samples and n_starts must be >= 1")
    E = integration_error(plant, integrator, substeps)
    nx, nu, p = plant.nx, plant.nu, plant.ntheta
    Xb = _region(X, plant.X, "X", nx)
    Ub = _region(U, plant.U, "U", nu)
    th0 = plant.theta_nominal
    Tb = (_region(theta_box, plant.theta_box, "theta_box", p)
          if (theta_box is not None or plant.theta_box is not None) else Box(th0, th0))
    lb = np.concatenate([Xb.lb, Ub.lb, Tb.lb])
    ub = np.concatenate([Xb.ub, Ub.ub, Tb.ub])
    rng = np.random.default_rng(seed)
    n = int(n_samples)
    V = rng.uniform(lb, ub, (n, lb.size))
    n_corner = min(n // 4, 2 ** lb.size)
    if n_corner:  # smooth errors of polynomial-like dynamics peak at corners
        V[:n_corner] = np.where(rng.random((n_corner, lb.size)) < 0.5, lb, ub)
    Ev = np.asarray(E.map(n)(V[:, :nx].T, V[:, nx:nx + nu].T, V[:, nx + nu:].T)).T
    s_lo, s_hi = Ev.min(axis=0), Ev.max(axis=0)
    v = ca.SX.sym("v", lb.size)
    d = ca.SX.sym("d", nx)
    obj = -ca.dot(d, E(v[:nx], v[nx:nx + nu], v[nx + nu:]))
    solver = ca.nlpsol("discretization_bound", "ipopt", {"x": v, "p": d, "f": obj},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                        "ipopt.max_iter": 200, "ipopt.tol": 1e-12})
    lo, hi = s_lo.copy(), s_hi.copy()
    for i in range(nx):
        for sign in (1.0, -1.0):
            dv = np.zeros(nx)
            dv[i] = sign
            vals = Ev @ dv
            starts = [V[int(np.argmax(vals))]] + [rng.uniform(lb, ub)
                                                  for _ in range(int(n_starts) - 1)]
            best = float(vals.max())
            for s in starts:
                try:
                    sol = solver(x0=s, lbx=lb, ubx=ub, p=dv)
                except RuntimeError:  # a failed start: the others and the samples stand
                    continue
                xs = np.clip(np.asarray(sol["x"], float).ravel(), lb, ub)
                val = float(dv @ np.asarray(E(xs[:nx], xs[nx:nx + nu], xs[nx + nu:])).ravel())
                best = max(best, val)
            if sign > 0:
                hi[i] = max(hi[i], best)
            else:
                lo[i] = min(lo[i], -best)
    raw = Box(lo, hi)
    pad = margin * np.maximum(np.abs(lo), np.abs(hi))
    return DiscretizationBound(
        D=Box(lo - pad, hi + pad), raw=raw, sampled_lo=s_lo, sampled_hi=s_hi,
        integrator=integrator, substeps=int(substeps), margin=margin, X=Xb, U=Ub,
        theta_box=Tb, n_samples=n, n_starts=int(n_starts),
        seconds=time.perf_counter() - t0,
        label=f"sampled/optimized ({n} samples, {int(n_starts)} starts)")
