"""A general stage cost ``ℓ(x, u)`` beside the quadratic ``|x − x_r|²_Q + |u − u_r|²_R``.

What the theory covers, and what it does not:

* **Constraint satisfaction and recursive feasibility do not depend on the cost**: the
  tube, the tightening and Lemma 1's candidate are the same for any cost, so a design
  with an extra ℓ keeps every safety guarantee it has without one.
* **The decrease condition (ii)**, ``V_f(f(x, κ_f(x))) − V_f(x) <= −ℓ_total(x, κ_f(x))``
  on Ω, is what makes the optimal cost a Lyapunov function (convergence to the
  equilibrium). α is searched for the quadratic part; with the extra ℓ the design checks
  (ii) with the whole stage cost on Ω, sampled (:func:`check_decrease_with_cost`), and
  says when it fails — e.g. an ℓ that does not vanish at ``(x_e, u_e)``, for which no
  terminal set can satisfy (ii).
* The solver: the Gauss–Newton cores (``"sqp"``, ``"sqp-condensed"``, ``"rti"``) use the
  constant Hessian of a quadratic cost; with an extra ℓ the controller solves with IPOPT
  (exact Hessian), ``solver="auto"`` picks it, the cores refuse.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
from numpy.typing import NDArray

from ..plant import Plant
from ..plant.affine import call_user


def as_stage_cost(fn: Callable[..., Any] | ca.Function, nx: int, nu: int) -> ca.Function:
    """``ℓ`` as an SX ``casadi.Function`` ``(x, u) -> scalar``.

    Parameters
    ----------
    fn : callable or casadi.Function
        ``fn(x, u)`` on CasADi symbols returning one expression.
    nx, nu : int
        Dimensions.

    Returns
    -------
    casadi.Function

    Raises
    ------
    ValueError
        When ``fn`` does not return a scalar or takes other dimensions.

    Examples
    --------
    >>> import numpy as np
    >>> ell = as_stage_cost(lambda x, u: (1 - np.cos(x[0])) ** 2, 2, 1)
    >>> float(ell([np.pi, 0.0], [0.0]))
    4.0
    """
    if isinstance(fn, ca.Function):
        if fn.n_in() != 2 or fn.size_in(0) != (nx, 1) or fn.size_in(1) != (nu, 1) \
                or fn.n_out() != 1 or fn.size_out(0) != (1, 1):
            raise ValueError(f"stage_cost must be a Function of (x: {nx}, u: {nu}) returning "
                             f"a scalar")
        return fn if fn.is_a("SXFunction") else fn.expand()
    if not callable(fn):
        raise TypeError(f"stage_cost must be a function of (x, u), got {type(fn).__name__}")
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    out = call_user(fn, x, u, ca.SX(0, 1), 0, "stage_cost")
    if out.shape != (1, 1):
        raise ValueError(f"stage_cost must return one expression (a scalar), got shape "
                         f"{out.shape}")
    return ca.Function("stage_cost", [x, u], [out], ["x", "u"], ["l"])


def check_decrease_with_cost(plant: Plant, P: NDArray, K: NDArray, Q: NDArray, R: NDArray,
                             alpha: float, ell: ca.Function, *, n: int = 5000, seed: int = 0,
                             vtol: float = 1e-14) -> dict[str, Any]:
    """Condition (ii) with the whole stage cost on Ω = {V_f <= α}: the search of
    :func:`~lbnmpc.terminal.check_decrease` (sampled points and IPOPT starts) on
    ``V_f(f(x, κ_f)) − V_f(x) + |x − x_e|²_Q + |κ_f − u_e|²_R + ℓ(x, κ_f)``. Sampled.

    Parameters
    ----------
    plant : Plant
    P, K : ndarray
        Terminal weight and gain (``κ_f(x) = u_e + K (x − x_e)``).
    Q, R : ndarray
        The quadratic stage weights.
    alpha : float
        The level.
    ell : casadi.Function
        The extra stage cost (:func:`as_stage_cost`).
    n : int
        Samples.
    seed : int
    vtol : float
        Relative tolerance (times α) for rounding.

    Returns
    -------
    dict
        ``holds``, ``worst`` (the largest value), ``margin`` (``vtol α − worst``: >= 0
        exactly when it holds), ``at_equilibrium`` (ℓ(x_e, u_e)), ``label``, ``n``.
    """
    from .level import check_decrease

    holds, worst, _ = check_decrease(plant, P, K, Q, R, alpha, n_samples=n, seed=seed,
                                     vtol=vtol, extra_cost=ell)
    at_e = float(ell(plant.x_e, plant.u_e))
    why = "" if holds else (
        f"; ℓ(x_e, u_e) = {at_e:.3g} ≠ 0: no terminal set satisfies (ii) with this cost"
        if abs(at_e) > vtol * max(alpha, 1.0) else "; a smaller α or a smaller ℓ near x_e")
    return {"holds": bool(holds), "worst": float(worst), "margin": vtol * alpha - worst,
            "at_equilibrium": at_e, "n": n,
            "label": f"sampled ({n} points of Ω and IPOPT starts){why}"}


__all__ = ["as_stage_cost", "check_decrease_with_cost"]
