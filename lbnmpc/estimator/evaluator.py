"""Numeric evaluation of a plant's model ``(f0(x, u), z(x, u))`` for the estimators."""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._validate import finite_array as _finite


class ModelEvaluator:
    """Evaluate ``(f0(x, u), z(x, u))`` numerically, as fast as Python allows.

    For a :class:`~lbnmpc.Plant` both are compiled into ONE dense CasADi Function of the
    stacked argument ``[x; u]`` and called through CasADi's buffer interface, which skips
    the DM conversions that dominate a plain ``Function.__call__`` on arguments this small
    (``benchmarks/bench_estimator.py`` measures an update).
    User callables (a basis-function / neural-network regressor, the paper's eq. 32 reading)
    are called as they are and their outputs checked.

    Parameters
    ----------
    nx, ntheta : int
        State and parameter dimensions; outputs are checked against them.
    nu : int or None
        Input dimension; ``None`` means "learn it from the first input".
    plant : Plant, optional
        Source of the CasADi ``f0`` and ``z`` when the callables are not given.
    regressor : callable, optional
        ``regressor(x, u) -> (nx, ntheta)`` array; overrides the plant's ``z``.
    f0 : callable, optional
        ``f0(x, u) -> (nx,)`` array; overrides the plant's ``f0``. Without a plant and
        without ``f0`` the known part is zero: ``x+ = z(x, u) θ``.
    """

    def __init__(self, nx: int, ntheta: int, nu: int | None, *, plant=None,
                 regressor: Callable | None = None, f0: Callable | None = None) -> None:
        self.nx, self.ntheta, self.nu = int(nx), int(ntheta), nu
        self._user_z = regressor
        self._user_f0 = f0
        self._fn: ca.Function | None = None
        self._plant_f0 = None
        if plant is not None and (regressor is None or f0 is None):
            xs = ca.SX.sym("x", plant.nx)
            us = ca.SX.sym("u", plant.nu)
            outs = []
            if f0 is None:
                outs.append(plant.f0(xs, us))
            if regressor is None:
                outs.append(ca.vec(plant.z(xs, us)))  # column-major, undone in __call__
            self._fn = ca.Function("f0_and_z", [ca.vertcat(xs, us)],
                                   [ca.densify(ca.vertcat(*outs))])
        self._setup_buffer()

    def _setup_buffer(self) -> None:
        self._buf = None
        if self._fn is None:
            return
        self._arg = np.zeros(self._fn.size1_in(0))
        self._res = np.zeros(self._fn.size1_out(0))
        try:
            buf, call = self._fn.buffer()
            buf.set_arg(0, memoryview(self._arg))
            buf.set_res(0, memoryview(self._res))
        except (AttributeError, RuntimeError, NotImplementedError):  # pragma: no cover
            return  # older CasADi: fall back to the ordinary (slower) call
        self._buf, self._call = buf, call

    def clone(self) -> ModelEvaluator:
        """A copy with its own buffers (buffers hold raw pointers and cannot be shared).

        Returns
        -------
        ModelEvaluator
        """
        new = object.__new__(ModelEvaluator)
        new.__dict__.update(self.__dict__)
        new._setup_buffer()
        return new

    def __deepcopy__(self, memo) -> ModelEvaluator:
        return self.clone()

    def __getstate__(self):
        raise TypeError("ModelEvaluator holds CasADi buffers; use estimator.copy() instead")

    def __call__(self, x: NDArray[np.float64], u: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(f0, z)`` at ``(x, u)``; raises ValueError on a wrong shape or non-finite value.

        The returned arrays may be views into an internal buffer that the next call
        overwrites: copy them to keep them.
        """
        nx, p = self.nx, self.ntheta
        out = None
        if self._fn is not None:
            if self._buf is not None:
                self._arg[:nx] = x
                self._arg[nx:] = u
                self._call()
                out = self._res
            else:  # pragma: no cover
                out = np.asarray(self._fn(np.concatenate([x, u]))).ravel()
        off = 0
        if out is not None and self._user_f0 is None and self._user_z is None:
            # Fast path: views into the result buffer, valid until the next call (the
            # filters consume them at once); a single reduction checks finiteness.
            if not _finite(out):
                raise ValueError(f"the model is not finite at x={x}, u={u}")
            return out[:nx], out[nx:].reshape(p, nx).T
        if self._user_f0 is None and out is not None:
            f0 = out[:nx].copy()
            off = nx
        elif self._user_f0 is None:
            f0 = np.zeros(nx)
        else:
            f0 = np.asarray(self._user_f0(x, u), dtype=float)
            if f0.shape != (nx,):
                if f0.size == nx and f0.ndim == 2 and 1 in f0.shape:
                    f0 = f0.reshape(nx)
                else:
                    raise ValueError(f"f0(x, u) must return shape ({nx},), got {f0.shape}")
        if self._user_z is None:
            # CasADi's vec() is column-major: reshape to (p, nx) and transpose back.
            z = out[off:off + nx * p].reshape(p, nx).T.copy()
        else:
            z = np.asarray(self._user_z(x, u), dtype=float)
            if z.shape != (nx, p):
                if p == 1 and z.shape == (nx,):
                    z = z.reshape(nx, 1)
                else:
                    raise ValueError(f"regressor(x, u) must return shape ({nx}, {p}) "
                                     f"(nx, ntheta), got {z.shape}")
        if not (_finite(f0) and _finite(z)):
            raise ValueError(f"the model is not finite at x={x}, u={u}: f0={f0}, z={z}")
        return f0, z


__all__ = ["ModelEvaluator"]
