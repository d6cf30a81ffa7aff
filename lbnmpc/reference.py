"""Reference trajectories ``x_r(k)`` with feed-forward inputs ``u_r(k)``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._validate import as_matrix, as_vector
from .plant import Plant


@dataclass(frozen=True, eq=False)
class Reference:
    """A sampled reference: states ``x[k]`` (k = 0..T) and inputs ``u[k]`` (k = 0..T−1).

    Beyond its end a reference holds its last value, so a horizon may look past it.

    Parameters
    ----------
    x : ndarray
        States, shape ``(T + 1, nx)``.
    u : ndarray
        Inputs, shape ``(T, nu)``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbnmpc import Reference
    >>> ref = Reference.constant([0.5, 0.0], [0.0])
    >>> xr, ur = ref.window(3, 4)                  # stages 3..7 of the state, 3..6 of u
    >>> xr.shape, ur.shape
    ((5, 2), (4, 1))
    """

    x: NDArray[np.float64]
    u: NDArray[np.float64]

    def __post_init__(self) -> None:
        x = as_matrix(self.x, "reference x")
        u = as_matrix(self.u, "reference u")
        if x.shape[0] == 0 or u.shape[0] == 0:
            raise ValueError("a reference needs at least one state and one input sample")
        if u.shape[0] not in (x.shape[0], x.shape[0] - 1):
            raise ValueError(f"reference u must have {x.shape[0] - 1} or {x.shape[0]} rows "
                             f"(one per x sample), got {u.shape[0]}")
        x.setflags(write=False)
        u.setflags(write=False)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "u", u)

    @property
    def nx(self) -> int:
        """State dimension."""
        return int(self.x.shape[1])

    @property
    def nu(self) -> int:
        """Input dimension."""
        return int(self.u.shape[1])

    def window(self, k: int, N: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The reference over a horizon.

        Parameters
        ----------
        k : int
            First time index, >= 0.
        N : int
            Horizon.

        Returns
        -------
        x_r : ndarray, shape (N + 1, nx)
            ``x_r(k) .. x_r(k + N)``, the last sample held past the end.
        u_r : ndarray, shape (N, nu)
            ``u_r(k) .. u_r(k + N − 1)``.

        Raises
        ------
        ValueError
            If ``k < 0``.
        """
        if k < 0:
            raise ValueError(f"reference index k must be >= 0, got {k}")
        if k + N < self.u.shape[0] and k + N < self.x.shape[0]:  # inside: plain slices
            return self.x[k:k + N + 1].copy(), self.u[k:k + N].copy()
        ix = np.minimum(np.arange(k, k + N + 1), self.x.shape[0] - 1)
        iu = np.minimum(np.arange(k, k + N), self.u.shape[0] - 1)
        return self.x[ix], self.u[iu]

    @classmethod
    def constant(cls, x_r: ArrayLike, u_r: ArrayLike) -> Reference:
        """A set-point reference.

        Parameters
        ----------
        x_r : array_like
            The state set point.
        u_r : array_like
            The input that holds it.

        Returns
        -------
        Reference
            A reference that stays at ``(x_r, u_r)``.
        """
        x_r = as_vector(x_r, "x_r")
        u_r = as_vector(u_r, "u_r")
        return cls(x_r[None, :], u_r[None, :])


def feedforward(plant: Plant, x_ref: ArrayLike, iterations: int = 8) -> NDArray[np.float64]:
    """Inputs ``u_r(k)`` that make the nominal model follow ``x_ref`` best.

    Solves ``min_u ||f(x_r(k), u) − x_r(k+1)||²`` per sample by Gauss–Newton on the
    nominal model (exact when the reference is feasible for the model, e.g. a fully
    actuated manipulator). Returns an array of shape ``(len(x_ref) − 1, nu)``.
    """
    xr = as_matrix(x_ref, "x_ref", (None, plant.nx))
    x = ca.SX.sym("x", plant.nx)
    u = ca.SX.sym("u", plant.nu)
    y = ca.SX.sym("y", plant.nx)
    r = plant.f_nominal(x, u) - y
    J = ca.jacobian(r, u)
    du = -ca.solve(ca.mtimes(J.T, J) + 1e-12 * ca.SX.eye(plant.nu), ca.mtimes(J.T, r))
    gn = ca.Function("gn", [x, u, y], [u + du])
    T = xr.shape[0] - 1
    gn_map = gn.map(max(T, 1))
    U = np.tile(plant.u_e, (max(T, 1), 1)).T
    X0 = xr[:-1].T if T else xr.T
    Y = xr[1:].T if T else xr.T
    for _ in range(iterations):
        U = np.asarray(gn_map(X0, U, Y))
    return U.T[:T] if T else U.T


def reference_from_function(plant: Plant, fn: Callable[[float], ArrayLike], n_steps: int,
                            horizon: int = 0, feedforward_inputs: bool = True) -> Reference:
    """Sample ``fn(t)`` at ``t = k Ts`` for ``k = 0..n_steps + horizon``.

    With ``feedforward_inputs`` the inputs come from :func:`feedforward`; otherwise
    they are ``u_e``.
    """
    if plant.Ts is None:
        raise ValueError("reference_from_function needs a plant with a sampling period Ts")
    ks = np.arange(n_steps + horizon + 1)
    xr = np.array([as_vector(fn(k * plant.Ts), "reference", plant.nx) for k in ks])
    if feedforward_inputs:
        ur = feedforward(plant, xr)
    else:
        ur = np.tile(plant.u_e, (len(ks) - 1, 1))
    return Reference(xr, ur)


#: The built-in plants the paper's reference (:func:`paper_reference`) is made for, by
#: :attr:`Plant.name <lbnmpc.plant.Plant.name>`: its joint angles (±0.5 rad) and rates
#: (±0.25 rad/s) mean something only for the two-link manipulator of Section 4. Every
#: other plant (the cart-pole also has four states) has no reference to track: use
#: stabilization to ``x_e``, or pass a :class:`Reference` of your own.
PAPER_REFERENCE_PLANTS = frozenset({"two_link_manipulator"})


def _paper_states(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x_d(t)`` of Section 4 at the times ``t`` [s], shape ``(len(t), 4)``."""
    return np.stack([0.5 * np.sin(0.5 * t), 0.5 * np.cos(0.5 * t),
                     0.25 * np.cos(0.5 * t), -0.25 * np.sin(0.5 * t)], axis=1)


def paper_reference_problem(plant: Plant) -> str | None:
    """Why the paper's reference does not apply to ``plant``, or None when it does.

    The decision is explicit: the plant's name is in :data:`PAPER_REFERENCE_PLANTS`, it
    has four states and a sampling period, and one period of the reference (4π s)
    lies in its state set X (a manipulator built with ``position_limit = 0.3`` cannot
    follow ±0.5 rad).

    Parameters
    ----------
    plant : Plant

    Returns
    -------
    str or None
        A sentence naming the plant and the reason.
    """
    if plant.name not in PAPER_REFERENCE_PLANTS:
        return (f"the paper's reference is the two-link manipulator's, and plant "
                f"{plant.name!r} has none")
    if plant.nx != 4 or plant.Ts is None:
        return (f"the paper's reference needs the manipulator's 4 states and a sampling "
                f"period; plant {plant.name!r} has nx = {plant.nx}, Ts = {plant.Ts}")
    if plant.X is not None:
        t = np.arange(0.0, 4 * np.pi, plant.Ts)
        inside = np.asarray(plant.X.contains(_paper_states(t), tol=1e-12), bool)
        if not np.all(inside):
            k = int(np.flatnonzero(~inside)[0])
            return (f"the paper's reference leaves the state set X of plant "
                    f"{plant.name!r} (at t = {t[k]:.3g} s: x_r = "
                    f"{np.round(_paper_states(t[k:k + 1])[0], 3).tolist()}); its positions "
                    f"reach ±0.5 rad and its rates ±0.25 rad/s")
    return None


def paper_reference(plant: Plant, n_steps: int, horizon: int = 0) -> Reference:
    """The manipulator reference of Section 4 with ``t = k Ts`` in seconds.

    ``x_d(t) = [0.5 sin 0.5t, 0.5 cos 0.5t, 0.25 cos 0.5t, −0.25 sin 0.5t]``: the
    velocities are the derivatives of the positions only when t is in seconds (the
    paper writes ``k``).

    Parameters
    ----------
    plant : Plant
        The two-link manipulator (:func:`paper_reference_problem` says why another is not).
    n_steps : int
        Samples of the closed loop.
    horizon : int, optional
        Extra samples past ``n_steps`` (the controller's last windows look ahead ``N``).

    Returns
    -------
    Reference
        Samples ``k = 0..n_steps + horizon``.

    Raises
    ------
    ValueError
        If the plant is not the 4-state manipulator (see :func:`paper_reference_problem`).

    Examples
    --------
    >>> from lbnmpc import paper_reference
    >>> from lbnmpc.plants import two_link_manipulator
    >>> ref = paper_reference(two_link_manipulator(), 100, 7)
    >>> ref.x.shape[1], ref.u.shape[1]
    (4, 2)
    """
    if plant.nx != 4:
        raise ValueError("paper_reference is the 4-state manipulator reference")

    def xd(t: float) -> NDArray[np.float64]:
        return _paper_states(np.array([t], float))[0]

    return reference_from_function(plant, xd, n_steps, horizon)


def checked_reference(ref: Any, nx: int, nu: int) -> Reference:
    """``ref`` if it is a :class:`Reference` of dimensions ``(nx, nu)``.

    Parameters
    ----------
    ref : Reference
    nx, nu : int
        The plant's dimensions.

    Returns
    -------
    Reference

    Raises
    ------
    TypeError
        When ``ref`` is not a Reference.
    ValueError
        When its dimensions differ.
    """
    if not isinstance(ref, Reference):
        raise TypeError(f"reference must be a lbnmpc.Reference, got {type(ref).__name__}")
    if ref.nx != nx or ref.nu != nu:
        raise ValueError(f"reference has (nx, nu) = ({ref.nx}, {ref.nu}), the plant "
                         f"({nx}, {nu})")
    return ref
