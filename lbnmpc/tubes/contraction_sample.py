"""The contraction tube's premise on sampled pairs: independent of the hull and the LMIs.

:func:`sample_contraction` draws pairs of states of the region (half of them close, where
the Jacobian condition is local) and inputs with the tube's feedback between them, and
reports the largest ratio ``|f(x, u_x) − f(z, u_z)|_P / (ρ |x − z|_P)``: above 1 the claimed
contraction fails at a pair (**sampled**).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..plant import Plant
from ..sets import Box


def sample_contraction(plant: Plant, tube: Any, X: Box,
                       U: Box, n_samples: int = 20000, seed: int = 0, *,
                       K: NDArray[np.float64] | None = None) -> float:
    """Largest ``|f(x, u_x) − f(z, u_z)|_P / (ρ |x − z|_P)`` over sampled pairs of the
    region (``u_x = u_z + K_δ (x − z)`` kept in U): ``<= 1`` is what the tube needs
    (sampled, independent of the hull and the LMIs).

    Parameters
    ----------
    plant : Plant
    tube : ContractionTube or ContractionMetric
        ``P_δ`` and ρ (and ``K_δ`` from a ContractionTube).
    X, U : Box
        The region the pairs are drawn from.
    n_samples : int
        Pairs drawn (half of them close: the local rate is what the hull bounds).
    seed : int
    K : ndarray, optional
        ``K_δ`` (default ``tube.K``; a ContractionMetric needs it: the design's K_tube).

    Returns
    -------
    float
        The largest ratio (``> 1``: the claimed contraction fails at a sampled pair).
    """
    rng = np.random.default_rng(seed)
    n = n_samples
    z = rng.uniform(X.lb, X.ub, size=(n, plant.nx))
    x = rng.uniform(X.lb, X.ub, size=(n, plant.nx))
    # Pairs near each other too: the local rate is what the Jacobian condition bounds.
    near = rng.uniform(size=n) < 0.5
    x[near] = np.clip(z[near] + 1e-3 * (x[near] - z[near]), X.lb, X.ub)
    uz = rng.uniform(U.lb, U.ub, size=(n, plant.nu))
    K = tube.K if K is None else np.asarray(K, float)
    ux = uz + (x - z) @ K.T
    ok = np.all((ux >= U.lb) & (ux <= U.ub), axis=1)
    x, z, ux, uz = x[ok], z[ok], ux[ok], uz[ok]
    fx = np.asarray(plant.f_nominal(x.T, ux.T)).T
    fz = np.asarray(plant.f_nominal(z.T, uz.T)).T
    d0, d1 = x - z, fx - fz
    num = np.sqrt(np.einsum("vi,ij,vj->v", d1, tube.P, d1))
    den = tube.rho * np.sqrt(np.einsum("vi,ij,vj->v", d0, tube.P, d0))
    keep = den > 0
    return float(np.max(num[keep] / den[keep]))
