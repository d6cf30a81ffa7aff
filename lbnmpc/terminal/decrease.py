"""The function of the terminal decrease condition (ii), symbolic and on many points.

discrete: ``V_f(f(x, κ_f(x))) − V_f(x) + l(x, κ_f(x))`` with ``l = ||x − x_e||²_Q +
||κ_f(x) − u_e||²_R``; continuous: ``(x − x_e)' P φ(x) − κ (x − x_e)' P (x − x_e)`` with
``φ(x) = rhs(x, κ_f(x), θ0) − A_K (x − x_e)`` (Chen & Allgöwer 1998, the paper's [28]).

:func:`decrease_function` writes it as one CasADi Function (the NLP of the level search,
the interval certificate). :class:`DecreaseBatch` evaluates it on thousands of sampled
points: the model in one mapped CasADi call, the quadratic forms and the linear feedback
by numpy. Written out in SX, ``V_f`` and ``κ_f`` are dense — ``n² + n m`` scalar
operations a point each, most of the function at nx = 48 — while a matrix product does
them for all points at once. Both agree to rounding (``tests/test_terminal.py``).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._batch import BatchEval
from .._validate import as_matrix, as_vector, as_weight
from .linearization import Time, check_time, linearize


def _parts(plant, P, K, Q, R, x_e, u_e, time, kappa, extra_cost=None) -> dict[str, Any]:
    """The validated data of the condition (and A_K in continuous time)."""
    check_time(time)
    if extra_cost is not None and (extra_cost.n_out() != 1
                                   or extra_cost.size_out(0) != (1, 1)):
        raise ValueError(f"extra_cost must return one scalar ℓ(x, u), got outputs of sizes "
                         f"{[extra_cost.size_out(i) for i in range(extra_cost.n_out())]}")
    n, m = plant.nx, plant.nu
    out: dict[str, Any] = {
        "P": as_matrix(P, "P", (n, n)), "K": as_matrix(K, "K", (m, n)),
        "Q": as_weight(Q, "Q", n, definite=False), "R": as_weight(R, "R", m, definite=True),
        "x_e": plant.x_e if x_e is None else as_vector(x_e, "x_e", n),
        "u_e": plant.u_e if u_e is None else as_vector(u_e, "u_e", m), "A_K": None}
    if time == "continuous":
        if plant.rhs is None:
            raise ValueError("time='continuous' needs a plant built with Plant.from_continuous")
        if kappa is None:
            raise ValueError("kappa is required for the continuous-time decrease condition")
        A, B = linearize(plant, out["x_e"], out["u_e"], time="continuous")
        out["A_K"] = A + B @ out["K"]
    return out


def decrease_function(plant, P: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike,
                      x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
                      time: Time = "discrete", kappa: float | None = None,
                      extra_cost: ca.Function | None = None) -> ca.Function:
    """The function of condition (ii) as a CasADi Function ``x -> value`` (<= 0 required).

    discrete: ``V_f(f(x, κ_f(x))) − V_f(x) + l(x, κ_f(x))`` with the nominal model f and
    ``l = ||x − x_e||²_Q + ||κ_f(x) − u_e||²_R``;
    continuous: ``(x − x_e)' P φ(x) − κ (x − x_e)' P (x − x_e)``,
    ``φ(x) = rhs(x, κ_f(x), θ0) − A_K (x − x_e)``.

    Parameters
    ----------
    plant : Plant
        The nominal model.
    P, K, Q, R : array_like
        Terminal cost, feedback and stage weights.
    x_e, u_e : array_like, optional
        The equilibrium (default the plant's).
    time, kappa : optional
        The condition (``"discrete"`` or ``"continuous"``) and its decay rate κ.
    extra_cost : casadi.Function, optional
        A stage cost ``ℓ(x, u)`` beside the quadratic one (discrete), added to ``l``.

    Returns
    -------
    casadi.Function

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> p = pendulum()
    >>> F = decrease_function(p, 10 * np.eye(2), np.zeros((1, 2)), np.eye(2), np.eye(1))
    >>> float(F(p.x_e))
    0.0
    """
    d = _parts(plant, P, K, Q, R, x_e, u_e, time, kappa, extra_cost)
    x = ca.SX.sym("x", plant.nx)
    dx = x - ca.DM(d["x_e"])
    du = ca.mtimes(ca.DM(d["K"]), dx)
    u = ca.DM(d["u_e"]) + du
    Pd = ca.DM(d["P"])
    V = ca.bilin(Pd, dx, dx)
    if time == "discrete":
        dxn = plant.f_nominal(x, u) - ca.DM(d["x_e"])
        val = (ca.bilin(Pd, dxn, dxn) - V + ca.bilin(ca.DM(d["Q"]), dx, dx)
               + ca.bilin(ca.DM(d["R"]), du, du))
        if extra_cost is not None:
            val = val + extra_cost(x, u)
    else:
        phi = (plant.rhs(x, u, ca.DM(plant.theta_nominal))
               - ca.mtimes(ca.DM(d["A_K"]), dx))
        val = ca.dot(dx, ca.mtimes(Pd, phi)) - float(kappa) * V
    return ca.Function("decrease", [x], [val], ["x"], ["value"])


def _quad(M: NDArray[np.float64], V: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v' M v`` for every row v of V."""
    return np.einsum("ij,ij->i", V @ M, V)


class DecreaseBatch:
    """The function of condition (ii) (:func:`decrease_function`) on many points.

    The model (``f_nominal``, or ``rhs`` at θ0, and ``extra_cost``) is one mapped CasADi
    call on numpy buffers; ``κ_f``, ``V_f``, ``l`` and ``A_K (x − x_e)`` are matrix
    products. The values equal :func:`decrease_function`'s up to rounding (the sums run
    in another order).

    Parameters
    ----------
    plant, P, K, Q, R, x_e, u_e, time, kappa, extra_cost
        As in :func:`decrease_function`.
    chunk : int
        Points per mapped call.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc.plants import pendulum
    >>> p = pendulum()
    >>> args = (p, 10 * np.eye(2), np.array([[-2.0, -1.0]]), np.eye(2), np.eye(1))
    >>> pts = np.array([[0.1, 0.0], [0.0, -0.2]])
    >>> F = decrease_function(*args)
    >>> v = DecreaseBatch(*args, chunk=2)(pts)
    >>> bool(np.allclose(v, [float(F(x)) for x in pts], rtol=1e-12, atol=0))
    True
    """

    def __init__(self, plant, P: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 x_e: ArrayLike | None = None, u_e: ArrayLike | None = None,
                 time: Time = "discrete", kappa: float | None = None,
                 extra_cost: ca.Function | None = None, *, chunk: int = 2000) -> None:
        d = _parts(plant, P, K, Q, R, x_e, u_e, time, kappa, extra_cost)
        self.P, self.K, self.Q, self.R = d["P"], d["K"], d["Q"], d["R"]
        self.x_e, self.u_e, self.A_K = d["x_e"], d["u_e"], d["A_K"]
        self.continuous = time == "continuous"
        self.kappa = None if kappa is None else float(kappa)
        x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u", plant.nu)
        if self.continuous:
            outs = [plant.rhs(x, u, ca.DM(plant.theta_nominal))]
        else:
            outs = [plant.f_nominal(x, u)]
            if extra_cost is not None:
                outs.append(ca.densify(ca.SX(extra_cost(x, u))))
        self._model = BatchEval(ca.Function("decrease_model", [x, u], outs), int(chunk))

    def __call__(self, X: ArrayLike) -> NDArray[np.float64]:
        """The values at the rows of ``X`` (shape ``(n_points, nx)``), shape ``(n_points,)``."""
        X = np.asarray(X, float)
        dx = X - self.x_e
        du = dx @ self.K.T
        out = self._model(X, self.u_e + du)
        if self.continuous:
            phi = out[0] - dx @ self.A_K.T
            return np.einsum("ij,ij->i", dx @ self.P, phi) - self.kappa * _quad(self.P, dx)
        val = (_quad(self.P, out[0] - self.x_e) - _quad(self.P, dx) + _quad(self.Q, dx)
               + _quad(self.R, du))
        if len(out) > 1:
            val = val + out[1][:, 0]
        return val


__all__ = ["DecreaseBatch", "decrease_function"]
