"""Points of the unit ball for the sampled checks of a terminal set (whitened: the
ellipsoid ``Ω_α`` is ``x_e + sqrt(α) L⁻ᵀ y`` with ``|y| <= 1``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def unit_ball_samples(n: int, n_samples: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n_samples`` points of the unit ball, columns: half on the sphere, half inside.

    The principal axes ``±e_i`` are always included: in the whitened coordinates used
    here they are the ellipsoid's axes, where polynomial remainders tend to peak.

    Parameters
    ----------
    n, n_samples, rng
        Dimension, number of points and the ``numpy.random.Generator``.

    Returns
    -------
    ndarray
        Shape ``(n, n_samples)``.
    """
    axes = np.hstack([np.eye(n), -np.eye(n)])
    k = max(0, n_samples - 2 * n)
    g = rng.standard_normal((n, k))
    g /= np.linalg.norm(g, axis=0, keepdims=True)
    n_in = k // 2
    # radius U^(1/n) is uniform in volume
    g[:, :n_in] *= rng.random(n_in) ** (1.0 / n)
    return np.hstack([axes, g])


__all__ = ["unit_ball_samples"]
