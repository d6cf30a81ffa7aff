"""The tube's promise on trajectories: :func:`assert_tube_contains`.

The tube says: while the plan keeps the tightened sets, ``x̄_k ∈ X ⊖ T_k`` and
``ū_k ∈ U ⊖ K_tube T_k``, the true state under the ancillary feedback
``u_k = ū_k + K_tube (x_k − x̄_k)`` and any model error ``w_k ∈ W`` keeps
``x_k − x̄_k ∈ T_k``. This module drives both with the nominal model (so the remainder of
the linearization, or the contraction, is what is tested), the model error at vertices of
W (of the contraction tube's parallelotope W_poly when it has one), and checks every
error against its cross-section, exactly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..design_record import Design
from ..sets import Box, Ellipsoid, HPolytope, VPolytope, Zonotope
from .base import Outcome, as_design, count, failure, vec
from .strategies import gauge


def section_room(T, e: NDArray[np.float64]) -> NDArray[np.float64]:
    """Relative room of the rows of ``e`` in the cross-section ``T``: ``1 − γ``, with ``γ``
    the gauge of ``e − c`` in ``T − c`` (``γ <= 1`` inside; ``1 − γ`` is the fraction of
    the section left in the direction of ``e``).

    An ellipsoid ``{(e − c)' P (e − c) <= α}``: ``γ = |e − c|_P / sqrt(α)``; a zonotope or
    box: ``γ = max_i H_i (e − c) / (h_i − H_i c)`` over its facets, or, where facet
    enumeration is too costly, ``min s`` with ``G ξ = e − c``, ``|ξ| <= s`` (one LP per
    point). A flat section (lower rank; a point) has no room to report: ``+inf`` on it
    (to 1e-12), negative off it.

    Parameters
    ----------
    T : Zonotope, Box or Ellipsoid
    e : ndarray, shape (m, n)

    Returns
    -------
    ndarray, shape (m,)

    Raises
    ------
    TypeError
        For another kind of set.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.sets import Box
    >>> section_room(Box([-1, -1], [1, 1]), np.array([[0.5, 0.0], [2.0, 0.0]])).tolist()
    [0.5, -1.0]
    """
    e = np.atleast_2d(np.asarray(e, float))
    if isinstance(T, Ellipsoid):
        z = e - T.c
        return 1.0 - np.sqrt(np.einsum("ij,jk,ik->i", z, T.P, z) / T.alpha)
    if isinstance(T, VPolytope):
        return _vertex_room(T, e)
    if isinstance(T, Box):
        T = T.to_zonotope()
    if not isinstance(T, Zonotope):
        raise TypeError(f"a tube cross-section must be a Zonotope, Box, Ellipsoid or "
                        f"VPolytope, got {type(T).__name__}")
    z = e - T.c
    if T.n_generators == 0 or T.rank() < T.dim:
        # e.g. the first stage under a flat W: on the section up to rounding there is no
        # room to report (the margin comes from later stages); off it, the LP's gauge.
        on = (np.asarray(T.contains(e, tol=1e-12), dtype=bool).reshape(-1)
              if T.n_generators else np.all(np.abs(z) <= 1e-12, axis=1))
        room = np.full(len(e), np.inf)
        for i in np.flatnonzero(~on):
            g = gauge(T, z[i], T.c) if T.n_generators else np.inf
            room[i] = min(1.0 - g, -np.finfo(float).tiny)
        return room
    try:
        H = T.to_hpolytope()
    except ValueError:  # too many generator subsets: the LP per point
        return np.array([1.0 - gauge(T, zi, T.c) for zi in z])
    return 1.0 - np.max((z @ H.H.T) / (H.h - H.H @ T.c), axis=1)


def _vertex_room(T: VPolytope, e: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`section_room` of a vertex set: the gauge from the vertices' mean over the
    facets of their hull (Qhull); a flat set (lower rank) by membership, as for a flat
    zonotope."""
    from scipy.spatial import ConvexHull, QhullError

    c = T.V.mean(axis=0)
    z = e - c
    if T.dim == 1:                           # Qhull needs two dimensions: the interval
        lo, hi = float(T.V.min()), float(T.V.max())
        half = np.where(z[:, 0] >= 0, hi - c[0], c[0] - lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(half > 0, np.abs(z[:, 0]) / half,
                         np.where(np.abs(z[:, 0]) <= 1e-12, 0.0, np.inf))
        return 1.0 - g
    try:
        eq = ConvexHull(T.V).equations       # n' x + off <= 0 inside
    except (QhullError, ValueError):
        on = np.asarray(T.contains(e, tol=1e-12), dtype=bool).reshape(-1)
        return np.where(on, np.inf, -1.0)
    n, off = eq[:, :-1], eq[:, -1]
    return 1.0 - np.max((z @ n.T) / -(n @ c + off), axis=1)


def _error_draw(d: Design, rng: np.random.Generator):
    """``draw(n)``: n model errors at vertices of the set the tube was designed for —
    W_poly's (a contraction tube over the model error's parallelotope), else W's corners
    (one coin per coordinate)."""
    m = d.contraction
    if m is not None and m.W_poly is not None:
        V = m.error_vertices()
        return lambda n: V[rng.integers(len(V), size=n)]
    W = d.W
    return lambda n: np.where(rng.random((n, W.lb.size)) < 0.5, W.lb, W.ub)


def _inside(S: HPolytope | Box, pts: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.asarray(S.contains(pts, tol=1e-12), dtype=bool).reshape(-1)


def assert_tube_contains(design: Design | str | Path, *, trajectories: int = 200,
                         seed: int = 0) -> tuple[Outcome, ...]:
    """Error trajectories under model errors at vertices of W stay in the tube's
    cross-sections ``T_k``, ``k = 1..N`` (sampled trajectories, each membership exact).

    Each trajectory: a plan start ``x̄_0`` uniform in ``X ⊖ T_0`` (with ``tube="rpi"`` the
    true start is a vertex of E away), plan inputs near the terminal feedback or uniform
    in ``U ⊖ K_tube T_k``, the plan ``x̄_(k+1) = f(x̄_k, ū_k)``, and the true state
    ``x_(k+1) = f(x_k, ū_k + K_tube (x_k − x̄_k)) + w_k`` (nominal f) with ``w_k`` a vertex
    of W — random each step for half of the trajectories, one fixed vertex for the other
    half (the steady push). A trajectory is followed while its plan keeps the tightened
    sets (the tube's premise); every error ``x_k − x̄_k`` so reached is checked in ``T_k``.

    Parameters
    ----------
    design : Design, str or Path
    trajectories : int
        Sampled trajectories (default 200).
    seed : int

    Returns
    -------
    tuple of Outcome

    Raises
    ------
    AssertionError
        At the error with the least room: the stage, the plan's state and input, the
        error and the section's room.
    ValueError
        When no plan start lies in the tightened sets (nothing to check).

    Examples
    --------
    >>> import numpy as np
    >>> from dataclasses import replace
    >>> from lbnmpc.design import design
    >>> from lbnmpc.plants import pendulum
    >>> d = design(pendulum(), np.eye(2), 0.1, 5, verification=False, tube="remainder")
    >>> assert_tube_contains(d, trajectories=50)[0].name
    'tube contains the error trajectories'
    >>> thin = replace(d, tube=tuple(0.5 * T for T in d.tube))
    >>> assert_tube_contains(thin, trajectories=50)
    Traceback (most recent call last):
    ...
    AssertionError: tube contains the error trajectories: FAILS — sampled (50 ...
    """
    d = as_design(design)
    n, seed = count(trajectories, "trajectories"), int(seed)
    plant, N, K = d.plant, d.N, d.K_tube
    term = d.terminal
    rng = np.random.default_rng(seed)
    f = plant.f_nominal.map(n)

    def step(x, u):
        return np.asarray(f(x.T, u.T)).T

    H0 = d.X_tight[0].interval_hull()
    xbar = rng.uniform(H0.lb, H0.ub, (n, plant.nx))
    for _ in range(20):  # rejection into X ⊖ T_0 (a box in the common case: one pass)
        bad = ~_inside(d.X_tight[0], xbar)
        if not bad.any():
            break
        xbar[bad] = rng.uniform(H0.lb, H0.ub, (int(bad.sum()), plant.nx))
    alive = _inside(d.X_tight[0], xbar)
    if not alive.any():
        raise ValueError("no plan start found in X ⊖ T_0 (the tightened state set of "
                         "stage 0): is it empty or flat?")
    if d.initial_set is not None:
        E = d.initial_set
        sig = np.where(rng.random((n, E.n_generators)) < 0.5, -1.0, 1.0)
        x = xbar + E.c + sig @ E.G.T
    else:
        x = xbar.copy()
    draw = _error_draw(d, rng)
    fixed = draw(n)
    steady = np.arange(n) < n // 2
    worst = (np.inf, None)
    checked = 0
    for k in range(N):
        Uh = d.U_tight[k].interval_hull()
        near = term.feedback(xbar) + rng.normal(0, 0.3, (n, plant.nu)) * (Uh.ub - Uh.lb) / 2
        ubar = np.where((np.arange(n) % 4 == 0)[:, None],
                        rng.uniform(Uh.lb, Uh.ub, (n, plant.nu)), near)
        ok = _inside(d.U_tight[k], ubar)
        ubar = np.where(ok[:, None], ubar, rng.uniform(Uh.lb, Uh.ub, (n, plant.nu)))
        alive &= _inside(d.U_tight[k], ubar)
        if not alive.any():
            break
        w = np.where(steady[:, None], fixed, draw(n))
        x_next = step(x, ubar + (x - xbar) @ K.T) + w
        xbar = step(xbar, ubar)
        x = x_next
        e = x[alive] - xbar[alive]
        room = section_room(d.tube[k + 1], e)
        checked += int(alive.sum())
        i = int(np.argmin(room))
        if room[i] < worst[0]:
            idx = np.flatnonzero(alive)[i]
            worst = (float(room[i]), (k + 1, xbar[idx], ubar[idx], e[i], w[idx]))
        alive &= _inside(d.X_tight[k + 1], xbar)
    name = "tube contains the error trajectories"
    label = f"sampled ({n} trajectories, {checked} errors, seed {seed}; membership exact)"
    margin, where = worst
    if where is None or margin >= -1e-9:  # relative room: rounding only
        return (Outcome(name, label, max(0.0, margin if np.isfinite(margin) else 0.0),
                        "least relative room 1 − γ of an error in its section T_k"),)
    k, xb, ub, e, w = where
    raise AssertionError(failure(name, label, margin, [
        f"stage k = {k}: e = x − x̄ = {vec(e)} outside T_{k} (relative room 1 − γ = "
        f"{margin:.6g})",
        f"plan x̄_{k} = {vec(xb)} after ū_{k - 1} = {vec(ub)}; last model error w = {vec(w)}"],
        "x̄_j ∈ X ⊖ T_j, ū_j ∈ U ⊖ K_tube T_j (j < k), x+ = f(x, ū + K_tube (x − x̄)) + w "
        "with w at vertices of W ⇒ x_k − x̄_k ∈ T_k"))


__all__ = ["assert_tube_contains", "section_room"]
