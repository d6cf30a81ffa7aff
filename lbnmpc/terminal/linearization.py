"""Jacobian linearization of the nominal model at the equilibrium (paper eq. (7))."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..plant.model import Time


def check_time(time: str) -> str:
    """Validate the ``time`` argument shared by the terminal-design functions."""
    if time not in ("discrete", "continuous"):
        raise ValueError(f"time must be 'discrete' or 'continuous', got {time!r}")
    return time


def linearize(plant, x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
              theta: ArrayLike | None = None, time: Time = "discrete"
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians ``A = ∂f/∂x``, ``B = ∂f/∂u`` at ``(x_e, u_e)``, eq. (7).

    Computed by CasADi algorithmic differentiation (exact to rounding), never by finite
    differences.

    Parameters
    ----------
    plant : Plant
        The model to linearize.
    x_e, u_e : array_like, optional
        Linearization point; defaults to the plant's equilibrium.
    theta : array_like, optional
        Parameters; defaults to the nominal guess θ0 (the model that carries the
        guarantees). Pass ``plant.theta_true`` to reproduce the paper's printed A, B.
    time : {"discrete", "continuous"}
        ``"discrete"``: Jacobians of the sampled model ``x+ = f(x, u)``.
        ``"continuous"``: Jacobians of ``dx/dt = rhs(x, u, θ)`` (plants built with
        ``Plant.from_continuous`` only).

    Returns
    -------
    A : ndarray, shape (nx, nx)
    B : ndarray, shape (nx, nu)
    """
    return plant.jacobians(x_e, u_e, theta, time=time)
