"""Nonlinear path constraints ``g(x, u) <= 0`` of a plant.

Beside the polytopes X and U, a plant may carry constraints that are not linear: a
torque–speed envelope, an obstacle, the horizontal position ``p + l sin φ`` of a
cart-pole's load on its track. They are written once, as CasADi expressions in
``(x, u)`` (like the dynamics), and stored as an expression graph (data, never code, in
a design file). The design tightens them over the tube (:mod:`lbnmpc.tubes.path`), the
controller enforces the tightened rows, and :func:`lbnmpc.simulate` reports their margin.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .affine import call_user


@dataclass(frozen=True, eq=False)
class PathConstraints:
    """Constraints ``g(x, u) <= 0`` (every row), on the true state and input.

    Build with :meth:`from_callable` (or pass the callable as ``Plant(constraints=...)``).

    Attributes
    ----------
    g : casadi.Function
        ``g(x, u) -> (m, 1)``, elementary operations only (an SX function).
    names : tuple of str
        One name per row (default ``g1 .. gm``), used by reports and errors.

    Examples
    --------
    >>> import numpy as np
    >>> pc = PathConstraints.from_callable(lambda x, u: [x[0] ** 2 + u[0] ** 2 - 1.0],
    ...                                    nx=2, nu=1, names=("disc",))
    >>> pc.m, pc.names
    (1, ('disc',))
    >>> pc.evaluate([0.5, 0.0], [0.5]).tolist()
    [-0.5]
    >>> pc.depends_on_u.tolist()
    [True]
    """

    g: ca.Function
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.g, ca.Function):
            raise TypeError("PathConstraints.g must be a casadi.Function of (x, u); build "
                            "one from a Python function with PathConstraints.from_callable")
        if self.g.n_in() != 2 or self.g.n_out() != 1 or self.g.size2_out(0) != 1:
            raise ValueError("PathConstraints.g must take (x, u) and return one column")
        if not self.g.is_a("SXFunction"):
            object.__setattr__(self, "g", self.g.expand())
        m = self.g.size1_out(0)
        if m == 0:
            raise ValueError("PathConstraints.g returns no rows")
        names = tuple(self.names) or tuple(f"g{i + 1}" for i in range(m))
        if len(names) != m or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"PathConstraints.names must be {m} non-empty strings (one per "
                             f"row of g), got {self.names!r}")
        if len(set(names)) != m:
            raise ValueError(f"PathConstraints.names must be distinct, got {names!r}")
        object.__setattr__(self, "names", names)

    @classmethod
    def from_callable(cls, fn: Callable[..., Any], nx: int, nu: int, *,
                      names: Sequence[str] = ()) -> PathConstraints:
        """From ``fn(x, u)`` on CasADi symbols, returning an expression or a list of them.

        Parameters
        ----------
        fn : callable
            ``fn(x, u) -> g`` with ``g <= 0`` wanted; numpy functions (``np.sin``) work
            on the symbols as in the dynamics.
        nx, nu : int
            Dimensions of x and u.
        names : sequence of str, optional
            One name per row.

        Returns
        -------
        PathConstraints

        Raises
        ------
        TypeError
            When ``fn`` does not return CasADi expressions.
        """
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        out = call_user(fn, x, u, ca.SX(0, 1), 0, "constraints")
        if out.shape[1] != 1:
            raise ValueError(f"constraints must return a column (a list of expressions), "
                             f"got shape {out.shape}")
        return cls(ca.Function("g", [x, u], [out], ["x", "u"], ["g"]), tuple(names))

    @property
    def m(self) -> int:
        """The number of rows."""
        return int(self.g.size1_out(0))

    @property
    def nx(self) -> int:
        """The state dimension g takes."""
        return int(self.g.size1_in(0))

    @property
    def nu(self) -> int:
        """The input dimension g takes."""
        return int(self.g.size1_in(1))

    @property
    def depends_on_u(self) -> NDArray[np.bool_]:
        """Per row, whether it depends on the input (a row of x alone is not imposed at
        the measured stage 0 of a plan: it is fixed there)."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        gx = self.g(x, u)
        return np.array([bool(ca.depends_on(gx[i], u)) for i in range(self.m)], bool)

    def evaluate(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """``g(x, u)`` at one point or at many.

        Parameters
        ----------
        x : array_like, shape (nx,) or (T, nx)
        u : array_like, shape (nu,) or (T, nu)

        Returns
        -------
        ndarray
            Shape ``(m,)``, or ``(T, m)`` for T points.
        """
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        if x.ndim == 1:
            return np.asarray(self.g(x, u), float).ravel()
        out = self.g.map(x.shape[0])(x.T, u.T)
        return np.asarray(out, float).T


def as_path_constraints(value: Any, nx: int, nu: int) -> PathConstraints | None:
    """``value`` as :class:`PathConstraints` of the plant's dimensions.

    Parameters
    ----------
    value : None, PathConstraints, casadi.Function or callable
        A callable is ``fn(x, u)`` on CasADi symbols.
    nx, nu : int
        The plant's dimensions.

    Returns
    -------
    PathConstraints or None

    Raises
    ------
    TypeError
        For anything else.
    ValueError
        When the dimensions differ from the plant's.
    """
    if value is None:
        return None
    if not isinstance(value, PathConstraints):
        if not callable(value) or isinstance(value, ca.Function):
            if isinstance(value, ca.Function):
                value = PathConstraints(value)
            else:
                raise TypeError("constraints must be a PathConstraints or a function "
                                f"g(x, u) (g <= 0 wanted), got {type(value).__name__}")
        else:
            value = PathConstraints.from_callable(value, nx, nu)
    if value.nx != nx or value.nu != nu:
        raise ValueError(f"constraints take (x: {value.nx}, u: {value.nu}), the plant has "
                         f"(x: {nx}, u: {nu})")
    return value


__all__ = ["PathConstraints", "as_path_constraints"]
